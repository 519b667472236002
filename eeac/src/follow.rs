//! `eeac follow` (also spelt `eeac eval --follow`): an evaluator that
//! follows a training run while it trains, in its own process, on any host
//! that reaches the learner.
//!
//! It subscribes to the learner's `WatchCheckpoints`, downloads every
//! announced checkpoint, one file at a time, verified by the SHA-256 of the
//! announcement and by the checkpoint's own digest, and evaluates each in
//! step order exactly as `eeac report` does ([`report::evaluate_checkpoint`],
//! the PID once with [`report::evaluate_pid`]): the same configuration
//! (the run's, from its first checkpoint, or `--config`), suite (`ep`
//! unless `--suite`), actuator noise, episodes and seed give the same rows,
//! bit for bit.
//!
//! | file in `--out` | what |
//! |---|---|
//! | `follow.json` | the run followed and the evaluation flags (written when the learner first answers); a restart must give the same flags |
//! | `config.toml` | the evaluation configuration, fixed by the first checkpoint (or `--config`) |
//! | `checkpoints/` | the downloaded checkpoints |
//! | `checkpoints.csv` | one row per evaluated checkpoint, in `eeac report`'s format |
//! | `pid.csv` | the PID on the same episodes, same format |
//! | `fig7.png`, `fig8.png` (and SVG) | redrawn every `--plot-every` checkpoints and at the end |
//! | `run_end.json` | written once the learner has said the run is complete |
//!
//! Restarts: `checkpoints.csv` is rewritten atomically after every
//! evaluation, so a kill leaves the rows before or after that checkpoint,
//! never a torn or doubled row. A restarted follower evaluates the
//! downloaded checkpoints it has no row for, and subscribes after the
//! newest one it has. A lock on `.lock` keeps a second follower out of the
//! directory.
//!
//! Each evaluation is also reported to the learner (`ReportEvaluation`:
//! step, MAE, motor change, shaft energy), so `eeac status` shows the
//! tracking quality of the newest evaluated checkpoint.
//!
//! Threads: the network side (subscribe, download, reconnect with a backoff
//! doubling from 0.2 s to 5 s) runs on a small tokio runtime in its own
//! thread and hands ready steps over a channel; evaluation runs on the
//! calling thread. It ends when the learner has announced the end of the
//! run and every checkpoint up to it is evaluated.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use eeac_common::Config;
use eeac_common::checkpoint;
use eeac_common::metrics::Summary;
use eeac_learner::store;
use eeac_proto::client::ClientTls;
use eeac_proto::v1;
use serde::{Deserialize, Serialize};

use crate::client::client;
use crate::report;
use crate::run::{Cadence, progress_interval};

mod network;

use network::network;

/// The reconnect backoff: first wait and longest wait.
const BACKOFF: (Duration, Duration) = (Duration::from_millis(200), Duration::from_secs(5));

/// What a followed evaluation is: fixed when it starts, checked on every
/// restart.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Settings {
    /// The run followed (unknown until the learner first answers).
    run_id: Option<String>,
    /// Evaluation suite.
    suite: String,
    /// Episodes per checkpoint.
    episodes: u32,
    /// Evaluation seed.
    seed: u64,
    /// `--actuator-noise` (`None`: the configuration's).
    actuator_noise: Option<bool>,
}

/// What the network thread tells the evaluation loop.
enum Note {
    /// The checkpoint at this step is in the local directory, verified.
    Ready(u64),
    /// The learner said which run it serves.
    Run(String),
    /// The run is over; every checkpoint up to it has been announced as
    /// [`Note::Ready`] before.
    End(v1::RunEnd),
    /// Following cannot go on (wrong token, another run, ...).
    Fatal(String),
}

