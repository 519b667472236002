//! `eeac export` from the outside: a trained checkpoint exported to ONNX
//! (run by onnxruntime, checked by onnx.checker) and to C (compiled with
//! `cc -std=c99 -Wall -Werror` and a driver), each compared with the actions
//! of a real `eeac eval --trace`; a recurrent policy's over the trace's
//! whole episode, its state fed back from step to step, and a residual
//! policy's (its PID in the export) against the duty the trace applied, its
//! PID's duty alone bit for bit.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use eeac_common::Config;
use eeac_common::checkpoint::Checkpoint;
use eeac_common::pid::PidController;

use crate::train::tiny_toml;
use crate::{run, scratch, stderr, stdout};

/// The tolerance the exports are held to against eeac's own actions.
const TOLERANCE: f64 = 1e-5;

/// Trains a tiny run (2000 steps) into `dir/name` with `obs_toml` appended
/// to the tiny configuration (or, for [`LINEAR`], the linear head set; for
/// [`GRU`] and [`GRU_EXTENDED`], a recurrent policy; for [`RESIDUAL`],
/// [`RESIDUAL_GRU`] and [`RESIDUAL_GYRO`], a residual policy on the `best`
/// preset's PID),
/// writes a 5 s `step`-suite trace of its
/// checkpoint, and returns (run directory, trace path).
fn trained_with_trace(dir: &Path, name: &str, obs_toml: &str) -> (PathBuf, PathBuf) {
    let config = dir.join(format!("{name}.toml"));
    let tiny = tiny_toml(4000);
    let text = match obs_toml {
        LINEAR => tiny.replacen("[ppo]\n", "[ppo]\nhead = \"linear\"\n", 1),
        GRU => tiny.replacen("[ppo]\n", GRU_PPO, 1),
        GRU_EXTENDED => tiny.replacen("[ppo]\n", GRU_PPO, 1) + EXTENDED,
        RESIDUAL => on_best_pid(&tiny),
        RESIDUAL_GRU => on_best_pid(&(tiny.replacen("[ppo]\n", GRU_PPO, 1) + "[obs]\nprevious_action = true\n")),
        RESIDUAL_GYRO => on_best_pid(&(tiny + GYRO)),
        obs => tiny + obs,
    };
    std::fs::write(&config, text).expect("write config");
    let run_dir = dir.join(name);
    let out = run(&[
        "train",
        "--quiet",
        "--config",
        config.to_str().expect("utf-8"),
        "--out",
        run_dir.to_str().expect("utf-8"),
        "--steps",
        "2000",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let trace = dir.join(format!("{name}-trace.csv"));
    let out = run(&[
        "eval",
        "--controller",
        "latest",
        "--run",
        run_dir.to_str().expect("utf-8"),
        "--suite",
        "step",
        "--episodes",
        "1",
        "--trace",
        trace.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    (run_dir, trace)
}

/// The paper's observation; and every extension at once (integral,
/// previous duty, two past frames: 28 values).
const PAPER: &str = "";
const EXTENDED: &str = "[obs]\nerror_integral = true\nprevious_action = true\nhistory = 2\n";
/// The integral, the gyro's rate and the duty residual (17 values): ONNX
/// only.
const RATE: &str = "[obs]\nerror_integral = true\nmeasured_rate = true\nduty_residual = true\n";
/// The integral and the gyro's rate (13 values), which `eeac_policy_step`
/// takes beside the base observation.
const GYRO: &str = "[obs]\nerror_integral = true\nmeasured_rate = true\n";
/// The integral with conditional integration: it integrates an axis only
/// while its error is within 1 rad/s (10 values).
const BANDED: &str = "[obs]\nerror_integral = true\nintegral_limit_rad = 0.2\nintegral_band_rad_s = 1.0\n";
/// A critic-only input (the actuator noise state, 4 values) that the
/// exports leave out: the trace has 11 columns, the model 7 inputs.
const CRITIC: &str = "[obs]\ncritic_actuator_noise = true\n";
/// The linear head (GymFC's PPO): its actions leave [0, 1], which the
/// exports clip as the environment does.
const LINEAR: &str = "linear head";
/// A recurrent policy on the paper's observation: a GRU of 8 units, as
/// `recurrent.rs` trains one ([`GRU_PPO`]).
const GRU: &str = "gru";
/// A recurrent policy with every extension the C step function builds
/// ([`EXTENDED`]).
const GRU_EXTENDED: &str = "gru with extensions";
/// The `[ppo]` keys of [`GRU`]: 8 units trained on 25-step segments, two
/// per minibatch (`bptt_steps` divides `num_steps` and `minibatch_size`).
const GRU_PPO: &str = "[ppo]\nrecurrent = \"gru\"\ngru_hidden = 8\nbptt_steps = 25\nminibatch_size = 50\n";
/// A residual policy on the `best` preset's command-limited PID, with
/// that preset's error integral (0.02 rad), linear head and exploration
/// std ([`on_best_pid`]): 10 inputs.
const RESIDUAL: &str = "residual";
/// [`RESIDUAL`] with a GRU of 8 units ([`GRU_PPO`]) and the previous duty
/// observed too, which the C step function keeps as the total duty: 14
/// inputs.
const RESIDUAL_GRU: &str = "residual gru";
/// [`RESIDUAL`] with the gyro's rate observed too, which `eeac_policy_step`
/// takes beside the base observation and the target: 13 inputs.
const RESIDUAL_GYRO: &str = "residual gyro";

/// The configuration `toml` with the `best` preset's residual PID, its
/// error integral (kept with any other `[obs]` key `toml` sets), its head
/// and its exploration std.
fn on_best_pid(toml: &str) -> String {
    let best = Config::preset("best").expect("the best preset loads");
    let mut config = Config::from_toml_str(toml).expect("the tiny configuration loads");
    config.residual = best.residual.clone();
    config.obs.error_integral = best.obs.error_integral;
    config.obs.integral_limit_rad = best.obs.integral_limit_rad;
    config.ppo.head = best.ppo.head;
    config.ppo.log_std_init = best.ppo.log_std_init;
    config.to_toml_string()
}

/// Exports the newest checkpoint of `run_dir` in `format` to `out`.
fn export(run_dir: &Path, format: &str, out: &Path) {
    let result = try_export(run_dir, format, out);
    assert!(result.status.success(), "{}", stderr(&result));
    assert!(stdout(&result).contains("tensors_sha256"), "{}", stdout(&result));
}

/// `eeac export --controller latest --run RUN_DIR --format FORMAT -o OUT`,
/// whatever its outcome.
fn try_export(run_dir: &Path, format: &str, out: &Path) -> std::process::Output {
    run(&[
        "export",
        "--controller",
        "latest",
        "--run",
        run_dir.to_str().expect("utf-8"),
        "--format",
        format,
        "-o",
        out.to_str().expect("utf-8"),
    ])
}

/// A trace's observation columns and commanded actions (clipped to [0, 1],
/// as the environment applies them).
fn read_trace(path: &Path) -> (Vec<Vec<f32>>, Vec<[f64; 4]>) {
    let text = std::fs::read_to_string(path).expect("trace written");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let obs_at = header.iter().position(|h| *h == "obs0").expect("observation columns");
    let act_at = header.iter().position(|h| *h == "action1").expect("action columns");
    let mut obs = Vec::new();
    let mut actions = Vec::new();
    for line in lines {
        let fields: Vec<f64> = line.split(',').map(|f| f.parse().expect("number")).collect();
        obs.push(fields[obs_at..].iter().map(|&v| v as f32).collect());
        actions.push(std::array::from_fn(|k| fields[act_at + k].clamp(0.0, 1.0)));
    }
    (obs, actions)
}

/// The interpreter of `.ci/run`'s virtual environment, or `None` (with the
/// reason printed) outside CI when it is not set.
fn python() -> Option<std::ffi::OsString> {
    match std::env::var_os("EEAC_PYTHON") {
        Some(p) => Some(p),
        None => {
            assert!(std::env::var_os("CI").is_none(), "CI must set EEAC_PYTHON (see .ci/run)");
            eprintln!(
                "EEAC_PYTHON is not set: skipping the onnx/onnxruntime check (set it to a Python with onnx and \
                 onnxruntime, as .ci/run does)"
            );
            None
        }
    }
}

fn check_onnx(python: &std::ffi::OsStr, args: &[&str]) -> std::process::Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_onnx.py");
    Command::new(python).arg(script).args(args).output().expect("python starts")
}

#[test]
fn onnx_export_matches_the_trace_in_onnxruntime() {
    let Some(python) = python() else { return };
    let dir = scratch("export-onnx-run");
    for (name, obs, width) in [
        ("paper", PAPER, 7),
        ("extended", EXTENDED, 28),
        ("critic", CRITIC, 11),
        ("linear", LINEAR, 7),
        ("rate", RATE, 17),
        ("gru", GRU, 7),
    ] {
        let (run_dir, trace) = trained_with_trace(&dir, name, obs);
        let model = dir.join(format!("{name}.onnx"));
        export(&run_dir, "onnx", &model);
        let path = |p: &Path| p.to_str().expect("utf-8").to_owned();
        let out = check_onnx(&python, &["run", &path(&model), &path(&trace), &TOLERANCE.to_string()]);
        assert!(out.status.success(), "onnxruntime disagrees: {}{}", stdout(&out), stderr(&out));
        eprintln!("{name}: {}", stdout(&out).trim());
        let (obs_rows, _) = read_trace(&trace);
        assert!(obs_rows.len() >= 300 && obs_rows.iter().all(|o| o.len() == width));
        // The comparison can fail: one action 1e-4 off in the trace is caught.
        let off = dir.join(format!("{name}-off.csv"));
        write_one_value_off(&trace, 11, &off);
        let out = check_onnx(&python, &["run", &path(&model), &path(&off), &TOLERANCE.to_string()]);
        assert!(!out.status.success(), "a 1e-4 error went unnoticed: {}", stdout(&out));
    }
}

#[test]
fn onnx_export_passes_the_onnx_checker() {
    let Some(python) = python() else { return };
    let dir = scratch("export-onnx-check");
    for (name, obs, dims) in [
        ("paper", PAPER, &["7"][..]),
        ("extended", EXTENDED, &["28"]),
        ("critic", CRITIC, &["7"]),
        ("gru", GRU, &["7", "8"]),
    ] {
        let (run_dir, _) = trained_with_trace(&dir, name, obs);
        let model = dir.join(format!("models/{name}.onnx"));
        export(&run_dir, "onnx", &model);
        let mut args = vec!["check", model.to_str().expect("utf-8")];
        args.extend_from_slice(dims);
        let out = check_onnx(&python, &args);
        assert!(out.status.success(), "onnx.checker refuses it: {}{}", stdout(&out), stderr(&out));
        eprintln!("{name}: {}", stdout(&out).trim());
    }
}

/// Writes to `off` the trace at `trace` with the value in `column` of its
/// row 100 lowered by 1e-4, for a comparison to show that it can fail.
fn write_one_value_off(trace: &Path, column: usize, off: &Path) {
    let text = std::fs::read_to_string(trace).expect("trace");
    let mut rows: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut fields: Vec<String> = rows[100].split(',').map(str::to_owned).collect();
    let value: f64 = fields[column].parse().expect("a number");
    fields[column] = (value - 1e-4).to_string();
    rows[100] = fields.join(",");
    std::fs::write(off, rows.join("\n") + "\n").expect("write");
}

/// Compiles the exported source with the test driver; returns the binary.
fn compile(dir: &Path, source: &Path) -> PathBuf {
    cc_driver(dir, "driver", source, true)
}

/// Compiles `tests/c/{name}.c` against the exported `source`, found on the
/// include path and, with `link`, compiled beside it; returns the binary.
fn cc_driver(dir: &Path, name: &str, source: &Path, link: bool) -> PathBuf {
    let driver = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../tests/c/{name}.c"));
    let binary = dir.join(name);
    let mut cc = Command::new("cc");
    cc.args(["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2", "-I"])
        .arg(source.parent().expect("a directory"))
        .arg("-o")
        .arg(&binary)
        .arg(&driver);
    if link {
        cc.arg(source);
    }
    let out = cc.arg("-lm").output().expect("a C compiler (cc) is installed");
    assert!(out.status.success(), "cc refuses {name} with the export: {}", stderr(&out));
    binary
}

/// How the driver (`tests/c/driver.c`) calls the export.
#[derive(Clone, Copy)]
enum Mode {
    /// `eeac_policy` on the whole observation (a recurrent policy's given
    /// back the state it returned).
    Whole,
    /// `eeac_policy_step` on the base observation.
    Step,
    /// A recurrent policy's `eeac_policy` from a zero state at every step.
    Fresh,
}

impl Mode {
    /// How the mode calls the export, for the test's log.
    fn name(self) -> &'static str {
        match self {
            Mode::Whole => "eeac_policy",
            Mode::Step => "eeac_policy_step",
            Mode::Fresh => "eeac_policy from a zero state",
        }
    }
}

/// Runs the driver on `obs` (whole observations, one per line, written to
/// `dir`) in `mode`, and returns the duties.
fn drive(dir: &Path, binary: &Path, obs: &[Vec<f32>], mode: Mode) -> Vec<[f64; 4]> {
    drive_lines(dir, binary, &obs.iter().map(|o| driver_line(o, None)).collect::<Vec<_>>(), mode)
}

/// One input line of a driver: the observation, then the target rates if
/// given. `{:e}` of an f32 or an f64 is its shortest exact decimal: scanf
/// reads the same value back.
fn driver_line(obs: &[f32], target: Option<[f64; 3]>) -> String {
    let mut values: Vec<String> = obs.iter().map(|v| format!("{v:e}")).collect();
    values.extend(target.iter().flatten().map(|v| format!("{v:e}")));
    values.join(" ")
}

/// Runs the driver on `lines` (written to `dir`) in `mode`, and returns
/// the duties.
fn drive_lines(dir: &Path, binary: &Path, lines: &[String], mode: Mode) -> Vec<[f64; 4]> {
    let input: String = lines.iter().map(|l| format!("{l}\n")).collect();
    let path = dir.join("driver-input.txt");
    std::fs::write(&path, input).expect("write observations");
    let out = Command::new(binary)
        .args(match mode {
            Mode::Whole => &[][..],
            Mode::Step => &["step"],
            Mode::Fresh => &["fresh"],
        })
        .stdin(Stdio::from(std::fs::File::open(&path).expect("observations")))
        .output()
        .expect("the driver runs");
    assert!(out.status.success(), "driver failed: {}", stderr(&out));
    stdout(&out)
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().expect("number")).collect();
            [v[0], v[1], v[2], v[3]]
        })
        .collect()
}

