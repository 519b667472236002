//! Validation helpers shared by every configuration section: the
//! [`Validate`] and [`Preset`] traits, the preset-or-table deserialiser and
//! range checks that name the dotted key they reject.
//!
//! The section types (`task`, `train`, `dynamics`, ...) depend on this module
//! and `config` depends on them; nothing here depends on a section, so the
//! configuration modules form no import cycle.

use std::marker::PhantomData;

use serde::Deserialize;
use serde::de::{self, Deserializer, MapAccess, Visitor};

use crate::error::{Error, Result};

/// A configuration section that checks its own values.
pub trait Validate {
    /// Returns the first invalid value, named by its dotted path below `key`.
    fn validate(&self, key: &str) -> Result<()>;
}

/// A configuration type with named, shipped presets.
pub trait Preset: Sized {
    /// What the presets are of, for error messages.
    const KIND: &'static str;
    /// Names of the shipped presets.
    fn names() -> Vec<&'static str>;
    /// The preset called `name`.
    fn preset(name: &str) -> Result<Self>;
}

/// Deserialises either a preset name (a string) or a full table.
pub fn preset_or_table<'de, D, T>(deserializer: D) -> std::result::Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: Preset + Deserialize<'de>,
{
    struct NameOrTable<T>(PhantomData<T>);

    impl<'de, T: Preset + Deserialize<'de>> Visitor<'de> for NameOrTable<T> {
        type Value = T;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            write!(f, "a {} preset name ({}) or a table", T::KIND, T::names().join(", "))
        }

        fn visit_str<E: de::Error>(self, name: &str) -> std::result::Result<T, E> {
            T::preset(name).map_err(E::custom)
        }

        fn visit_map<A: MapAccess<'de>>(self, map: A) -> std::result::Result<T, A::Error> {
            T::deserialize(de::value::MapAccessDeserializer::new(map))
        }
    }

    deserializer.deserialize_any(NameOrTable(PhantomData))
}

/// Joins a section path and a key into a dotted path.
pub(crate) fn join(section: &str, key: &str) -> String {
    if section.is_empty() { key.to_owned() } else { format!("{section}.{key}") }
}

/// Fails unless `value` is a finite number.
pub fn check_finite(key: &str, value: f64) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Error::ConfigInvalid { key: key.to_owned(), reason: format!("must be a finite number, got {value}") })
    }
}

/// Fails unless `value` is finite and strictly positive.
pub fn check_positive(key: &str, value: f64) -> Result<()> {
    check_finite(key, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(Error::ConfigInvalid { key: key.to_owned(), reason: format!("must be > 0, got {value}") })
    }
}

/// Fails unless `value` is finite and not negative.
pub fn check_non_negative(key: &str, value: f64) -> Result<()> {
    check_finite(key, value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(Error::ConfigInvalid { key: key.to_owned(), reason: format!("must be >= 0, got {value}") })
    }
}

/// Fails unless `lo <= value <= hi`.
pub fn check_range(key: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
    check_finite(key, value)?;
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(Error::ConfigInvalid { key: key.to_owned(), reason: format!("must lie in [{lo}, {hi}], got {value}") })
    }
}
