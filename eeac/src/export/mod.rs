//! `eeac export`: a trained checkpoint as a model that runs without eeac —
//! an ONNX file (`onnx`) or a C99 header and source (`c`).
//!
//! Both map the raw observation (the layout of `eeac_common::observation`:
//! rate error in rad/s, rotor speeds / ω_max, then the run's optional
//! extensions) to the deterministic action, the policy's mean, clipped to
//! [0, 1]. The observation normaliser and the head are baked in, so a
//! consumer needs nothing else; what it must keep between calls when the run
//! observes more than the paper's 7 values is written in the model
//! ([`PolicyModel::obs_layout`]) and, for C, done by the generated
//! `eeac_policy_step`.
//!
//! A recurrent policy (`ppo.recurrent = "gru"`) exports too: its GRU's
//! state is a second input and a second output of the model (`h_in` and
//! `h_out` in ONNX, `eeac_policy`'s `h_in` and `h_out` and
//! `eeac_policy_state` in C), which the caller zeroes at the start of each
//! episode and otherwise feeds back, as `eeac eval` does
//! ([`PolicyModel::state_layout`]).
//!
//! So does a residual policy (`residual.enabled`): its duty is its PID's
//! plus the network's output, and both exports hold the PID. They then also
//! take the target rate in force (`target`) and the PID's state (`pid_in`,
//! returned as `pid_out`; `eeac_policy_state`'s `pid` in C), which the
//! caller zeroes at the start of each episode and otherwise feeds back
//! ([`PolicyModel::pid_state_layout`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use eeac_learner::store;

use crate::commands::export::{ExportArgs, ExportFormat};
use crate::options::ControllerKind;

mod c;
mod model;
mod onnx;

use model::PolicyModel;

/// Runs `eeac export`.
pub fn run(args: ExportArgs) -> Result<()> {
    let (path, checkpoint) = match &args.controller {
        ControllerKind::Checkpoint(path) => (path.clone(), store::load(path)?),
        ControllerKind::Latest => {
            let run = args.run.as_ref().context("--controller latest needs --run DIR")?;
            let dir = run.join("checkpoints");
            store::latest_valid(&dir)?.with_context(|| format!("no valid checkpoint in {}", dir.display()))?
        }
        ControllerKind::Pid | ControllerKind::Constant => bail!(
            "only a trained policy can be exported: --controller takes a .safetensors checkpoint or latest (with --run)"
        ),
    };
    let source = path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
    let model = PolicyModel::from_checkpoint(&checkpoint, &source)?;
    if matches!(args.format, ExportFormat::C) && model.obs.duty_residual {
        bail!(
            "a policy trained with obs.duty_residual cannot be exported as C: the duty residual needs the motor \
             model, which the C files do not carry; export it as ONNX, which takes the whole observation"
        );
    }
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let written = match args.format {
        ExportFormat::Onnx => {
            let bytes = onnx::encode(&model);
            store::write_bytes_atomic(&args.out, &bytes)?;
            vec![(args.out.clone(), bytes.len())]
        }
        ExportFormat::C => {
            let (header_path, source_path) = c_paths(&args.out)?;
            let header_name = header_path.file_name().expect("a file name was checked").to_string_lossy();
            let files = c::generate(&model, &header_name);
            // The header first: a source never exists without its header.
            store::write_bytes_atomic(&header_path, files.header.as_bytes())?;
            store::write_bytes_atomic(&source_path, files.source.as_bytes())?;
            vec![(header_path, files.header.len()), (source_path, files.source.len())]
        }
    };
    for (file, len) in &written {
        println!("wrote {} ({len} bytes)", file.display());
    }
    println!(
        "policy {} (run {}, step {}, tensors_sha256 {}): observation of {} values, {} parameters",
        model.source,
        model.run_id,
        model.step,
        &model.tensors_sha256[..16],
        model.obs_dim(),
        model.num_params()
    );
    if model.has_obs_extensions() {
        println!("the observation has extensions that the caller keeps between calls:\n{}", model.obs_layout());
    }
    if let Some(layout) = model.state_layout() {
        println!("the policy is recurrent: the caller keeps its state between calls:\n{layout}");
    }
    if let (Some(pid), Some(target), Some(layout)) = (&model.residual, model.target_layout(), model.pid_state_layout())
    {
        println!(
            "the policy is a correction to a PID, which the export holds: the caller passes the target rate and \
             keeps the PID's state between calls:\n{target}\n{layout}\nthe {}",
            pid.describe()
        );
    }
    Ok(())
}

/// The header and source paths for `-o OUT.c`: `OUT.h` and `OUT.c`.
fn c_paths(out: &Path) -> Result<(PathBuf, PathBuf)> {
    let ok = out.extension().is_some_and(|e| e == "c")
        && out.file_stem().is_some_and(|s| {
            let s = s.to_string_lossy();
            !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        });
    if !ok {
        bail!(
            "-o for --format c must name the source file, e.g. -o policy/eeac_policy.c (the header is written \
             beside it with .h), got {}",
            out.display()
        );
    }
    Ok((out.with_extension("h"), out.to_path_buf()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn c_output_paths_need_a_c_file_name() {
        let (h, c) = c_paths(Path::new("out/eeac_policy.c")).expect("valid");
        assert_eq!((h.as_path(), c.as_path()), (Path::new("out/eeac_policy.h"), Path::new("out/eeac_policy.c")));
        for bad in ["out/policy", "out/policy.h", "out/.c", "out/my policy.c"] {
            assert!(c_paths(Path::new(bad)).is_err(), "{bad}");
        }
    }
}
