//! Serde forms of geometry values (issue 29: results and reconstruction edges travel between
//! processes): a [`Rigid`] as its row-major 4×4 matrix, a 6×6 information matrix as its rows.
//! serde_json's `float_roundtrip` keeps every f64 exact, so a value read back equals the one sent.

use sgnet_geom::Rigid;

/// `#[serde(with = "crate::serial::rigid_rows")]`: a pose as `[[f64; 4]; 4]`.
pub(crate) mod rigid_rows {
    use super::Rigid;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(t: &Rigid, s: S) -> Result<S::Ok, S::Error> {
        t.to_rows().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Rigid, D::Error> {
        let m = <[[f64; 4]; 4]>::deserialize(d)?;
        if m[3] != [0.0, 0.0, 0.0, 1.0] || m.iter().flatten().any(|x| !x.is_finite()) {
            return Err(serde::de::Error::custom("a pose: expected a finite 4×4 matrix with last row 0 0 0 1"));
        }
        Ok(Rigid::from_rows(&m))
    }
}

/// A 6×6 matrix as its rows.
pub(crate) fn matrix6_rows(m: &nalgebra::Matrix6<f64>) -> [[f64; 6]; 6] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// [`matrix6_rows`] read back.
pub(crate) fn matrix6_from_rows(r: &[[f64; 6]; 6]) -> nalgebra::Matrix6<f64> {
    nalgebra::Matrix6::from_fn(|i, j| r[i][j])
}