fn max_error(got: &[[f64; 4]], want: &[[f64; 4]]) -> f64 {
    assert_eq!(got.len(), want.len(), "one duty per observation");
    got.iter().zip(want).flat_map(|(g, w)| (0..4).map(move |k| (g[k] - w[k]).abs())).fold(0.0, f64::max)
}

#[test]
fn c_export_compiles_and_matches_the_trace() {
    let dir = scratch("export-c");
    for (name, obs) in [
        ("paper", PAPER),
        ("extended", EXTENDED),
        ("banded", BANDED),
        ("critic", CRITIC),
        ("linear", LINEAR),
        ("gru", GRU),
        ("gru-extended", GRU_EXTENDED),
        ("gyro", GYRO),
    ] {
        let (run_dir, trace) = trained_with_trace(&dir, name, obs);
        let source = dir.join(format!("{name}/eeac_policy.c"));
        export(&run_dir, "c", &source);
        let header = std::fs::read_to_string(source.with_extension("h")).expect("header written");
        let code = std::fs::read_to_string(&source).expect("source written");
        let recurrent = name.starts_with("gru");
        if recurrent {
            assert!(header.contains("#define EEAC_POLICY_H_DIM 8"));
            assert!(header.contains(
                "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], const float h_in[EEAC_POLICY_H_DIM],"
            ));
            assert!(code.contains("static const float GRU_W_IH[24]"));
        } else {
            assert!(
                header.contains(
                    "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], float duty[EEAC_POLICY_ACT_DIM]);"
                )
            );
        }
        assert!(code.contains("static const float FC0_WEIGHT[32]") && code.contains("Flash: "));
        assert!(!code.contains("malloc"));
        let binary = compile(&dir, &source);
        let (mut obs_rows, want) = read_trace(&trace);
        if name == "critic" {
            assert!(header.contains("#define EEAC_POLICY_OBS_DIM 7") && obs_rows[0].len() == 11);
            obs_rows.iter_mut().for_each(|o| o.truncate(7));
        }
        let err = max_error(&drive(&dir, &binary, &obs_rows, Mode::Whole), &want);
        eprintln!("{name}: eeac_policy on {} trace observations: max |C - eeac| = {err:.2e}", obs_rows.len());
        assert!(err <= TOLERANCE, "{name}: C differs from eeac by {err}");
        let extended = matches!(name, "extended" | "banded" | "gru-extended" | "gyro");
        assert_eq!(header.contains("#define EEAC_POLICY_RATE_AT 10"), name == "gyro", "{name}");
        if extended || recurrent {
            // eeac_policy_step sees only the 7 base values (and the gyro's
            // rate, if the policy reads it) and rebuilds the integral (with
            // its band, if any), the previous duty and the history itself,
            // and keeps a recurrent policy's state.
            assert!(header.contains("eeac_policy_state") && header.contains("#define EEAC_POLICY_DT_S 0.001"));
            let err = max_error(&drive(&dir, &binary, &obs_rows, Mode::Step), &want);
            eprintln!("{name}: eeac_policy_step from the base observation: max |C - eeac| = {err:.2e}");
            assert!(err <= TOLERANCE, "eeac_policy_step differs from eeac by {err}");
        } else {
            assert!(!header.contains("eeac_policy_state"));
        }
        if extended {
            // The state matters: the same policy without it goes wrong.
            let stateless: Vec<Vec<f32>> = obs_rows
                .iter()
                .map(|o| o[..7].iter().copied().chain(std::iter::repeat_n(0.0, o.len() - 7)).collect())
                .collect();
            let err = max_error(&drive(&dir, &binary, &stateless, Mode::Whole), &want);
            assert!(err > 1e-3, "the extensions made no difference ({err})");
        }
        if recurrent {
            // So does the recurrent state: from zeros at every step, the
            // duties are another policy's.
            let err = max_error(&drive(&dir, &binary, &obs_rows, Mode::Fresh), &want);
            eprintln!("{name}: eeac_policy from a zero state at every step: max |C - eeac| = {err:.2e}");
            assert!(err > 1e-3, "the recurrent state made no difference ({err})");
        }
    }
}

