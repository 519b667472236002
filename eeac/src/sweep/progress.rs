//! A sweep's progress output: a line per event, or an indicatif bar with the
//! lines above it on a terminal, a heartbeat between events, and the
//! estimated time left.

use std::io::IsTerminal;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use super::Task;
use super::grid::Point;
use crate::run::Cadence;

/// Progress output: a line per event, or an indicatif bar with the lines
/// above it on a terminal (as `eeac train` and `eeac report` do).
pub(super) struct Progress {
    /// The bar (hidden without a terminal or with `--quiet`).
    pub(super) bar: ProgressBar,
    /// No lines but failures.
    quiet: bool,
    /// Tasks of this invocation.
    total: usize,
    /// Tasks that need training or evaluation.
    pub(super) to_run: usize,
    /// Of those, evaluated so far.
    pub(super) finished: usize,
    /// Of those, failed so far.
    pub(super) failed: usize,
    /// When the work started.
    started: Instant,
    /// When the next heartbeat line is due.
    cadence: Cadence,
}

impl Progress {
    /// Progress of `total` tasks; `quiet` keeps only the failures.
    pub(super) fn new(total: usize, quiet: bool) -> Progress {
        let bar = if quiet || !std::io::stderr().is_terminal() {
            ProgressBar::hidden()
        } else {
            let bar = ProgressBar::new(total as u64);
            bar.set_style(
                ProgressStyle::with_template("{elapsed_precise} [{wide_bar}] {pos}/{len} runs  {msg}")
                    .expect("the template is valid")
                    .progress_chars("=> "),
            );
            bar
        };
        Progress {
            bar,
            quiet,
            total,
            to_run: 0,
            finished: 0,
            failed: 0,
            started: Instant::now(),
            cadence: Cadence::new(),
        }
    }

    /// A line per progress interval between events when there is no bar,
    /// so a log shows the sweep working while its runs train.
    pub(super) fn heartbeat(&mut self) {
        if self.quiet || !self.bar.is_hidden() || !self.cadence.due() {
            return;
        }
        eprintln!(
            "[sweep] {} of {} runs evaluated, {} failed, {} elapsed; {}",
            self.finished,
            self.to_run,
            self.failed,
            duration(self.started.elapsed().as_secs_f64()),
            self.eta()
        );
    }

    fn prefix(&self, points: &[Point], task: Task) -> String {
        format!("[sweep {}/{}] {} seed {}", task.number, self.total, points[task.point].label(), task.seed)
    }

    fn print(&self, text: &str) {
        if self.bar.is_hidden() {
            eprintln!("{text}");
        } else {
            self.bar.println(text);
        }
    }

    /// One progress line.
    pub(super) fn note(&self, points: &[Point], task: Task, text: &str) {
        if !self.quiet {
            self.print(&format!("{}: {text}", self.prefix(points, task)));
            self.bar.set_message(self.eta());
        }
    }

    /// A failure, shown even with `--quiet`.
    pub(super) fn failure(&self, points: &[Point], task: Task, reason: &str) {
        self.print(&format!("{}: FAILED: {reason}", self.prefix(points, task)));
    }

    /// The estimated time to the end of the sweep, from the pace so far.
    pub(super) fn eta(&self) -> String {
        let done = self.finished + self.failed;
        if done == 0 {
            return "ETA unknown".to_owned();
        }
        let left = self.to_run.saturating_sub(done);
        if left == 0 {
            return "all runs done".to_owned();
        }
        let per_run = self.started.elapsed().as_secs_f64() / done as f64;
        format!("ETA {} ({left} of {} runs left)", duration(per_run * left as f64), self.to_run)
    }
}

/// `52 s`, `3 min 20 s`, `2 h 05 min`.
pub(super) fn duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600) / 60),
    }
}

/// `4000`, `250.0 k`, `3.0 M`.
pub(super) fn steps(n: u64) -> String {
    match n {
        0..10_000 => n.to_string(),
        10_000..1_000_000 => format!("{:.1} k", n as f64 / 1e3),
        _ => format!("{:.1} M", n as f64 / 1e6),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_and_step_counts_read_briefly() {
        assert_eq!(duration(52.4), "52 s");
        assert_eq!(duration(200.0), "3 min 20 s");
        assert_eq!(duration(7500.0), "2 h 05 min");
        assert_eq!(steps(3_000_000), "3.0 M");
        assert_eq!(steps(250_000), "250.0 k");
        assert_eq!(steps(4000), "4000");
    }
}
