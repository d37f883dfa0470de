//! Serde helpers for the server's JSON numbers: `null` stands for a non-finite number, and fixed-length vectors say expected versus got.

use serde::de::Error as _;
use serde::{Deserialize, Deserializer};

/// A JSON number, or `null` for a number that was not finite (JSON has no NaN).
struct Num(f64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Num(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN)))
    }
}

fn array<const N: usize, E: serde::de::Error>(v: Vec<Num>) -> Result<[f64; N], E> {
    let got = v.len();
    let values: Vec<f64> = v.into_iter().map(|n| n.0).collect();
    values.try_into().map_err(|_| E::custom(format!("expected {N} numbers, got {got}")))
}

/// An `f64`; `null` reads as NaN.
pub(crate) fn f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Num::deserialize(d).map(|n| n.0)
}

/// A list of `f64`; `null` entries read as NaN.
pub(crate) fn vec<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Num>::deserialize(d)?.into_iter().map(|n| n.0).collect())
}

/// Exactly `N` numbers; `null` entries read as NaN.
pub(crate) fn arr<'de, const N: usize, D: Deserializer<'de>>(d: D) -> Result<[f64; N], D::Error> {
    array(Vec::<Num>::deserialize(d)?)
}

/// Rows of exactly `N` numbers each; `null` entries read as NaN.
pub(crate) fn rows<'de, const N: usize, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; N]>, D::Error> {
    let rows = Vec::<Vec<Num>>::deserialize(d)?;
    rows.into_iter()
        .enumerate()
        .map(|(i, row)| array::<N, D::Error>(row).map_err(|e| D::Error::custom(format!("row {i}: {e}"))))
        .collect()
}

/// A slice as exactly `N` numbers, or the protocol error naming `what`.
pub(crate) fn fixed<const N: usize>(what: &str, v: &[f64]) -> crate::Result<[f64; N]> {
    v.try_into().map_err(|_| crate::Error::protocol(format!("{N} numbers in {what}"), format!("{}", v.len())))
}
