//! Writes a small seed corpus for every target from real data: a chunk
//! collected by a rollout worker, the learner's first parameters and
//! checkpoint, and the shipped configuration files.
//!
//! From `fuzz/`: `cargo run --example seeds -- corpus`.

use std::fs;
use std::path::{Path, PathBuf};

use eeac_actor::rollout::RolloutWorker;
use eeac_common::Config;
use eeac_proto::v1;
use eeac_shm::ParamsMessage;
use prost::Message;

fn write(dir: &Path, target: &str, name: &str, bytes: &[u8]) {
    let d = dir.join(target);
    fs::create_dir_all(&d).expect("create corpus directory");
    fs::write(d.join(name), bytes).expect("write seed");
}

fn main() {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "corpus".into()));
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut texts = vec![("default-written".to_owned(), Config::default().to_toml_string())];
    for entry in fs::read_dir(&configs).expect("configs/") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            let name = path.file_stem().expect("stem").to_string_lossy().into_owned();
            texts.push((name, fs::read_to_string(&path).expect("read config")));
        }
    }
    for (name, text) in &texts {
        write(&out, "config", name, text.as_bytes());
    }

    // Small runs: a few steps of two environments keep the seeds a few KB.
    for (tag, preset, envs, steps) in [("eeac", "eeac", 2, 4), ("paper", "paper", 1, 3)] {
        let mut config = Config::preset(preset).expect("preset");
        config.ppo.num_steps = steps;
        config.run.envs_per_actor = envs;
        let learner = eeac_learner::Learner::new(&config);
        let snapshot = learner.snapshot();
        let mut worker = RolloutWorker::new(&config, 1, envs, 0, &snapshot).expect("worker");
        let chunk = worker.collect().expect("chunk");

        write(&out, "wire_chunk", tag, &v1::TrajectoryChunk::from(&chunk).encode_to_vec());
        write(&out, "wire_params", tag, &v1::PolicyParameters::from(&snapshot).encode_to_vec());

        let mut words = Vec::new();
        let header = eeac_shm::layout::encode(&chunk, &mut words);
        let mut bytes = Vec::new();
        eeac_fuzz::write_chunk_header(&header, &mut bytes);
        bytes.extend(words.iter().flat_map(|w| w.to_le_bytes()));
        write(&out, "shm_chunk", tag, &bytes);

        let mut bytes = Vec::new();
        eeac_fuzz::write_params(&ParamsMessage::new(&snapshot, false), &mut bytes);
        write(&out, "shm_params", tag, &bytes);

        let ckpt = learner.checkpoint("seed").to_bytes().expect("checkpoint bytes");
        write(&out, "checkpoint", tag, &ckpt);
        write(&out, "checkpoint_resigned", tag, &ckpt);
    }
    println!("seeds written to {}", out.display());
}
