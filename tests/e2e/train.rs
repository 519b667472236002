//! `eeac train` from the outside: a tiny run, its files, reproducibility,
//! resume, interruption, and the checkpoint read by Python.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use eeac_common::agent::{Agent, PolicyController};
use eeac_common::checkpoint::Checkpoint;
use eeac_common::observation::BASE_OBS_DIM as OBS_DIM;
use eeac_learner::tensorboard::{Event, read_records};
use prost::Message;

use crate::{eeac, run, scratch, stderr};

/// A configuration small enough to train in seconds in a debug build:
/// 2 actors × 2 envs × 250 steps = 1000 steps per update, 250-step episodes
/// (so every chunk ends episodes), and a checkpoint every
/// `checkpoint_every_steps`.
pub(crate) fn tiny_toml(checkpoint_every_steps: u64) -> String {
    format!(
        "[ppo]\nnum_steps = 250\nlearning_rate = 0.001\nanneal_lr = false\nreward_scale = 0.1\n\
         [reward]\nkind = \"gymfc\"\n[task]\nep_episode_s = 0.25\n[actuator_noise]\nenabled = false\n\
         [run]\nactors = 2\nenvs_per_actor = 2\ncheckpoint_every_steps = {checkpoint_every_steps}\n"
    )
}

fn tiny_config(dir: &Path) -> PathBuf {
    let path = dir.join("tiny.toml");
    std::fs::write(&path, tiny_toml(4000)).expect("write config");
    path
}

fn train(dir: &Path, out: &str, extra: &[&str]) -> std::process::Output {
    let config = tiny_config(dir);
    let out = dir.join(out);
    let mut args = vec!["train", "--quiet"];
    // A resumed run keeps its own configuration: no --config then.
    if !extra.contains(&"--resume") {
        args.extend_from_slice(&["--config", config.to_str().expect("utf-8")]);
    }
    args.push("--out");
    args.push(out.to_str().expect("utf-8"));
    args.extend_from_slice(extra);
    run(&args)
}

fn progress_rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).expect("progress.csv written");
    text.lines().skip(1).map(|l| l.split(',').map(str::to_owned).collect()).collect()
}

