//! `eeac`: train and evaluate energy-efficient quadcopter attitude
//! controllers. This file only parses flags, installs logging and hands off
//! to the command.

mod bench;
mod cli;
mod eval;
mod plot;
mod report;
mod run;
mod service;
mod sweep;
mod table;
mod train;

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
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
    let result = match cli.command {
        cli::Command::Eval(args) => eval::run(args),
        cli::Command::TunePid(args) => eval::tune(args),
        cli::Command::Train(args) => train::run(args),
        cli::Command::Report(args) => report::run(args),
        cli::Command::Sweep(args) => sweep::run(args),
        cli::Command::Bench(args) => bench::run(args),
        cli::Command::Learner(args) => service::learner(args),
        cli::Command::Actor(args) => service::actor(args),
        cli::Command::Status(args) => service::status(args),
        cli::Command::Checkpoints(cmd) => service::checkpoints(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
