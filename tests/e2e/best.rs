//! The `best` preset from the outside: it trains over both process
//! transports, the two give the same bits, and its checkpoint carries the
//! preset's configuration.

use eeac_common::Config;
use eeac_common::checkpoint::Checkpoint;

use crate::{run, scratch, stderr};

#[test]
fn best_preset_trains_over_shm_and_grpc_with_the_same_bits() {
    let dir = scratch("best-preset");
    let mut checkpoints = Vec::new();
    for transport in ["shm", "grpc"] {
        let out_dir = dir.join(transport);
        let out = run(&[
            "train",
            "--quiet",
            "--preset",
            "best",
            "--transport",
            transport,
            "--steps",
            "20000",
            "--out",
            out_dir.to_str().expect("utf-8"),
        ]);
        assert!(out.status.success(), "{transport}: {}", stderr(&out));
        let bytes = std::fs::read(out_dir.join("checkpoints/step-000020000.safetensors")).expect("final checkpoint");
        checkpoints.push(Checkpoint::from_bytes(&bytes).expect("verifies"));
    }
    assert_eq!(checkpoints[0].tensors, checkpoints[1].tensors, "shm and grpc runs of the preset differ");
    let trained = Config::from_toml_str(&checkpoints[0].meta.config_toml).expect("the checkpoint's configuration");
    let preset = Config::preset("best").expect("best preset");
    assert_eq!(trained.run.total_steps, 20_000);
    assert_eq!(Config { run: preset.run.clone(), ..trained.clone() }, preset, "the run is the preset");
}
