//! How record values are encoded for storage, the same for every backend: dataset columns
//! as little-endian f64 blobs (bit-exact, 8 bytes a sample), and the kinds a record holds
//! (job status, dataset source, criterion) by their lowercase names, the same names the
//! JSON of the API uses.

use crate::train::CriterionKind;

use super::{DatasetSource, JobStatus, StoreError, StoreResult};

/// A column's samples as one blob: each f64 as its 8 little-endian bytes, so every bit
/// pattern (−0, subnormals, NaN payloads) survives the round trip.
pub fn encode_f64s(x: &[f64]) -> Vec<u8> {
    let mut out = Vec::with_capacity(x.len() * 8);
    for v in x {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// The samples of a blob made by [`encode_f64s`]; a length that is not a multiple of 8
/// means the record is corrupt.
pub fn decode_f64s(b: &[u8]) -> StoreResult<Vec<f64>> {
    if !b.len().is_multiple_of(8) {
        return Err(StoreError::Corrupt(format!(
            "column blob of {} bytes",
            b.len()
        )));
    }
    Ok(b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect())
}

/// A kind stored by its name: the one mapping between these enums and the text a backend
/// keeps, so no query spells a status, source or criterion by hand.
pub trait StoredName: Copy + Sized + 'static {
    /// What the value is, for the error a name no value has gives.
    const WHAT: &'static str;
    /// Every value.
    const ALL: &'static [Self];

    /// The stored name.
    fn name(self) -> &'static str;

    /// The value stored as `s`; an unknown name means the record is corrupt.
    fn from_name(s: &str) -> StoreResult<Self> {
        Self::ALL
            .iter()
            .copied()
            .find(|v| v.name() == s)
            .ok_or_else(|| StoreError::Corrupt(format!("{} {s:?}", Self::WHAT)))
    }
}

impl StoredName for JobStatus {
    const WHAT: &'static str = "job status";
    const ALL: &'static [Self] = &JobStatus::ALL;

    fn name(self) -> &'static str {
        self.as_str()
    }
}

impl StoredName for CriterionKind {
    const WHAT: &'static str = "criterion";
    const ALL: &'static [Self] = &[CriterionKind::Ls, CriterionKind::Iv, CriterionKind::Auto];

    fn name(self) -> &'static str {
        self.as_str()
    }
}

impl StoredName for DatasetSource {
    const WHAT: &'static str = "dataset source";
    const ALL: &'static [Self] = &[DatasetSource::Upload, DatasetSource::Simulation];

    fn name(self) -> &'static str {
        match self {
            DatasetSource::Upload => "upload",
            DatasetSource::Simulation => "simulation",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stored names are the JSON names, and each parses back to its value.
    fn names_match_json<T: StoredName + serde::Serialize + PartialEq + std::fmt::Debug>() {
        for &v in T::ALL {
            assert_eq!(serde_json::to_value(v).unwrap(), v.name());
            assert_eq!(T::from_name(v.name()).unwrap(), v);
        }
        assert!(matches!(
            T::from_name("nonsense"),
            Err(StoreError::Corrupt(_))
        ));
    }

    #[test]
    fn stored_names_are_the_json_names() {
        names_match_json::<JobStatus>();
        names_match_json::<CriterionKind>();
        names_match_json::<DatasetSource>();
    }

    #[test]
    fn columns_round_trip_bit_exact() {
        let x = [1.0 / 3.0, -0.0, f64::MIN_POSITIVE / 2.0, f64::NAN, -1e300];
        let back = decode_f64s(&encode_f64s(&x)).unwrap();
        assert_eq!(
            back.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            x.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert!(matches!(decode_f64s(&[0; 7]), Err(StoreError::Corrupt(_))));
    }
}
