//! TensorBoard event files beside `progress.csv`: read back by the
//! `tensorboard` package's own event reader, and checked record by record.

use std::path::Path;
use std::process::Command;

use eeac_learner::tensorboard::{Event, FILE_VERSION, read_records};
use prost::Message;

use crate::train::tiny_toml;
use crate::{run, scratch, stderr};

fn check(python: &std::ffi::OsStr, run_dir: &Path) -> std::process::Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/check_tensorboard.py");
    Command::new(python).arg(script).arg(run_dir).output().expect("python starts")
}

#[test]
fn a_run_writes_tensorboard_events_that_match_progress_csv() {
    let dir = scratch("tensorboard");
    let config = dir.join("tiny.toml");
    std::fs::write(&config, tiny_toml(4000)).expect("write config");
    let run_dir = dir.join("run");
    let args = ["train", "--quiet", "--config", config.to_str().expect("utf-8"), "--out"];
    let out = run(&[&args[..], &[run_dir.to_str().expect("utf-8"), "--steps", "5000"]].concat());
    assert!(out.status.success(), "{}", stderr(&out));

    // Every record's CRCs hold, the first event is the file version and
    // each update is one event of 18 scalars at its global step.
    let files: Vec<_> =
        std::fs::read_dir(run_dir.join("tb")).expect("tb/ written").map(|e| e.expect("entry").path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let name = files[0].file_name().expect("name").to_string_lossy().into_owned();
    assert!(name.starts_with("events.out.tfevents."), "{name}");
    let bytes = std::fs::read(&files[0]).expect("read");
    let events: Vec<Event> =
        read_records(&bytes).expect("valid records").iter().map(|r| Event::decode(*r).expect("an Event")).collect();
    assert_eq!(events[0].file_version.as_deref(), Some(FILE_VERSION));
    let steps: Vec<i64> = events[1..].iter().map(|e| e.step).collect();
    assert_eq!(steps, [1000, 2000, 3000, 4000, 5000]);
    let kl = events[1].summary.as_ref().expect("summary").value.iter().find(|v| v.tag == "losses/approx_kl");
    assert!(kl.and_then(|v| v.simple_value).is_some_and(f32::is_finite), "{:?}", events[1]);

    let Some(python) = std::env::var_os("EEAC_PYTHON") else {
        assert!(std::env::var_os("CI").is_none(), "CI must set EEAC_PYTHON (see .ci/run)");
        eprintln!("EEAC_PYTHON is not set: skipping the check with the tensorboard package (set it as .ci/run does)");
        return;
    };
    let out = check(&python, &run_dir);
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), stderr(&out));
    eprintln!("{}", String::from_utf8_lossy(&out.stdout).trim());

    // The check can fail: a progress.csv value changed in a copy is caught.
    let copy = dir.join("copy");
    std::fs::create_dir_all(copy.join("tb")).expect("mkdir");
    std::fs::copy(&files[0], copy.join("tb").join(&name)).expect("copy events");
    let text = std::fs::read_to_string(run_dir.join("progress.csv")).expect("progress");
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut cells: Vec<String> = lines[2].split(',').map(str::to_owned).collect();
    let header: Vec<&str> = lines[0].split(',').collect();
    let kl_at = header.iter().position(|h| *h == "losses/value_loss").expect("column");
    let v: f64 = cells[kl_at].parse().expect("number");
    cells[kl_at] = (v * 1.001 + 1e-3).to_string();
    lines[2] = cells.join(",");
    std::fs::write(copy.join("progress.csv"), lines.join("\n") + "\n").expect("write");
    let out = check(&python, &copy);
    assert!(!out.status.success(), "a changed value went unnoticed");
}
