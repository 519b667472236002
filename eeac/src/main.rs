//! `eeac`: train and evaluate energy-efficient quadcopter attitude
//! controllers. This file only parses flags, installs logging and hands off
//! to the command.

mod bench;
mod client;
mod columns;
mod commands;
mod config;
mod export;
mod follow;
mod inproc;
mod launch;
mod options;
mod plot;
mod report;
mod run;
mod supervise;
mod sweep;
mod table;

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::Parser;
use commands::Command;

fn main() -> ExitCode {
    let cli = commands::Cli::parse();
    // iceoryx2 warns on every start that no iceoryx2 config file exists
    // (the normal case: its defaults are used), so by default only its
    // errors show; `EEAC_LOG=warn` shows everything.
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("EEAC_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,iceoryx2_bb_loggers=error")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    if let Err(err) = select_kernel(std::env::var("EEAC_KERNEL").ok().as_deref()) {
        eprintln!("error: EEAC_KERNEL: {err}");
        return ExitCode::from(2);
    }
    match std::env::var("EEAC_LEARNER_THREADS").ok().as_deref().map(str::trim) {
        None | Some("") => {}
        Some("1") => eeac_learner::ppo::set_default_threads(1),
        Some("2") => eeac_learner::ppo::set_default_threads(2),
        Some(other) => {
            eprintln!("error: EEAC_LEARNER_THREADS: {other:?} is not 1 or 2");
            return ExitCode::from(2);
        }
    }
    let result = exec(cli.command);
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            // A supervisor must not restart an actor the learner refused.
            match err.downcast_ref::<eeac_actor::remote::ActorError>() {
                Some(e) if eeac_actor::remote::is_refusal(e) => ExitCode::from(supervise::EXIT_REFUSED),
                _ => ExitCode::FAILURE,
            }
        }
    }
}

/// Runs a command: the dispatch table, in the order of the help.
fn exec(command: Command) -> anyhow::Result<()> {
    use commands::*;
    match command {
        Command::Eval(args) => eval::exec(args),
        Command::Follow(args) => follow::exec(args),
        Command::Train(args) => train::exec(args),
        Command::Learner(args) => learner::exec(args),
        Command::Actor(args) => actor::exec(args),
        Command::Health(args) => health::exec(args),
        Command::Status(args) => status::exec(args),
        Command::Checkpoints(command) => checkpoints::exec(command),
        Command::Report(args) => report::exec(args),
        Command::Sweep(args) => sweep::exec(args),
        Command::Bench(args) => bench::exec(args),
        Command::Export(args) => crate::export::run(args),
        Command::TunePid(args) => tune_pid::exec(args),
    }
}

/// Fixes the network kernel path of the process: the one `EEAC_KERNEL`
/// names (`portable`, `avx2`, `avx512`, `neon`), or the best this CPU has if
/// it is unset or empty. Child processes (actors, learners) inherit the
/// variable and so the path.
fn select_kernel(name: Option<&str>) -> Result<(), eeac_common::nn::KernelError> {
    use eeac_common::nn::Kernel;
    let kernel = match name.map(str::trim) {
        None | Some("") => Kernel::detect(),
        Some(name) => Kernel::by_name(name)?,
    };
    Kernel::set_active(kernel)
}
