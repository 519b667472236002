//! The appended CSV files through a `kill -9`: `progress.csv` of a learner
//! killed mid-run again and again, and the sweep's `results.csv` of a sweep
//! killed mid-run, hold only whole rows, each once. A torn last row, which a
//! write cut short leaves (the kernel stops copying at a page boundary when
//! a kill arrives; a machine loses power), is cut off before the next
//! append, so no reader ever sees half a row.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use crate::grpc::{Proc, SMALL, exits_within, interrupt, signal_group, spawn_learner, start_actor_over};
use crate::{eeac, scratch, stderr};

/// Asserts that `path` holds whole rows only: it ends with a line break,
/// and every row has the header's number of fields. Returns the rows.
fn whole_rows(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).expect("the file exists");
    assert!(text.ends_with('\n'), "{} ends in a torn row: {:?}", path.display(), text.lines().last());
    let mut lines = text.lines();
    let fields = lines.next().expect("a header").split(',').count();
    let rows: Vec<String> = lines.map(str::to_owned).collect();
    for row in &rows {
        assert_eq!(row.split(',').count(), fields, "{}: a torn row {row:?}", path.display());
    }
    rows
}

/// Waits until `path` has more than `rows` rows.
fn wait_for_rows(path: &Path, rows: usize, learner: &mut Proc) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::fs::read_to_string(path).map_or(0, |t| t.lines().count().saturating_sub(1)) <= rows {
        assert!(learner.0.try_wait().expect("wait").is_none(), "the learner exited");
        assert!(Instant::now() < deadline, "{} did not grow past {rows} rows", path.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn progress_csv_keeps_whole_rows_through_kill_9_and_a_torn_row_is_cut_off() {
    let dir = scratch("appends-progress");
    let config = dir.join("small.toml");
    std::fs::write(&config, SMALL).expect("write config");
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let listen = format!("127.0.0.1:{port}");
    let progress = dir.join("run/progress.csv");
    let (mut learner, url) =
        spawn_learner(&listen, &dir, &["--steps", "100000000", "--config", config.to_str().expect("utf-8")]);
    let _actors = [start_actor_over(&url, 0, "grpc"), start_actor_over(&url, 1, "grpc")];
    // A row per update (1000 steps): kill the learner while it appends, at
    // a different moment each time, and resume it on the same port.
    let mut rows = 0;
    for kill in 0..4u64 {
        wait_for_rows(&progress, rows + 3, &mut learner);
        std::thread::sleep(Duration::from_millis(37 * kill));
        learner.0.kill().expect("kill -9 the learner");
        let _ = learner.0.wait();
        rows = whole_rows(&progress).len();
        eprintln!("kill -9 number {}: progress.csv holds {rows} whole rows", kill + 1);
        (learner, _) = spawn_learner(&listen, &dir, &["--resume"]);
    }
    // What a write cut short leaves: part of a row, with no line break.
    wait_for_rows(&progress, rows, &mut learner);
    learner.0.kill().expect("kill -9 the learner");
    let _ = learner.0.wait();
    let torn = "24000,25,0.1";
    std::fs::OpenOptions::new().append(true).open(&progress).expect("open").write_all(torn.as_bytes()).expect("write");
    let before = whole_rows_but_last(&progress);
    (learner, _) = spawn_learner(&listen, &dir, &["--resume"]);
    wait_for_rows(&progress, before.len() + 2, &mut learner);
    interrupt(&learner.0);
    assert!(exits_within(&mut learner, 60), "the learner did not stop on SIGINT");
    let after = whole_rows(&progress);
    assert_eq!(after[..before.len()], before[..], "rows before the torn one changed");
    // Left in place, the fragment would have joined the next row into one
    // with too many fields, which `whole_rows` refuses.
    assert!(after.len() > before.len(), "no rows after the cut");
    eprintln!("a torn row of {} bytes was cut off; progress.csv went on to {} whole rows", torn.len(), after.len());
}

/// The rows of a file whose last line is torn, without it.
fn whole_rows_but_last(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).expect("the file exists");
    assert!(!text.ends_with('\n'));
    let mut rows: Vec<String> = text.lines().skip(1).map(str::to_owned).collect();
    rows.pop();
    rows
}

/// One point of 2000 steps: 2 actors × 2 envs × 500 steps per update.
const GRID: &str = r#"
base = "eeac"
steps = 2000
[set]
"run.envs_per_actor" = 2
"run.actors" = 2
"ppo.num_steps" = 500
"run.checkpoint_every_steps" = 2000
"#;

/// Runs `eeac sweep` on [`GRID`] with `seeds` seeds in its own process
/// group (so that a kill reaches its training processes too).
fn sweep(dir: &Path, seeds: u64) -> std::process::Child {
    let grid = dir.join("grid.toml");
    std::fs::write(&grid, GRID).expect("write grid");
    let out = dir.join("out");
    let mut command = eeac();
    command
        .args(["sweep", "--grid", grid.to_str().expect("utf-8"), "--out", out.to_str().expect("utf-8")])
        .args(["--seeds", &seeds.to_string(), "--episodes", "2", "--jobs", "1", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    std::os::unix::process::CommandExt::process_group(&mut command, 0);
    command.spawn().expect("eeac sweep starts")
}

/// How often each row key (everything but the metrics) appears.
fn keys(rows: &[String]) -> BTreeMap<String, usize> {
    let mut seen = BTreeMap::new();
    for row in rows {
        let key: Vec<&str> = row.split(',').take(9).collect();
        *seen.entry(key.join(",")).or_insert(0) += 1;
    }
    seen
}

#[test]
fn results_csv_keeps_whole_rows_through_kill_9_and_a_torn_row_is_cut_off() {
    let dir = scratch("appends-results");
    let results = dir.join("out/results.csv");
    let first = sweep(&dir, 1).wait_with_output().expect("the sweep runs");
    assert!(first.status.success(), "{}", stderr(&first));
    let one = whole_rows(&results);
    assert!(!one.is_empty(), "no rows for seed 1");
    // What a write cut short leaves; the next append must cut it off.
    let torn = "0,eeac,1,ep,";
    std::fs::OpenOptions::new().append(true).open(&results).expect("open").write_all(torn.as_bytes()).expect("write");
    let second = sweep(&dir, 2).wait_with_output().expect("the sweep runs");
    assert!(second.status.success(), "{}", stderr(&second));
    assert!(stderr(&second).contains("cut off a torn last line"), "{}", stderr(&second));
    let two = whole_rows(&results);
    assert_eq!(two[..one.len()], one[..], "the rows before the torn one changed");
    assert_eq!(two.len(), 2 * one.len(), "seed 2 did not append its rows after the cut");
    eprintln!("results.csv: a torn row of {} bytes cut off; {} whole rows after seed 2", torn.len(), two.len());
    // Seed 3, killed mid-run (its whole process group, with kill -9) at
    // one moment after another, then run to the end.
    for delay_ms in [700u64, 1900, 3100] {
        let child = sweep(&dir, 3);
        std::thread::sleep(Duration::from_millis(delay_ms));
        signal_group(child.id(), "KILL");
        let _ = child.wait_with_output();
        let rows = whole_rows(&results);
        eprintln!("sweep killed after {delay_ms} ms: results.csv holds {} whole rows", rows.len());
        assert!(keys(&rows).values().all(|&n| n == 1), "a row twice after a kill: {rows:?}");
    }
    let last = sweep(&dir, 3).wait_with_output().expect("the sweep runs");
    assert!(last.status.success(), "{}", stderr(&last));
    let three = whole_rows(&results);
    assert_eq!(three.len(), 3 * one.len(), "{three:?}");
    assert!(keys(&three).values().all(|&n| n == 1), "a row twice: {three:?}");
}