/// The state of one followed evaluation directory.
struct Follower {
    /// The directory.
    out: PathBuf,
    /// Its downloaded checkpoints.
    cache: PathBuf,
    settings: Settings,
    /// The evaluation configuration, once known.
    config: Option<Config>,
    /// The PID on the evaluation episodes, once the configuration is known.
    pid: Option<Summary>,
    /// Evaluated checkpoints, oldest first.
    rows: Vec<(u64, Summary)>,
    /// Steps downloaded and not yet evaluated.
    pending: BTreeSet<u64>,
    /// Evaluations since the figures were last drawn.
    since_plot: u64,
    plot_every: u64,
    /// Where each evaluation is reported back (`ReportEvaluation`), once
    /// the learner is known.
    report_to: Option<Reporter>,
}

/// Reports evaluations to the learner, so `eeac status` shows them. A
/// failed report is said once and does not stop the evaluation.
struct Reporter {
    runtime: tokio::runtime::Runtime,
    url: String,
    token: Option<String>,
    /// TLS files for an `https://` learner.
    tls: ClientTls,
    /// Whether a failure has been reported already.
    warned: bool,
}

impl Reporter {
    fn send(&mut self, evaluation: v1::Evaluation) {
        let (url, token, tls) = (self.url.clone(), self.token.clone(), self.tls.clone());
        let sent = self.runtime.block_on(async move {
            tokio::time::timeout(Duration::from_secs(5), async move {
                let mut c = client(&url, token.as_deref(), &tls).await?;
                c.report_evaluation(evaluation).await?;
                anyhow::Ok(())
            })
            .await
            .map_err(|_| anyhow::anyhow!("no answer within 5 s"))?
        });
        if let Err(e) = sent
            && !self.warned
        {
            self.warned = true;
            eprintln!("cannot report evaluations to the learner ({e:#}); `eeac status` will not show them");
        }
    }
}

/// What to follow and how to evaluate it: the flags of `eeac follow`.
#[derive(Clone, Debug)]
pub struct Options {
    /// Learner URL.
    pub learner: String,
    /// The evaluation directory; an existing one is resumed.
    pub out: PathBuf,
    /// Evaluation configuration file (default: the run's, from its first
    /// checkpoint).
    pub config: Option<PathBuf>,
    /// Evaluation suite.
    pub suite: eeac_common::task::Suite,
    /// Episodes per checkpoint.
    pub episodes: u32,
    /// Evaluation seed.
    pub seed: u64,
    /// Actuator noise on or off (`None`: the configuration's).
    pub actuator_noise: Option<bool>,
    /// Redraw the figures after every this many evaluated checkpoints.
    pub plot_every: u64,
    /// Token for the learner.
    pub auth_token: Option<String>,
    /// TLS files for an `https://` learner.
    pub tls: ClientTls,
}

