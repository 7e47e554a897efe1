//! Serde adapters that store `f64`s as their bit patterns (16 hex digits), so that a
//! checkpoint or a proposal's moments read back bit for bit.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

fn to_hex(v: f64) -> String {
    format!("{:016x}", v.to_bits())
}

fn from_hex<E: serde::de::Error>(s: &str) -> Result<f64, E> {
    u64::from_str_radix(s, 16)
        .map(f64::from_bits)
        .map_err(|e| E::custom(format!("invalid f64 bit pattern {s:?}: {e}")))
}

/// `Vec<f64>` as a list of hex bit patterns.
pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
    v.iter()
        .map(|&x| to_hex(x))
        .collect::<Vec<_>>()
        .serialize(s)
}

/// Reads what [`serialize`] wrote.
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Vec::<String>::deserialize(d)?
        .iter()
        .map(|s| from_hex(s))
        .collect()
}

/// `Vec<Vec<f64>>` as nested lists of hex bit patterns.
pub mod nested {
    use super::*;

    /// Writes nested bit patterns.
    pub fn serialize<S: Serializer>(v: &[Vec<f64>], s: S) -> Result<S::Ok, S::Error> {
        v.iter()
            .map(|row| row.iter().map(|&x| to_hex(x)).collect::<Vec<_>>())
            .collect::<Vec<_>>()
            .serialize(s)
    }

    /// Reads nested bit patterns.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<f64>>, D::Error> {
        Vec::<Vec<String>>::deserialize(d)?
            .iter()
            .map(|row| row.iter().map(|s| from_hex::<D::Error>(s)).collect())
            .collect()
    }
}
