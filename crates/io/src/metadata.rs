//! Benchmark metadata (SPEC §1.1, §1.2, §9.1): the 3DMatch `gt.log` / `gt.info` / `gt_overlap.log`
//! files and the 3DMatch / KITTI metadata pickles (lists of dicts with numpy arrays).

use crate::error::{Error, FormatError};
use crate::pickle::{parse_pickle, Value};
use crate::transform::Matrix4;
use std::path::Path;

/// One `gt.log` block: the pose mapping fragment `src_id` (j) into fragment `ref_id` (i).
#[derive(Debug, Clone, PartialEq)]
pub struct LogEntry {
    pub ref_id: usize,
    pub src_id: usize,
    pub num_fragments: usize,
    pub transform: Matrix4,
}

/// One `gt.info` block: the 6×6 information matrix of pair (ref_id, src_id).
#[derive(Debug, Clone, PartialEq)]
pub struct InfoEntry {
    pub ref_id: usize,
    pub src_id: usize,
    pub num_fragments: usize,
    pub information: [[f64; 6]; 6],
}

/// One `gt_overlap.log` line.
#[derive(Debug, Clone, PartialEq)]
pub struct OverlapEntry {
    pub ref_id: usize,
    pub src_id: usize,
    pub overlap: f64,
}

/// One pair of a 3DMatch metadata pickle; `pcd0` is ref, `pcd1` is src.
#[derive(Debug, Clone, PartialEq)]
pub struct ThreeDMatchPair {
    pub scene_name: String,
    pub frag_id0: usize,
    pub frag_id1: usize,
    pub pcd0: String,
    pub pcd1: String,
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
    pub overlap: f64,
}

impl ThreeDMatchPair {
    /// The 4×4 src → ref transform.
    pub fn transform(&self) -> Matrix4 {
        let r = &self.rotation;
        let t = &self.translation;
        [
            [r[0][0], r[0][1], r[0][2], t[0]],
            [r[1][0], r[1][1], r[1][2], t[1]],
            [r[2][0], r[2][1], r[2][2], t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}

/// One pair of a KITTI metadata pickle; `frame0` (later frame) is ref, `frame1` is src.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiPair {
    pub seq_id: usize,
    pub frame0: usize,
    pub frame1: usize,
    pub pcd0: String,
    pub pcd1: String,
    pub transform: Matrix4,
}

fn numbers(line: &str, ln: usize) -> Result<Vec<f64>, FormatError> {
    line.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f64>().map_err(|_| FormatError::Number { line: ln, text: t.into() }))
        .collect()
}

/// A block of `gt.log`/`gt.info`: the three header numbers and the matrix rows.
type Block = ([usize; 3], Vec<Vec<f64>>);

/// Splits a `gt.log`/`gt.info` text into blocks of a 3-number header and `rows` rows of `cols`.
fn blocks(text: &str, rows: usize, cols: usize) -> Result<Vec<Block>, FormatError> {
    let lines: Vec<(usize, &str)> =
        text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty()).collect();
    if lines.is_empty() {
        return Err(FormatError::Empty);
    }
    if !lines.len().is_multiple_of(rows + 1) {
        return Err(FormatError::Invalid(format!(
            "{} non-empty lines is not a whole number of {}-line blocks (header + {rows} rows)",
            lines.len(),
            rows + 1
        )));
    }
    let mut out = Vec::new();
    for chunk in lines.chunks(rows + 1) {
        let (hl, h) = chunk[0];
        let hv = numbers(h, hl)?;
        if hv.len() != 3 || hv.iter().any(|v| *v < 0.0 || v.fract() != 0.0) {
            return Err(FormatError::Columns { line: hl, expected: 3, found: hv.len() });
        }
        let mut m = Vec::new();
        for &(ln, l) in &chunk[1..] {
            let r = numbers(l, ln)?;
            if r.len() != cols {
                return Err(FormatError::Columns { line: ln, expected: cols, found: r.len() });
            }
            m.push(r);
        }
        out.push(([hv[0] as usize, hv[1] as usize, hv[2] as usize], m));
    }
    Ok(out)
}

pub fn parse_gt_log(text: &str) -> Result<Vec<LogEntry>, FormatError> {
    Ok(blocks(text, 4, 4)?
        .into_iter()
        .map(|(h, m)| {
            let mut t = [[0.0; 4]; 4];
            for i in 0..4 {
                t[i].copy_from_slice(&m[i]);
            }
            LogEntry { ref_id: h[0], src_id: h[1], num_fragments: h[2], transform: t }
        })
        .collect())
}

pub fn parse_gt_info(text: &str) -> Result<Vec<InfoEntry>, FormatError> {
    Ok(blocks(text, 6, 6)?
        .into_iter()
        .map(|(h, m)| {
            let mut t = [[0.0; 6]; 6];
            for i in 0..6 {
                t[i].copy_from_slice(&m[i]);
            }
            InfoEntry { ref_id: h[0], src_id: h[1], num_fragments: h[2], information: t }
        })
        .collect())
}

pub fn parse_gt_overlap(text: &str) -> Result<Vec<OverlapEntry>, FormatError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let v = numbers(line, i + 1)?;
        if v.len() != 3 {
            return Err(FormatError::Columns { line: i + 1, expected: 3, found: v.len() });
        }
        out.push(OverlapEntry { ref_id: v[0] as usize, src_id: v[1] as usize, overlap: v[2] });
    }
    Ok(out)
}