/// Follows the learner at `options.learner` into `options.out` until the
/// run has finished and every checkpoint is evaluated.
pub fn run(options: Options) -> Result<()> {
    let url = options.learner.clone();
    let out = options.out.clone();
    let cache = out.join("checkpoints");
    fs::create_dir_all(&cache).with_context(|| format!("cannot create {}", cache.display()))?;
    let lock_path = out.join(".lock");
    let lock = fs::File::create(&lock_path).with_context(|| format!("cannot create {}", lock_path.display()))?;
    if lock.try_lock().is_err() {
        bail!("another `eeac follow` is writing {}", out.display());
    }
    let wanted = Settings {
        run_id: None,
        suite: options.suite.name().to_owned(),
        episodes: options.episodes,
        seed: options.seed,
        actuator_noise: options.actuator_noise,
    };
    let mut follower = Follower::open(&out, wanted, options.plot_every)?;
    if let Some(path) = &options.config {
        follower.fix_config(crate::config::load(path)?)?;
    }
    let finished: Option<v1::RunEnd> = read_json(&out.join("run_end.json"))?.map(|e: RunEndJson| e.into());
    if let Some(end) = &finished
        && follower.downloaded_up_to(end.final_step)
    {
        eprintln!("{}: the run ended at step {}; evaluating what is left", out.display(), end.final_step);
        follower.evaluate_pending()?;
        return follower.finish(end);
    }
    eprintln!(
        "following {url} into {} ({} {} episodes per checkpoint, seed {}){}",
        out.display(),
        follower.settings.episodes,
        follower.settings.suite,
        follower.settings.seed,
        match follower.rows.last() {
            Some((step, _)) => format!("; {} checkpoints evaluated already, up to step {step}", follower.rows.len()),
            None => String::new(),
        }
    );
    follower.report_to = Some(Reporter {
        runtime: tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .context("cannot start the reporting runtime")?,
        url: url.clone(),
        token: options.auth_token.clone(),
        tls: options.tls.clone(),
        warned: false,
    });
    // Evaluate what is already here while the network catches up.
    let after = follower.pending.last().copied().max(follower.rows.last().map(|r| r.0)).unwrap_or(0);
    let (tx, rx) = mpsc::channel();
    // Dropped when every evaluation is done: until then the subscription
    // stays open, so the finished learner waits and shows the last results.
    let (done, done_rx) = tokio::sync::oneshot::channel::<()>();
    let network = {
        let (cache, run_id, token) = (cache.clone(), follower.settings.run_id.clone(), options.auth_token.clone());
        let tls = options.tls.clone();
        std::thread::Builder::new()
            .name("eeac-follow".into())
            .spawn(move || network(&url, token.as_deref(), &tls, after, run_id, &cache, &tx, done_rx))
            .context("cannot start the network thread")?
    };
    let mut cadence = Cadence::new();
    let end = loop {
        follower.evaluate_pending()?;
        match rx.recv_timeout(progress_interval()) {
            Ok(Note::Ready(step)) => follower.offer(step),
            Ok(Note::Run(id)) => follower.set_run(&id)?,
            Ok(Note::End(end)) => break end,
            Ok(Note::Fatal(why)) => bail!("{why}"),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if cadence.due() {
                    eprintln!(
                        "waiting for checkpoints: {} evaluated{}",
                        follower.rows.len(),
                        follower.rows.last().map_or(String::new(), |(s, _)| format!(", last at step {s}"))
                    );
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("the network thread stopped"),
        }
    };
    // Notes sent before the end are all in (the channel is in order).
    follower.evaluate_pending()?;
    drop(done);
    let _ = network.join();
    if end.completed {
        store::write_bytes_atomic(
            &out.join("run_end.json"),
            serde_json::to_string(&RunEndJson::from(&end))?.as_bytes(),
        )?;
    }
    follower.finish(&end)
}

/// `run_end.json`.
#[derive(Serialize, Deserialize)]
struct RunEndJson {
    /// Step of the final checkpoint.
    final_step: u64,
    /// Whether the run reached its step count.
    completed: bool,
}

impl From<&v1::RunEnd> for RunEndJson {
    fn from(e: &v1::RunEnd) -> Self {
        RunEndJson { final_step: e.final_step, completed: e.completed }
    }
}

impl From<RunEndJson> for v1::RunEnd {
    fn from(e: RunEndJson) -> Self {
        v1::RunEnd { final_step: e.final_step, completed: e.completed }
    }
}

/// Reads a JSON file if it exists.
fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Option<T>> {
    match fs::read_to_string(path) {
        Ok(text) => Ok(Some(serde_json::from_str(&text).with_context(|| format!("{} is corrupt", path.display()))?)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
    }
}

impl Follower {
    /// Opens (or starts) the evaluation in `out` with the flags `wanted`:
    /// reads its settings, configuration, rows and downloaded checkpoints.
    fn open(out: &Path, wanted: Settings, plot_every: u64) -> Result<Follower> {
        let settings_path = out.join("follow.json");
        let settings = match read_json::<Settings>(&settings_path)? {
            Some(have) => {
                let mut same = wanted.clone();
                same.run_id = have.run_id.clone();
                if same != have {
                    bail!(
                        "{} was started with {} {} episodes, seed {}, actuator noise {}: give the same flags, \
                         or another --out",
                        out.display(),
                        have.suite,
                        have.episodes,
                        have.seed,
                        have.actuator_noise.map_or("from the configuration", |on| if on { "on" } else { "off" })
                    );
                }
                have
            }
            // Written once the learner has answered (see `set_run`), so a
            // follower refused at once leaves no settings behind.
            None => wanted,
        };
        let cache = out.join("checkpoints");
        // Temporary files of a download that was killed.
        for entry in fs::read_dir(&cache).with_context(|| format!("cannot list {}", cache.display()))? {
            let path = entry?.path();
            if path.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with('.') && n.ends_with(".tmp")) {
                let _ = fs::remove_file(&path);
            }
        }
        let mut follower = Follower {
            out: out.to_path_buf(),
            cache: cache.clone(),
            settings,
            config: None,
            pid: None,
            rows: Vec::new(),
            pending: BTreeSet::new(),
            since_plot: 0,
            plot_every,
            report_to: None,
        };
        let config_path = out.join("config.toml");
        if config_path.exists() {
            let config = crate::config::load_saved(&config_path)?;
            follower.pid = Some(report::evaluate_pid(&config, follower.episodes(), follower.settings.seed)?);
            follower.config = Some(config);
        }
        let csv = out.join("checkpoints.csv");
        if let Ok(text) = fs::read_to_string(&csv) {
            let mut lines = text.lines();
            if lines.next() != Some(report::checkpoints_header().as_str()) {
                bail!("{} does not start with the checkpoints.csv header", csv.display());
            }
            for line in lines {
                let (_, step, summary) = report::parse_checkpoint_row(line)?;
                if follower.rows.last().is_some_and(|(last, _)| *last >= step) {
                    bail!("{}: step {step} is out of order", csv.display());
                }
                follower.rows.push((step, summary));
            }
        }
        for (step, _) in store::list(&cache)? {
            follower.offer(step);
        }
        Ok(follower)
    }

    fn episodes(&self) -> usize {
        self.settings.episodes as usize
    }

    /// The name in the CSV's `run` column: the run's id, as `eeac report`
    /// names a run by its directory.
    fn run_name(&self) -> &str {
        self.settings.run_id.as_deref().unwrap_or("run")
    }

    /// Records the run the learner serves; a directory follows one run.
    fn set_run(&mut self, id: &str) -> Result<()> {
        match &self.settings.run_id {
            Some(have) if have != id => {
                bail!(
                    "{} follows run `{have}`, but the learner serves run `{id}`: use another --out",
                    self.out.display()
                )
            }
            Some(_) => Ok(()),
            None => {
                self.settings.run_id = Some(id.to_owned());
                let path = self.out.join("follow.json");
                store::write_bytes_atomic(&path, serde_json::to_string_pretty(&self.settings)?.as_bytes())?;
                Ok(())
            }
        }
    }

    /// Fixes the evaluation configuration (the first checkpoint's, or
    /// `--config`): the suite and actuator noise applied, written to
    /// `config.toml` and read back from it, so a restart evaluates in
    /// exactly the same configuration. An existing `config.toml` must agree.
    fn fix_config(&mut self, mut config: Config) -> Result<()> {
        config.task.suite = match self.settings.suite.as_str() {
            "step" => eeac_common::task::Suite::Step,
            "hold" => eeac_common::task::Suite::Hold,
            "cont" => eeac_common::task::Suite::Cont,
            _ => eeac_common::task::Suite::Ep,
        };
        if let Some(on) = self.settings.actuator_noise {
            config.actuator_noise.set_for_evaluation(on);
        }
        let text = config.to_toml_string();
        let config = Config::from_toml_str(&text).context("the evaluation configuration does not read back")?;
        if let Some(have) = &self.config {
            if have.to_toml_string() != config.to_toml_string() {
                bail!("{} holds another evaluation configuration than --config: use another --out", self.out.display());
            }
            return Ok(());
        }
        store::write_bytes_atomic(&self.out.join("config.toml"), text.as_bytes())?;
        self.pid = Some(report::evaluate_pid(&config, self.episodes(), self.settings.seed)?);
        let pid = self.pid.as_ref().expect("just set");
        store::write_bytes_atomic(
            &self.out.join("pid.csv"),
            format!("{}\n{}\n", report::checkpoints_header(), report::checkpoint_row("PID", 0, pid)).as_bytes(),
        )?;
        eprintln!(
            "PID on the same episodes: MAE {:.4} rad/s, motor change {:.2} RPM/step, shaft energy {:.2} J",
            pid.mae_rad_s, pid.mean_motor_delta_rpm, pid.energy_mech_j
        );
        self.config = Some(config);
        Ok(())
    }

    /// Queues a downloaded step unless it has a row already.
    fn offer(&mut self, step: u64) {
        if self.rows.last().is_none_or(|(last, _)| step > *last) {
            self.pending.insert(step);
        }
    }

    /// Whether every checkpoint up to `step` is here.
    fn downloaded_up_to(&self, step: u64) -> bool {
        self.pending.last().copied().max(self.rows.last().map(|r| r.0)).is_some_and(|s| s >= step)
    }

    /// Evaluates every queued checkpoint, oldest first: a row each, the
    /// figures every `plot_every`.
    fn evaluate_pending(&mut self) -> Result<()> {
        while let Some(step) = self.pending.pop_first() {
            let path = self.cache.join(checkpoint::file_name(step));
            let checkpoint = store::load(&path)?;
            if self.config.is_none() {
                let (_, trained) = eeac_common::agent::Agent::from_checkpoint(&checkpoint)?;
                self.fix_config(trained)?;
            }
            let config = self.config.as_ref().expect("fixed above");
            let (summary, _) = report::evaluate_checkpoint(config, &checkpoint, self.episodes(), self.settings.seed)?;
            self.rows.push((step, summary));
            self.write_csv()?;
            let pid = self.pid.as_ref().expect("set with the configuration");
            let s = &self.rows.last().expect("just pushed").1;
            eprintln!(
                "evaluated step {step}: MAE {:.4} rad/s (PID {:.4}), motor change {:.2} RPM/step (PID {:.2}), \
                 shaft energy {:.2} J (PID {:.2}); {} evaluated, {} waiting",
                s.mae_rad_s,
                pid.mae_rad_s,
                s.mean_motor_delta_rpm,
                pid.mean_motor_delta_rpm,
                s.energy_mech_j,
                pid.energy_mech_j,
                self.rows.len(),
                self.pending.len()
            );
            if let Some(r) = self.report_to.as_mut() {
                r.send(v1::Evaluation {
                    step,
                    mae_rad_s: s.mae_rad_s,
                    energy_mech_j: s.energy_mech_j,
                    mean_motor_delta_rpm: s.mean_motor_delta_rpm,
                    suite: self.settings.suite.clone(),
                    episodes: self.settings.episodes,
                });
            }
            self.since_plot += 1;
            if self.since_plot >= self.plot_every {
                self.draw()?;
            }
        }
        Ok(())
    }

    /// Rewrites `checkpoints.csv` with every row, atomically.
    fn write_csv(&self) -> Result<()> {
        let mut text = format!("{}\n", report::checkpoints_header());
        for (step, s) in &self.rows {
            text.push_str(&report::checkpoint_row(self.run_name(), *step, s));
            text.push('\n');
        }
        store::write_bytes_atomic(&self.out.join("checkpoints.csv"), text.as_bytes())?;
        Ok(())
    }

    /// Redraws Fig. 7 and 8.
    fn draw(&mut self) -> Result<()> {
        self.since_plot = 0;
        let Some(pid) = &self.pid else { return Ok(()) };
        if self.rows.is_empty() {
            return Ok(());
        }
        report::draw_fig7_fig8(&self.out, &[(self.run_name().to_owned(), self.rows.clone())], pid)
    }

    /// The end: final figures and a closing line.
    fn finish(mut self, end: &v1::RunEnd) -> Result<()> {
        self.draw()?;
        let how = if end.completed {
            "the run is complete".to_owned()
        } else {
            format!(
                "the run stopped at step {} before its end; run this command again to follow it when it resumes",
                end.final_step
            )
        };
        eprintln!(
            "{} checkpoints evaluated into {} (last at step {}); {how}",
            self.rows.len(),
            self.out.display(),
            self.rows.last().map_or(0, |r| r.0)
        );
        Ok(())
    }
}