#[test]
fn export_refuses_what_it_cannot_export_and_writes_nothing() {
    let dir = scratch("export-errors");
    let (run_dir, _) = trained_with_trace(&dir, "paper", PAPER);
    let run_arg = run_dir.to_str().expect("utf-8");
    let target = dir.join("out.onnx");
    let t = target.to_str().expect("utf-8");
    for (args, needle) in [
        (vec!["export", "--controller", "pid", "--format", "onnx", "-o", t], "only a trained policy"),
        (vec!["export", "--controller", "latest", "--format", "onnx", "-o", t], "needs --run"),
        (
            vec!["export", "--controller", "latest", "--run", run_arg, "--format", "c", "-o", "x/policy.h"],
            "must name the source file",
        ),
        (vec!["export", "--controller", "latest", "--run", run_arg, "--format", "tflite", "-o", t], "invalid value"),
    ] {
        let out = run(&args);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(stderr(&out).contains(needle), "{args:?}: {}", stderr(&out));
    }
    // The C step function cannot supply the duty residual, which needs the
    // motor model: refused, and nothing is written (not even the output's
    // directory).
    let (rate_dir, _) = trained_with_trace(&dir, "rate", RATE);
    let out = try_export(&rate_dir, "c", &dir.join("rate-c/policy.c"));
    assert!(!out.status.success());
    let said = stderr(&out);
    assert!(said.contains("obs.duty_residual") && said.contains("ONNX"), "{said}");
    assert!(!dir.join("rate-c").exists(), "nothing is written on failure");
    // A corrupt checkpoint is refused by its digest.
    let ckpt = run_dir.join("checkpoints/step-000002000.safetensors");
    let mut bytes = std::fs::read(&ckpt).expect("checkpoint");
    let n = bytes.len();
    bytes[n - 3] ^= 0x40;
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, bytes).expect("write");
    let out = run(&["export", "--controller", bad.to_str().expect("utf-8"), "--format", "onnx", "-o", t]);
    assert!(!out.status.success());
    assert!(!stderr(&out).is_empty());
    assert!(!target.exists(), "nothing is written on failure");
}

