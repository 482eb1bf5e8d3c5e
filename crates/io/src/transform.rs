//! Rigid transforms as files: 4×4 text (row-major, as `gt.txt`), `.npy` (4, 4) and JSON
//! (`{"transform": [[..], ..]}` or a bare nested list). T maps source points into the target frame.

use crate::error::{Error, FormatError};
use std::path::Path;

pub type Matrix4 = [[f64; 4]; 4];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransformFormat {
    Text,
    Json,
}

fn check(m: Matrix4) -> Result<Matrix4, FormatError> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err(FormatError::Invalid("the transform holds NaN or infinite values".into()));
    }
    let last = m[3];
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Err(FormatError::Invalid(format!("the last row must be 0 0 0 1, found {last:?}")));
    }
    // R·Rᵀ ≈ I and det ≈ +1: a rigid transform, not a scaled or mirrored one.
    let mut worst = 0f64;
    for i in 0..3 {
        for j in 0..3 {
            let d: f64 = (0..3).map(|k| m[i][k] * m[j][k]).sum();
            worst = worst.max((d - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if worst > 1e-3 || det < 0.0 {
        return Err(FormatError::Invalid(format!(
            "the 3×3 block is not a rotation (|R·Rᵀ − I| = {worst:.2e}, det = {det:.4})"
        )));
    }
    Ok(m)
}

fn from_values(v: &[f64]) -> Result<Matrix4, FormatError> {
    let mut m = [[0.0, 0.0, 0.0, 0.0], [0.0; 4], [0.0; 4], [0.0, 0.0, 0.0, 1.0]];
    match v.len() {
        16 | 12 => {
            for (i, x) in v.iter().enumerate() {
                m[i / 4][i % 4] = *x;
            }
        }
        n => return Err(FormatError::Invalid(format!("expected 16 (4×4) or 12 (3×4) numbers, found {n}"))),
    }
    check(m)
}

/// Parses a whitespace/comma separated 4×4 (or 3×4) matrix; `#` lines are comments.
pub fn parse_transform_text(text: &str) -> Result<Matrix4, FormatError> {
    let mut vals = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        for t in line.split(|c: char| c == ',' || c.is_whitespace()).filter(|t| !t.is_empty()) {
            vals.push(t.parse::<f64>().map_err(|_| FormatError::Number { line: ln + 1, text: t.into() })?);
        }
    }
    from_values(&vals)
}

fn parse_json(bytes: &[u8]) -> Result<Matrix4, FormatError> {
    let v: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| FormatError::Invalid(format!("JSON: {e}")))?;
    let m = v.get("transform").unwrap_or(&v);
    let rows = m.as_array().ok_or_else(|| FormatError::Invalid("expected a nested 4×4 list".into()))?;
    let mut vals = Vec::new();
    for r in rows {
        for x in r.as_array().ok_or_else(|| FormatError::Invalid("expected a nested 4×4 list".into()))? {
            vals.push(x.as_f64().ok_or_else(|| FormatError::Invalid("non-numeric transform entry".into()))?);
        }
    }
    from_values(&vals)
}

/// Reads a transform file (`.txt`/`.log`/anything textual, `.npy`, `.json`).
pub fn read_transform(path: impl AsRef<Path>) -> Result<Matrix4, Error> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    let wrap = |format, source| Error::Format { path: path.to_path_buf(), format, source };
    if bytes.starts_with(b"\x93NUMPY") {
        let a = crate::npy::parse_npy(&bytes).map_err(|e| wrap("NPY", e))?;
        return from_values(&a.to_f64_vec()).map_err(|e| wrap("NPY", e));
    }
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    if ext.as_deref() == Some("json") || bytes.first() == Some(&b'{') || bytes.first() == Some(&b'[') {
        return parse_json(&bytes).map_err(|e| wrap("JSON", e));
    }
    let text = std::str::from_utf8(&bytes).map_err(|_| wrap("text", FormatError::Invalid("not text".into())))?;
    parse_transform_text(text).map_err(|e| wrap("transform text", e))
}

/// Text: four rows with round-trip precision. JSON: `{"transform": [[..] x4]}`.
pub fn transform_to_string(m: &Matrix4, format: TransformFormat) -> String {
    match format {
        TransformFormat::Text => {
            m.iter().map(|r| r.iter().map(|v| format!("{v:.17e}")).collect::<Vec<_>>().join(" ") + "\n").collect()
        }
        TransformFormat::Json => serde_json::json!({ "transform": m }).to_string() + "\n",
    }
}

/// Writes a transform atomically.
pub fn write_transform(path: impl AsRef<Path>, m: &Matrix4, format: TransformFormat) -> Result<(), Error> {
    crate::write_atomic(path.as_ref(), transform_to_string(m, format).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_roundtrip_and_validation() {
        let m = [[0.0, -1.0, 0.0, 1.5], [1.0, 0.0, 0.0, -2.0], [0.0, 0.0, 1.0, 0.25], [0.0, 0.0, 0.0, 1.0]];
        let s = transform_to_string(&m, TransformFormat::Text);
        assert_eq!(parse_transform_text(&s).unwrap(), m);
        assert_eq!(parse_json(transform_to_string(&m, TransformFormat::Json).as_bytes()).unwrap(), m);
        assert!(parse_transform_text("1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1").is_err()); // mirror
        assert!(parse_transform_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1").is_err()); // scale
        assert!(parse_transform_text("1 0 0\n0 1 0").is_err());
    }
}
