//! Generates the `eeac.v1` messages and the Learner service from
//! `proto/eeac/v1/learner.proto` with the `protoc` that the
//! `protoc-bin-vendored` crate ships, so a fresh machine needs no system
//! protobuf compiler.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/eeac/v1/learner.proto");
    let mut config = tonic_prost_build::Config::new();
    config.protoc_executable(protoc_bin_vendored::protoc_bin_path()?);
    tonic_prost_build::configure().compile_with_config(config, &["proto/eeac/v1/learner.proto"], &["proto"])?;
    Ok(())
}
