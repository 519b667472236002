//! A run configuration file: TOML parse and validation. An accepted
//! configuration must write out and read back identically.
#![no_main]

use eeac_common::Config;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(config) = Config::from_toml_str(text) else { return };
    let back = Config::from_toml_str(&config.to_toml_string()).expect("a valid configuration writes out loadable");
    assert_eq!(format!("{back:?}"), format!("{config:?}"));
});
