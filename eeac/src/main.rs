//! `eeac`: train and evaluate energy-efficient quadcopter attitude
//! controllers. This file only parses flags, installs logging and hands off
//! to the command.

mod bench;
mod cli;
mod eval;
mod export;
mod follow;
mod plot;
mod report;
mod run;
mod service;
mod supervise;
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
    let result = match cli.command {
        cli::Command::Eval(args) if args.follow => follow::run(args),
        cli::Command::Eval(args) => eval::run(args),
        cli::Command::TunePid(args) => eval::tune(args),
        cli::Command::Train(args) => train::run(args),
        cli::Command::Report(args) => report::run(args),
        cli::Command::Sweep(args) => sweep::run(args),
        cli::Command::Bench(args) => bench::run(args),
        cli::Command::Export(args) => export::run(args),
        cli::Command::Learner(args) => service::learner(args),
        cli::Command::Actor(args) => service::actor(args),
        cli::Command::Status(args) => service::status(args),
        cli::Command::Health(args) => service::health(args),
        cli::Command::Checkpoints(cmd) => service::checkpoints(cmd),
    };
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

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};

    /// The `crate::<module>` references of each module's code (comments
    /// left out), from the source files.
    fn module_graph() -> BTreeMap<String, BTreeSet<String>> {
        let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        let mut graph = BTreeMap::new();
        for entry in std::fs::read_dir(&src).expect("src is readable") {
            let path = entry.expect("entry").path();
            let Some(name) = path.file_stem().and_then(|s| s.to_str()).map(str::to_owned) else { continue };
            // A module with submodules is a directory: its files are one module here.
            let files = if path.is_dir() {
                let mut files: Vec<_> = std::fs::read_dir(&path)
                    .expect("module directory is readable")
                    .map(|e| e.expect("entry").path())
                    .collect();
                files.sort();
                files
            } else {
                vec![path]
            };
            let text: String = files
                .iter()
                .map(|f| std::fs::read_to_string(f).expect("source is readable"))
                .collect::<Vec<_>>()
                .join("\n");
            let mut uses = BTreeSet::new();
            for line in text.lines().filter(|l| !l.trim_start().starts_with("//")) {
                for (i, _) in line.match_indices("crate::") {
                    let rest = &line[i + "crate::".len()..];
                    let module: String = rest.chars().take_while(|c| c.is_ascii_lowercase() || *c == '_').collect();
                    if !module.is_empty() && module != name {
                        uses.insert(module);
                    }
                }
            }
            graph.insert(name, uses);
        }
        graph
    }

    #[test]
    fn the_module_graph_has_no_cycle() {
        let graph = module_graph();
        assert!(graph.contains_key("run") && graph.contains_key("train"), "{graph:?}");
        // Depth-first search; a module met again while on the path closes a
        // cycle.
        fn visit(
            m: &str,
            graph: &BTreeMap<String, BTreeSet<String>>,
            path: &mut Vec<String>,
            done: &mut BTreeSet<String>,
        ) {
            if done.contains(m) {
                return;
            }
            assert!(!path.iter().any(|p| p == m), "module cycle: {} -> {m}", path.join(" -> "));
            path.push(m.to_owned());
            for next in graph.get(m).into_iter().flatten() {
                visit(next, graph, path, done);
            }
            path.pop();
            done.insert(m.to_owned());
        }
        let mut done = BTreeSet::new();
        for m in graph.keys() {
            visit(m, &graph, &mut Vec::new(), &mut done);
        }
    }
}