/// A residual trace: per step the observation, the target rate in force and
/// the duty the environment applied (without actuator noise, the commanded
/// duty clipped to [0, 1]), and the network's action.
struct ResidualTrace {
    obs: Vec<Vec<f32>>,
    targets: Vec<[f64; 3]>,
    applied: Vec<[f64; 4]>,
    actions: Vec<[f32; 4]>,
}

fn read_residual_trace(path: &Path) -> ResidualTrace {
    let text = std::fs::read_to_string(path).expect("trace written");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let at = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    let (obs_at, target_at, applied_at, action_at) =
        (at("obs0"), at("target_roll_rad_s"), at("applied1"), at("action1"));
    let mut trace = ResidualTrace { obs: Vec::new(), targets: Vec::new(), applied: Vec::new(), actions: Vec::new() };
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        let f64_at = |k: usize| -> f64 { fields[k].parse().expect("number") };
        // The shortest decimal forms eeac wrote read back exactly.
        trace.obs.push(fields[obs_at..].iter().map(|v| v.parse::<f32>().expect("number")).collect());
        trace.targets.push(std::array::from_fn(|a| f64_at(target_at + a)));
        trace.applied.push(std::array::from_fn(|k| f64_at(applied_at + k)));
        trace.actions.push(std::array::from_fn(|k| fields[action_at + k].parse::<f32>().expect("number")));
    }
    trace
}