#[test]
fn tiny_run_writes_progress_and_checkpoints_and_learns_its_value() {
    let dir = scratch("train-tiny");
    let out = train(&dir, "run", &["--steps", "12000", "--seed", "5"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let run_dir = dir.join("run");
    let header = std::fs::read_to_string(run_dir.join("progress.csv")).expect("progress");
    let header: Vec<&str> = header.lines().next().expect("header").split(',').collect();
    for name in ["global_step", "charts/SPS", "losses/value_loss", "losses/approx_kl", "losses/clipfrac"] {
        assert!(header.contains(&name), "{name} missing from {header:?}");
    }
    let rows = progress_rows(&run_dir.join("progress.csv"));
    assert_eq!(rows.len(), 12, "one row per 1000-step update");
    assert_eq!(rows[11][0], "12000");
    let vl = header.iter().position(|h| *h == "losses/value_loss").expect("column");
    let first: f64 = rows[0][vl].parse().expect("number");
    let last: f64 = rows[11][vl].parse().expect("number");
    assert!(last < first, "value loss {first} -> {last}");
    // Checkpoints every 4000 steps, and the final one.
    let ckpts: Vec<String> = std::fs::read_dir(run_dir.join("checkpoints"))
        .expect("checkpoints")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    let mut ckpts = ckpts;
    ckpts.sort();
    assert_eq!(ckpts, ["step-000004000.safetensors", "step-000008000.safetensors", "step-000012000.safetensors"]);
    let config = std::fs::read_to_string(run_dir.join("config.toml")).expect("config written");
    assert!(config.contains("total_steps = 12000"), "{config}");
}

#[test]
fn closing_evaluation_names_its_episodes_and_adds_the_default_task() {
    let dir = scratch("train-closing");
    let config = tiny_config(&dir);
    let args = |out: &str, extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = ["train", "--config", config.to_str().expect("utf-8"), "--steps", "2000", "--out"]
            .map(str::to_owned)
            .to_vec();
        a.push(dir.join(out).to_str().expect("utf-8").to_owned());
        a.extend(extra.iter().map(|s| (*s).to_owned()));
        a
    };
    let said = |a: Vec<String>| {
        let out = run(&a.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(out.status.success(), "{}", stderr(&out));
        stderr(&out)
    };
    // The tiny run trains on 0.25 s episodes: the closing evaluation flies
    // those, and the default task's 1 s ones as well.
    let own = said(args("short", &[]));
    assert!(own.contains("final policy on 20 `ep` episodes of 0.25 s (the run's [task]"), "{own}");
    assert!(own.contains("final policy on 20 `ep` episodes of 1 s (the default [task]"), "{own}");
    // On the default task there is one line.
    std::fs::write(&config, tiny_toml(4000).replace("ep_episode_s = 0.25", "ep_episode_s = 1.0")).expect("write");
    let default = said(args("default", &[]));
    assert_eq!(default.matches("final policy on").count(), 1, "{default}");
    assert!(default.contains("episodes of 1 s (the run's [task]"), "{default}");
}

#[test]
fn same_seed_gives_bit_identical_checkpoints_and_another_seed_does_not() {
    let dir = scratch("train-repro");
    for (name, seed) in [("a", "9"), ("b", "9"), ("c", "10")] {
        let out = train(&dir, name, &["--steps", "3000", "--seed", seed]);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let read = |name: &str| std::fs::read(dir.join(name).join("checkpoints/step-000003000.safetensors")).expect("ckpt");
    let (a, b, c) = (read("a"), read("b"), read("c"));
    // The run id (directory name) is in the metadata; compare the tensors.
    let tensors = |bytes: &[u8]| Checkpoint::from_bytes(bytes).expect("verifies").tensors;
    assert_eq!(tensors(&a), tensors(&b));
    assert_ne!(tensors(&a), tensors(&c));
}

#[test]
fn eeac_kernel_forces_a_path_and_each_path_reproduces_itself() {
    let dir = scratch("train-kernel");
    let config = tiny_config(&dir);
    let train_on = |name: &str, kernel: &str| {
        let out_dir = dir.join(name);
        let out = eeac()
            .env("EEAC_KERNEL", kernel)
            .args(["train", "--quiet", "--steps", "2000", "--config", config.to_str().expect("utf-8"), "--out"])
            .arg(&out_dir)
            .output()
            .expect("the eeac binary starts");
        (out, out_dir.join("checkpoints/step-000002000.safetensors"))
    };
    let tensors = |path: &Path| {
        Checkpoint::from_bytes(&std::fs::read(path).expect("checkpoint written")).expect("verifies").tensors
    };
    // A wrong name is refused before anything runs.
    let (out, path) = train_on("bogus", "sse9");
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("unknown kernel path \"sse9\""), "{}", stderr(&out));
    assert!(!path.exists());
    // Portable twice: the same bits.
    let (a, pa) = train_on("portable-a", "portable");
    let (b, pb) = train_on("portable-b", "portable");
    assert!(a.status.success() && b.status.success(), "{}{}", stderr(&a), stderr(&b));
    assert_eq!(tensors(&pa), tensors(&pb));
    // The best path of this CPU (the default) reproduces itself too; a fused
    // one differs from portable in the last bits, which training amplifies.
    let (c, pc) = train_on("best-a", "");
    let (d, pd) = train_on("best-b", "");
    assert!(c.status.success() && d.status.success(), "{}{}", stderr(&c), stderr(&d));
    assert_eq!(tensors(&pc), tensors(&pd));
    if eeac_common::nn::Kernel::detect().fused() {
        assert_ne!(tensors(&pa), tensors(&pc));
    }
}

#[test]
fn checkpoint_round_trips_and_matches_numpy() {
    let dir = scratch("train-numpy");
    let out = train(&dir, "run", &["--steps", "2000"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let path = dir.join("run/checkpoints/step-000002000.safetensors");
    let checkpoint = Checkpoint::from_bytes(&std::fs::read(&path).expect("read")).expect("verifies");
    let (agent, _) = Agent::from_checkpoint(&checkpoint).expect("loads");
    let obs: Vec<f32> = (0..16 * OBS_DIM).map(|k| ((k * 7919) % 1000) as f32 / 100.0 - 5.0).collect();
    let mut actions = vec![0.0f32; 16 * 4];
    PolicyController::new(&agent).act_batch(&obs, &mut actions);
    // Reloading gives identical outputs.
    let (again, _) = Agent::from_checkpoint(&Checkpoint::from_bytes(&std::fs::read(&path).expect("read")).expect("ok"))
        .expect("loads");
    let mut actions2 = vec![0.0f32; 16 * 4];
    PolicyController::new(&again).act_batch(&obs, &mut actions2);
    assert_eq!(actions, actions2);

    let Some(python) = std::env::var_os("EEAC_PYTHON") else {
        assert!(std::env::var_os("CI").is_none(), "CI must set EEAC_PYTHON (see .ci/run)");
        eprintln!("EEAC_PYTHON is not set: skipping the numpy comparison");
        return;
    };
    let cases = dir.join("cases.json");
    let rows = |v: &[f32], n: usize| -> Vec<Vec<f32>> { v.chunks(n).map(<[f32]>::to_vec).collect() };
    let json = format!("{{\"obs\": {:?}, \"actions\": {:?}}}", rows(&obs, OBS_DIM), rows(&actions, 4));
    std::fs::write(&cases, json).expect("write cases");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_checkpoint.py");
    let out = std::process::Command::new(python).arg(script).arg(&path).arg(&cases).output().expect("python starts");
    assert!(
        out.status.success(),
        "numpy disagrees: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{}", String::from_utf8_lossy(&out.stdout));
    // The comparison can fail: actions off by 1e-4 are caught.
    let mut off = actions.clone();
    off[5] += 1e-4;
    std::fs::write(&cases, format!("{{\"obs\": {:?}, \"actions\": {:?}}}", rows(&obs, OBS_DIM), rows(&off, 4)))
        .expect("write cases");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_checkpoint.py");
    let python = std::env::var_os("EEAC_PYTHON").expect("checked above");
    let out = std::process::Command::new(python).arg(script).arg(&path).arg(&cases).output().expect("python starts");
    assert!(!out.status.success(), "a 1e-4 error went unnoticed");
}

#[test]
fn an_existing_run_needs_resume_and_resume_continues_it() {
    let dir = scratch("train-resume");
    assert!(train(&dir, "run", &["--steps", "2000"]).status.success());
    let again = train(&dir, "run", &["--steps", "2000"]);
    assert!(!again.status.success());
    assert!(stderr(&again).contains("--resume"), "{}", stderr(&again));
    let resumed = train(&dir, "run", &["--steps", "4000", "--resume"]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    let rows = progress_rows(&dir.join("run/progress.csv"));
    let steps: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(steps, ["1000", "2000", "3000", "4000"]);
    assert!(dir.join("run/checkpoints/step-000004000.safetensors").exists());
    // Resuming a run without checkpoints is a clear error.
    let none = train(&dir, "empty", &["--resume"]);
    assert!(!none.status.success());
    assert!(stderr(&none).contains("no valid checkpoint"), "{}", stderr(&none));
    // Flags that would change the run are refused, not ignored.
    let seed = train(&dir, "run", &["--resume", "--seed", "4"]);
    assert!(!seed.status.success() && stderr(&seed).contains("only --steps may change"), "{}", stderr(&seed));
}

#[test]
fn interrupt_writes_a_final_checkpoint_and_exits_cleanly() {
    let dir = scratch("train-sigint");
    let config = tiny_config(&dir);
    let out = dir.join("run");
    let child = eeac()
        .args(["train", "--quiet", "--steps", "100000000", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .stderr(Stdio::piped())
        .spawn()
        .expect("eeac starts");
    // Wait until training is under way (a few updates in progress.csv).
    let deadline = Instant::now() + Duration::from_secs(60);
    while progress_len(&out) < 3 {
        assert!(Instant::now() < deadline, "training did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    crate::grpc::interrupt(&child);
    let output = child.wait_with_output().expect("eeac exits");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let rows = progress_rows(&out.join("progress.csv"));
    let last_step = &rows.last().expect("rows")[0];
    let final_ckpt = out.join(format!("checkpoints/step-{:0>9}.safetensors", last_step));
    assert!(final_ckpt.exists(), "no final checkpoint at step {last_step}");
    Checkpoint::from_bytes(&std::fs::read(final_ckpt).expect("read")).expect("final checkpoint verifies");
}

#[test]
fn train_stops_with_an_error_when_every_actor_fails() {
    // A learner without the shm plane refuses both shm actors: `eeac train`
    // must say so and exit, not wait for actors forever.
    let dir = scratch("train-actors-fail");
    let config = tiny_config(&dir);
    let start = Instant::now();
    let out = eeac()
        .args(["train", "--quiet", "--steps", "4000", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.join("run"))
        .env("EEAC_NO_SHM", "1")
        .output()
        .expect("eeac runs");
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("every actor process failed") && err.contains("no shared-memory data plane"), "{err}");
    assert!(start.elapsed() < Duration::from_secs(60), "took {:?}", start.elapsed());
}

fn progress_len(run: &Path) -> usize {
    std::fs::read_to_string(run.join("progress.csv")).map_or(0, |t| t.lines().count().saturating_sub(1))
}

#[test]
fn report_evaluates_checkpoints_and_draws_the_figures() {
    let dir = scratch("report");
    assert!(train(&dir, "a", &["--steps", "3000", "--seed", "1"]).status.success());
    assert!(train(&dir, "b", &["--steps", "2000", "--seed", "2"]).status.success());
    let out = dir.join("report");
    let result = run(&[
        "report",
        "--run",
        dir.join("a").to_str().expect("utf-8"),
        "--run",
        dir.join("b").to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
        "--episodes",
        "2",
    ]);
    assert!(result.status.success(), "{}", stderr(&result));
    for f in ["learning", "fig7", "fig8", "fig9"] {
        let png = std::fs::read(out.join(format!("{f}.png"))).expect("png written");
        assert_eq!(&png[..4], b"\x89PNG", "{f}");
        assert!(out.join(format!("{f}.svg")).exists(), "{f}.svg");
    }
    let csv = std::fs::read_to_string(out.join("checkpoints.csv")).expect("csv");
    // Run a has checkpoints at 3000 (final) only: every 4000 was never
    // reached; run b at 2000. One row each plus the header.
    assert_eq!(csv.lines().count(), 3, "{csv}");
    let md = std::fs::read_to_string(out.join("summary.md")).expect("summary");
    assert!(md.contains("| PID |") && md.contains("| a @ 3000 |") && md.contains("| b @ 2000 |"), "{md}");
    // The ranking: the PID and both runs, each with a rank on every metric.
    let ranking = md.split("## Ranking").nth(1).expect("a ranking section");
    let rows: Vec<&str> = ranking.lines().filter(|l| l.starts_with("| ") && !l.starts_with("| controller")).collect();
    assert_eq!(rows.len(), 3, "{ranking}");
    for name in ["PID", "a", "b"] {
        let row = rows.iter().find(|r| r.starts_with(&format!("| {name} |"))).expect("a row");
        assert_eq!(row.matches(" (").count(), 7, "a rank per metric: {row}");
    }
    // TensorBoard: each run's evaluated checkpoints as eval/ scalars equal
    // to checkpoints.csv, and the figures as images.
    let events = |dir: &Path| -> Vec<Event> {
        let file = std::fs::read_dir(dir).expect("tb dir").next().expect("an event file").expect("entry").path();
        let bytes = std::fs::read(file).expect("read");
        read_records(&bytes).expect("valid records").iter().map(|r| Event::decode(*r).expect("event")).collect()
    };
    let a = events(&out.join("tb/runs/a"));
    let mae = a[1].summary.as_ref().expect("summary").value.iter().find(|v| v.tag == "eval/mae_rad_s").expect("mae");
    let csv_mae: f64 = csv.lines().nth(1).expect("row a").split(',').nth(2).expect("mae").parse().expect("number");
    assert_eq!((a[1].step, mae.simple_value), (3000, Some(csv_mae as f32)));
    let figures = events(&out.join("tb/figures"));
    let tags: Vec<&str> =
        figures[1..].iter().map(|e| e.summary.as_ref().expect("summary").value[0].tag.as_str()).collect();
    assert_eq!(tags, ["figures/learning", "figures/fig7", "figures/fig8", "figures/fig9"]);
    let img = figures[2].summary.as_ref().expect("summary").value[0].image.as_ref().expect("an image");
    assert_eq!(img.encoded_image_string, std::fs::read(out.join("fig7.png")).expect("png"));
    assert!(events(&out.join("tb/PID")).len() == 3, "the PID at the first and last step");
}

#[test]
fn bench_reports_every_benchmark() {
    let dir = scratch("bench");
    let figure = dir.join("bench.png");
    let out = run(&[
        "bench",
        "--rounds",
        "1",
        "--train-steps",
        "2000",
        "--json",
        "--figure",
        figure.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&crate::stdout(&out)).expect("json");
    let names: Vec<&str> = v.as_array().expect("array").iter().map(|m| m["name"].as_str().expect("name")).collect();
    assert_eq!(
        names,
        [
            "env/vec256/physics",
            "env/vec256/full",
            "cpu/fma-peak",
            "policy/act256",
            "policy/sample256",
            "learner/mb32",
            "learner/mb32/1thread",
            "learner/mb32/2threads",
            "learner/mb512",
            "learner/steady",
            "learner/gflops",
            "learner/peak-fraction",
            "grpc/ingest",
            "shm/ingest",
            "shm/broadcast8/p50",
            "shm/broadcast8/p99",
            "os/wake8/p50",
            "os/wake8/p99",
            "train/inproc",
            "train/shm",
            "train/grpc",
            "follow/without",
            "follow/with",
            "status/without",
            "status/with",
            "train/actors1/envs10",
            "train/actors1/envs32",
            "train/actors1/envs128",
            "train/actors2/envs10",
            "train/actors2/envs32",
            "train/actors2/envs128"
        ]
    );
    assert!(figure.exists() && figure.with_extension("svg").exists(), "the in-turn groups are drawn");
    for m in v.as_array().expect("array") {
        let median = m["median"].as_f64().expect("number");
        assert!(median > 0.0 && median.is_finite(), "{m}");
        assert!(m["min"].as_f64() <= Some(median) && Some(median) <= m["max"].as_f64(), "{m}");
    }
}

/// The pid of the child of `parent` whose command line is `eeac actor ...
/// --id <id> ...`, if one runs.
fn actor_child(parent: u32, id: u32) -> Option<u32> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Some(pid) = entry.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // The parent pid is the second field after the parenthesised name.
        let ppid = stat.rsplit_once(") ").and_then(|(_, rest)| rest.split(' ').nth(1)).and_then(|p| p.parse().ok());
        if ppid != Some(parent) {
            continue;
        }
        let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else { continue };
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        let has = |a: &str| args.contains(&a.as_bytes());
        if has("actor") && args.windows(2).any(|w| w[0] == b"--id" && w[1] == id.to_string().as_bytes()) {
            return Some(pid);
        }
    }
    None
}

#[test]
fn train_restarts_a_killed_actor_process_and_finishes() {
    let dir = scratch("train-supervise");
    let config = dir.join("tiny.toml");
    std::fs::write(&config, format!("{}straggler_deadline_s = 5.0\n", tiny_toml(4000))).expect("write config");
    let mut train = eeac()
        .args(["train", "--quiet", "--steps", "1500000", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.join("run"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("eeac train starts");
    let parent = train.id();
    let wait_for_actor = |not: Option<u32>| {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(pid) = actor_child(parent, 1).filter(|p| Some(*p) != not) {
                return pid;
            }
            assert!(Instant::now() < deadline, "no (new) actor 1 process");
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    let mut killed = None;
    for _ in 0..2 {
        let pid = wait_for_actor(killed);
        // Let it join before it dies (the run must outlast both restarts).
        std::thread::sleep(Duration::from_millis(500));
        crate::grpc::signal(pid, "9");
        killed = Some(pid);
    }
    let deadline = Instant::now() + Duration::from_secs(240);
    let status = loop {
        if let Some(s) = train.try_wait().expect("wait") {
            break s;
        }
        if Instant::now() > deadline {
            let _ = train.kill();
            panic!("eeac train did not finish");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut train.stderr.take().expect("stderr"), &mut err).expect("stderr");
    assert!(status.success(), "{err}");
    assert_eq!(err.matches("actor process 1 exited with signal: 9").count(), 2, "{err}");
    assert!(err.contains("restart 2 of at most 5 in 60 s"), "{err}");
    assert_eq!(err.matches("actor process 1 restarted").count(), 2, "{err}");
    // Updates without actor 1 are half as long, so the last one may end past
    // the target: the final checkpoint is the first at or after it.
    let last = std::fs::read_dir(dir.join("run/checkpoints"))
        .expect("checkpoints")
        .filter_map(|e| e.ok()?.file_name().to_str()?.strip_prefix("step-")?.strip_suffix(".safetensors")?.parse().ok())
        .max()
        .unwrap_or(0u64);
    assert!((1_500_000..1_501_000).contains(&last), "final checkpoint at {last}; {err}");
}

#[test]
fn checkpoints_verify_passes_good_files_and_names_each_bad_one() {
    let dir = scratch("train-verify");
    assert!(train(&dir, "run", &["--steps", "2000"]).status.success());
    let ckpts = dir.join("run/checkpoints");
    let ok = run(&["checkpoints", "verify", ckpts.to_str().expect("utf-8")]);
    assert!(ok.status.success(), "{}", stderr(&ok));
    let text = crate::stdout(&ok);
    assert!(text.contains("ok ") && text.contains("step 2000"), "{text}");
    // A torn write (half a file) and a flipped bit: both reported by name.
    let good = std::fs::read(ckpts.join("step-000002000.safetensors")).expect("checkpoint");
    std::fs::write(ckpts.join("torn.safetensors.tmp"), &good[..good.len() / 2]).expect("write");
    let mut flipped = good.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 1;
    let flipped_path = dir.join("flipped.safetensors");
    std::fs::write(&flipped_path, &flipped).expect("write");
    let bad = run(&["checkpoints", "verify", ckpts.to_str().expect("utf-8"), flipped_path.to_str().expect("utf-8")]);
    assert!(!bad.status.success());
    let text = crate::stdout(&bad);
    assert!(text.contains("BAD") && text.contains("torn.safetensors.tmp"), "{text}");
    assert!(text.contains("flipped.safetensors") && text.contains("checksum mismatch"), "{text}");
    assert!(stderr(&bad).contains("2 of 3 checkpoint files do not verify"), "{}", stderr(&bad));
    // Nothing to verify is an error, not a pass.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).expect("mkdir");
    let none = run(&["checkpoints", "verify", empty.to_str().expect("utf-8")]);
    assert!(!none.status.success() && stderr(&none).contains("no checkpoint files"), "{}", stderr(&none));
}