fn field<'a>(d: &'a Value, key: &str, i: usize) -> Result<&'a Value, FormatError> {
    d.get(key).ok_or_else(|| FormatError::Invalid(format!("pair {i}: missing key '{key}'")))
}
fn usize_field(d: &Value, key: &str, i: usize) -> Result<usize, FormatError> {
    field(d, key, i)?
        .as_i64()
        .and_then(|v| usize::try_from(v).ok())
        .ok_or_else(|| FormatError::Invalid(format!("pair {i}: '{key}' is not a non-negative integer")))
}
fn str_field(d: &Value, key: &str, i: usize) -> Result<String, FormatError> {
    field(d, key, i)?
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| FormatError::Invalid(format!("pair {i}: '{key}' is not a string")))
}
fn array_field<const N: usize>(d: &Value, key: &str, i: usize) -> Result<Vec<f64>, FormatError> {
    let a = field(d, key, i)?.to_ndarray().map_err(|e| FormatError::Invalid(format!("pair {i}: '{key}': {e}")))?;
    if a.len() != N {
        return Err(FormatError::Invalid(format!("pair {i}: '{key}' has shape {:?}, expected {N} values", a.shape)));
    }
    Ok(a.to_f64_vec())
}

fn pickle_list(bytes: &[u8]) -> Result<Vec<Value>, FormatError> {
    match parse_pickle(bytes)?.0 {
        Value::List(l) => Ok(l),
        _ => Err(FormatError::Invalid("the metadata pickle is not a list of pairs".into())),
    }
}

/// Parses `3DMatch/metadata/{train,val,3DMatch,3DLoMatch}.pkl`.
pub fn parse_3dmatch_pkl(bytes: &[u8]) -> Result<Vec<ThreeDMatchPair>, FormatError> {
    pickle_list(bytes)?
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let r = array_field::<9>(d, "rotation", i)?;
            let t = array_field::<3>(d, "translation", i)?;
            Ok(ThreeDMatchPair {
                scene_name: str_field(d, "scene_name", i)?,
                frag_id0: usize_field(d, "frag_id0", i)?,
                frag_id1: usize_field(d, "frag_id1", i)?,
                pcd0: str_field(d, "pcd0", i)?,
                pcd1: str_field(d, "pcd1", i)?,
                rotation: [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]],
                translation: [t[0], t[1], t[2]],
                overlap: field(d, "overlap", i)?.as_f64().unwrap_or(f64::NAN),
            })
        })
        .collect()
}

/// Parses `Kitti/metadata/{train,val,test}.pkl`.
pub fn parse_kitti_pkl(bytes: &[u8]) -> Result<Vec<KittiPair>, FormatError> {
    pickle_list(bytes)?
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let t = array_field::<16>(d, "transform", i)?;
            let mut m = [[0.0; 4]; 4];
            for (k, v) in t.iter().enumerate() {
                m[k / 4][k % 4] = *v;
            }
            Ok(KittiPair {
                seq_id: usize_field(d, "seq_id", i)?,
                frame0: usize_field(d, "frame0", i)?,
                frame1: usize_field(d, "frame1", i)?,
                pcd0: str_field(d, "pcd0", i)?,
                pcd1: str_field(d, "pcd1", i)?,
                transform: m,
            })
        })
        .collect()
}

fn read_with<T>(
    path: &Path,
    format: &'static str,
    f: impl FnOnce(&[u8]) -> Result<T, FormatError>,
) -> Result<T, Error> {
    let bytes = std::fs::read(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    f(&bytes).map_err(|source| Error::Format { path: path.to_path_buf(), format, source })
}

fn text(b: &[u8]) -> Result<&str, FormatError> {
    std::str::from_utf8(b).map_err(|_| FormatError::Invalid("not text".into()))
}

pub fn read_gt_log(path: impl AsRef<Path>) -> Result<Vec<LogEntry>, Error> {
    read_with(path.as_ref(), "gt.log", |b| parse_gt_log(text(b)?))
}
pub fn read_gt_info(path: impl AsRef<Path>) -> Result<Vec<InfoEntry>, Error> {
    read_with(path.as_ref(), "gt.info", |b| parse_gt_info(text(b)?))
}
pub fn read_gt_overlap(path: impl AsRef<Path>) -> Result<Vec<OverlapEntry>, Error> {
    read_with(path.as_ref(), "gt_overlap.log", |b| parse_gt_overlap(text(b)?))
}
pub fn read_3dmatch_pkl(path: impl AsRef<Path>) -> Result<Vec<ThreeDMatchPair>, Error> {
    read_with(path.as_ref(), "3DMatch metadata pickle", parse_3dmatch_pkl)
}
pub fn read_kitti_pkl(path: impl AsRef<Path>) -> Result<Vec<KittiPair>, Error> {
    read_with(path.as_ref(), "KITTI metadata pickle", parse_kitti_pkl)
}

/// `entries` in the `gt.log` / trajectory format: a header `ref_id src_id num_fragments`, then
/// the 4×4 transform, per entry (what [`parse_gt_log`] reads).
pub fn format_log(entries: &[LogEntry]) -> String {
    let mut out = String::new();
    for e in entries {
        out.push_str(&format!("{}\t{}\t{}\n", e.ref_id, e.src_id, e.num_fragments));
        for row in &e.transform {
            out.push_str(&format!("{:.10e} {:.10e} {:.10e} {:.10e}\n", row[0], row[1], row[2], row[3]));
        }
    }
    out
}
