//! A recurrent policy (`ppo.recurrent = "gru"`) from the outside: the same
//! bits over every transport and seed, resume, `eeac eval` of its
//! checkpoints, the live evaluator, `eeac report` and `eeac sweep`, and the
//! configuration's checks (its export is compared with a trace in
//! `export.rs`).

use std::path::{Path, PathBuf};

use eeac_common::checkpoint::Checkpoint;

use crate::train::tiny_toml;
use crate::{run, scratch, stderr, stdout};

/// [`tiny_toml`] with a GRU of 8 units trained on 25-step segments, two
/// per minibatch.
fn recurrent_config(dir: &Path) -> PathBuf {
    let path = dir.join("gru.toml");
    let toml = tiny_toml(1000).replacen(
        "[ppo]\n",
        "[ppo]\nrecurrent = \"gru\"\ngru_hidden = 8\nbptt_steps = 25\nminibatch_size = 50\n",
        1,
    );
    std::fs::write(&path, toml).expect("write config");
    path
}

fn train(dir: &Path, out: &str, extra: &[&str]) -> std::process::Output {
    let (config, out) = (recurrent_config(dir), dir.join(out));
    let mut args = vec!["train", "--quiet", "--out", out.to_str().expect("utf-8")];
    // A resumed run keeps its own configuration: no --config then.
    if !extra.contains(&"--resume") {
        args.extend_from_slice(&["--config", config.to_str().expect("utf-8")]);
    }
    args.extend_from_slice(extra);
    run(&args)
}

fn tensors(dir: &Path, run: &str, step: u64) -> std::collections::BTreeMap<String, eeac_common::checkpoint::Tensor> {
    let path = dir.join(run).join(format!("checkpoints/step-{step:09}.safetensors"));
    Checkpoint::from_bytes(&std::fs::read(&path).expect("checkpoint")).expect("verifies").tensors
}

#[test]
fn recurrent_runs_are_bit_identical_over_shm_grpc_and_inproc() {
    let dir = scratch("gru-repro");
    for (name, transport, seed) in
        [("s1", "shm", "9"), ("s2", "shm", "9"), ("g1", "grpc", "9"), ("i1", "inproc", "9"), ("other", "inproc", "10")]
    {
        let out = train(&dir, name, &["--transport", transport, "--steps", "2000", "--seed", seed]);
        assert!(out.status.success(), "{name}: {}", stderr(&out));
    }
    let a = tensors(&dir, "s1", 2000);
    assert_eq!(a["policy.gru.weight_hh"].shape, vec![24, 8]);
    assert_eq!(a, tensors(&dir, "s2", 2000), "two shm runs differ");
    assert_eq!(a, tensors(&dir, "g1", 2000), "grpc differs from shm");
    assert_eq!(a, tensors(&dir, "i1", 2000), "inproc differs from shm");
    assert_ne!(a, tensors(&dir, "other", 2000), "another seed gave the same run");
}

