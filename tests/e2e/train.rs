//! `eeac train` from the outside: a tiny run, its files, reproducibility,
//! resume, interruption, and the checkpoint read by Python.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use eeac_common::agent::{Agent, PolicyController};
use eeac_common::checkpoint::Checkpoint;
use eeac_common::observation::BASE_OBS_DIM as OBS_DIM;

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
    let status =
        std::process::Command::new("kill").args(["-INT", &child.id().to_string()]).status().expect("kill runs");
    assert!(status.success());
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
}

#[test]
fn bench_reports_every_benchmark() {
    let out = run(&["bench", "--rounds", "1", "--train-steps", "2000", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&crate::stdout(&out)).expect("json");
    let names: Vec<&str> = v.as_array().expect("array").iter().map(|m| m["name"].as_str().expect("name")).collect();
    assert_eq!(
        names,
        [
            "env/vec256/physics",
            "env/vec256/full",
            "policy/act256",
            "policy/sample256",
            "learner/mb32",
            "learner/mb512",
            "grpc/ingest",
            "shm/ingest",
            "shm/broadcast8/p50",
            "shm/broadcast8/p99",
            "os/wake8/p50",
            "os/wake8/p99",
            "train/inproc",
            "train/shm",
            "train/grpc"
        ]
    );
    for m in v.as_array().expect("array") {
        let median = m["median"].as_f64().expect("number");
        assert!(median > 0.0 && median.is_finite(), "{m}");
        assert!(m["min"].as_f64() <= Some(median) && Some(median) <= m["max"].as_f64(), "{m}");
    }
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