/// Compiles `tests/c/pid_driver.c`, which includes the exported source to
/// run its PID alone; returns the binary.
fn compile_pid_driver(dir: &Path, source: &Path) -> PathBuf {
    cc_driver(dir, "pid_driver", source, false)
}

/// A residual policy on the `best` preset's command-limited PID exports to
/// C and to ONNX with its PID: over the trace's whole episode, the PID's
/// state fed back from step to step, both give the duty the environment
/// applied, the PID's alone bit for bit, on an episode where the command
/// limit cuts and the integrators are held. So do one with a GRU and the
/// previous duty observed, and one that reads the gyro's rate.
#[test]
fn a_residual_policy_exports_with_its_pid_and_matches_the_trace() {
    let python = python();
    let dir = scratch("export-residual");
    for (name, kind, width) in
        [("residual", RESIDUAL, 10), ("residual-gru", RESIDUAL_GRU, 14), ("residual-gyro", RESIDUAL_GYRO, 13)]
    {
        let (run_dir, trace_path) = trained_with_trace(&dir, name, kind);
        let trace = read_residual_trace(&trace_path);
        assert!(trace.obs.len() >= 300 && trace.obs.iter().all(|o| o.len() == width));
        // The run's PID, as eeac steps it, on the trace: its duty each step,
        // and what its anti-windup saw.
        let ckpt = run_dir.join("checkpoints/step-000002000.safetensors");
        let checkpoint = Checkpoint::from_bytes(&std::fs::read(&ckpt).expect("checkpoint")).expect("verifies");
        let config = Config::from_toml_str(&checkpoint.meta.config_toml).expect("its configuration");
        assert!(!config.actuator_noise.enabled, "the trace's applied duty is the commanded one");
        let mut pid = PidController::new(config.residual.pid().expect("a residual run"), config.sim.dt_s);
        let (mut cut, mut held) = (0, 0);
        let pid_duty: Vec<[f32; 4]> = trace
            .obs
            .iter()
            .zip(&trace.targets)
            .map(|(o, t)| {
                let duty = pid.update_from_observation(o, *t);
                cut += usize::from(pid.last_step().limited);
                held += usize::from(pid.last_step().held.iter().any(|h| *h));
                duty
            })
            .collect();
        eprintln!(
            "{name}: the command limit cuts on {cut} of {} steps, an integrator is held on {held}",
            trace.obs.len()
        );
        assert!(cut >= 20 && held >= 20, "cut on {cut} steps, held on {held}");
        // What the trace applied is the PID's duty plus the action, clipped:
        // the duty the exports are held to.
        for ((applied, duty), action) in trace.applied.iter().zip(&pid_duty).zip(&trace.actions) {
            for k in 0..4 {
                let commanded = f64::from(duty[k] + action[k]).clamp(0.0, 1.0);
                assert!((applied[k] - commanded).abs() < 1e-12, "{applied:?}: {duty:?} + {action:?}");
            }
        }
        let lines: Vec<String> = trace.obs.iter().zip(&trace.targets).map(|(o, t)| driver_line(o, Some(*t))).collect();
        let pid_lines: Vec<String> =
            pid_duty.iter().map(|d| d.iter().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(" ")).collect();

        // C: the whole observation through eeac_policy, the base observation
        // through eeac_policy_step, and the PID alone.
        let source = dir.join(format!("{name}/eeac_policy.c"));
        export(&run_dir, "c", &source);
        let header = std::fs::read_to_string(source.with_extension("h")).expect("header written");
        assert!(
            header.contains("#define EEAC_POLICY_PID_DIM 7") && header.contains("double pid[EEAC_POLICY_PID_DIM];")
        );
        assert!(header.contains("const double target[3], float duty[EEAC_POLICY_ACT_DIM]);"), "{header}");
        let binary = compile(&dir, &source);
        for mode in [Mode::Whole, Mode::Step] {
            let err = max_error(&drive_lines(&dir, &binary, &lines, mode), &trace.applied);
            eprintln!("{name}: {} over {} steps: max |C - eeac| = {err:.2e}", mode.name(), lines.len());
            assert!(err <= TOLERANCE, "{name}: C differs from eeac by {err} ({})", mode.name());
        }
        let pid_binary = compile_pid_driver(&dir, &source);
        let c_pid = drive_lines(&dir, &pid_binary, &lines, Mode::Whole);
        let differ = c_pid.iter().zip(&pid_duty).filter(|(c, w)| (0..4).any(|k| c[k] as f32 != w[k])).count();
        eprintln!("{name}: the C PID's duty differs from eeac's, bit for bit, on {differ} steps");
        assert_eq!(differ, 0, "the C PID is not eeac's");
        if name == "residual-gru" {
            let err = max_error(&drive_lines(&dir, &binary, &lines, Mode::Fresh), &trace.applied);
            assert!(err > 1e-3, "the recurrent state made no difference ({err})");
        }

        // ONNX, through onnxruntime, with the PID's state fed back.
        let Some(python) = &python else { continue };
        let model = dir.join(format!("{name}.onnx"));
        let out = try_export(&run_dir, "onnx", &model);
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(stdout(&out).contains("the policy is a correction to a PID") && stdout(&out).contains("pid_in[0:7]"));
        let path = |p: &Path| p.to_str().expect("utf-8").to_owned();
        let state = if name == "residual-gru" { "8" } else { "0" };
        let out = check_onnx(python, &["check", &path(&model), &width.to_string(), state, "7"]);
        assert!(out.status.success(), "onnx.checker refuses it: {}{}", stdout(&out), stderr(&out));
        let out = check_onnx(python, &["run", &path(&model), &path(&trace_path), &TOLERANCE.to_string()]);
        assert!(out.status.success(), "onnxruntime disagrees: {}{}", stdout(&out), stderr(&out));
        eprintln!("{name}: {}", stdout(&out).trim());
        let expected = dir.join(format!("{name}-pid-duty.txt"));
        std::fs::write(&expected, pid_lines.join("\n") + "\n").expect("write");
        let out = check_onnx(python, &["pid", &path(&model), &path(&trace_path), &path(&expected)]);
        assert!(out.status.success(), "onnxruntime's PID is not eeac's: {}{}", stdout(&out), stderr(&out));
        eprintln!("{name}: {}", stdout(&out).trim());
        // The comparison can fail: one applied duty 1e-4 off is caught.
        let off = dir.join(format!("{name}-off.csv"));
        write_one_value_off(&trace_path, 15, &off);
        let out = check_onnx(python, &["run", &path(&model), &path(&off), &TOLERANCE.to_string()]);
        assert!(!out.status.success(), "a 1e-4 error went unnoticed: {}", stdout(&out));
    }
}