#[test]
fn a_recurrent_run_resumes_and_its_checkpoints_evaluate() {
    let dir = scratch("gru-resume");
    let first = train(&dir, "run", &["--steps", "2000"]);
    assert!(first.status.success(), "{}", stderr(&first));
    let resumed = train(&dir, "run", &["--steps", "3000", "--resume"]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    // It continued from the 2000-step checkpoint (its Adam state too).
    let read = |step: u64| {
        let path = dir.join(format!("run/checkpoints/step-{step:09}.safetensors"));
        Checkpoint::from_bytes(&std::fs::read(path).expect("checkpoint")).expect("verifies")
    };
    let (before, after) = (read(2000), read(3000));
    assert_eq!((after.meta.updates, after.meta.policy_version), (3, 3));
    assert_ne!(before.tensors["policy.gru.weight_ih"], after.tensors["policy.gru.weight_ih"]);

    let ckpt = dir.join("run/checkpoints/step-000003000.safetensors");
    let ckpt = ckpt.to_str().expect("utf-8");
    let eval = |seed: &str| {
        let out = run(&["eval", "--controller", ckpt, "--suite", "ep", "--episodes", "2", "--seed", seed, "--json"]);
        assert!(out.status.success(), "{}", stderr(&out));
        let v: serde_json::Value = serde_json::from_str(&stdout(&out)).expect("json");
        v["summary"].clone()
    };
    // Each episode starts from a zero state: the same seed, the same result.
    assert_eq!(eval("4"), eval("4"));

    // Its checkpoints export, with the state to keep said.
    let out =
        run(&["export", "--controller", ckpt, "--format", "onnx", "-o", dir.join("p.onnx").to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("the policy is recurrent") && stdout(&out).contains("h_in[0:8]"), "{}", stdout(&out));
}

#[test]
fn recurrent_settings_are_checked_naming_the_key() {
    let dir = scratch("gru-config");
    for (setting, key) in [
        ("bptt_steps = 30\n", "ppo.bptt_steps"),
        ("bptt_steps = 25\nminibatch_size = 60\n", "ppo.bptt_steps"),
        ("gru_hidden = 0\n", "ppo.gru_hidden"),
        ("gru_hidden = 65\n", "ppo.gru_hidden"),
        ("recurrent = \"lstm\"\n", "recurrent"),
    ] {
        let path = dir.join("bad.toml");
        let toml = tiny_toml(1000).replacen("[ppo]\n", &format!("[ppo]\nrecurrent = \"gru\"\n{setting}"), 1);
        // A repeated key is itself an error; keep the last spelling.
        let toml = if setting.starts_with("recurrent") { toml.replacen("recurrent = \"gru\"\n", "", 1) } else { toml };
        std::fs::write(&path, toml).expect("write config");
        let out = run(&[
            "train",
            "--quiet",
            "--config",
            path.to_str().expect("utf-8"),
            "--out",
            dir.join("x").to_str().expect("utf-8"),
        ]);
        assert!(!out.status.success(), "{setting} accepted");
        assert!(stderr(&out).contains(key), "{setting}: {}", stderr(&out));
    }
}

/// The live evaluator, `eeac report` and `eeac sweep` take a recurrent run:
/// the evaluator beside a gRPC run scores every checkpoint as it lands,
/// with exactly the rows `eeac report` writes afterwards, and a sweep
/// whose base is the recurrent configuration trains, scores and
/// summarises its point.
#[test]
fn the_live_evaluator_report_and_sweep_take_a_recurrent_run() {
    let dir = scratch("gru-tools");
    let config = recurrent_config(&dir);
    let evals = dir.join("evals");
    let out = crate::eeac()
        .args(["train", "--transport", "grpc", "--quiet", "--steps", "3000", "--eval-follow", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.join("run"))
        .arg("--eval-out")
        .arg(&evals)
        .output()
        .expect("train runs");
    assert!(out.status.success(), "{}", stderr(&out));
    let followed = std::fs::read_to_string(evals.join("checkpoints.csv")).expect("the evaluator's rows");
    let steps: Vec<&str> = followed.lines().skip(1).map(|l| l.split(',').nth(1).expect("step column")).collect();
    assert_eq!(steps, ["1000", "2000", "3000"], "{followed}");

    let report = dir.join("report");
    let out = run(&[
        "report",
        "--run",
        dir.join("run").to_str().expect("utf-8"),
        "--out",
        report.to_str().expect("utf-8"),
        "--episodes",
        "20",
        "--seed",
        "0",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(followed, std::fs::read_to_string(report.join("checkpoints.csv")).expect("report csv"));

    let grid = dir.join("grid.toml");
    std::fs::write(&grid, "base = \"gru.toml\"\nsteps = 2000\n[[point]]\nname = \"gru\"\nset = {}\n").expect("grid");
    let out = run(&[
        "sweep",
        "--grid",
        grid.to_str().expect("utf-8"),
        "--seeds",
        "1",
        "--episodes",
        "2",
        "--quiet",
        "--out",
        dir.join("sweep").to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let results = std::fs::read_to_string(dir.join("sweep/results.csv")).expect("results.csv");
    let policy_rows: Vec<&str> = results.lines().filter(|l| l.contains(",policy,")).collect();
    // Four suites (`ep`, `step`, `hold`, `cont`), noise off and on.
    assert_eq!(policy_rows.len(), 8, "{results}");
    let checkpoint = dir.join("sweep/runs/0-gru/s1/checkpoints/step-000002000.safetensors");
    let tensors =
        Checkpoint::from_bytes(&std::fs::read(&checkpoint).expect("the point's checkpoint")).expect("verifies");
    assert!(tensors.tensors.contains_key("policy.gru.weight_hh"), "the point trained a recurrent policy");
}
