//! NumPy arrays: the `.npy` container (versions 1–3) and the typed [`NdArray`] shared with the pickle
//! reader (numpy arrays inside `torch.save` files and metadata pickles).

use crate::error::FormatError;

/// Element type of an array, with its byte order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DType {
    pub kind: Kind,
    /// Size in bytes of one element.
    pub size: usize,
    pub big_endian: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Float,
    Int,
    UInt,
    Bool,
}

impl DType {
    /// Parses a numpy type string such as `<f4`, `|b1`, `>i8` or `f8` (pickled dtypes carry the byte
    /// order separately, so `default_big_endian` fills in a missing prefix).
    pub fn parse(descr: &str, default_big_endian: bool) -> Result<Self, FormatError> {
        let bad = || FormatError::Unsupported(format!("numpy dtype {descr:?} (need bool, int, uint or float)"));
        let (big_endian, rest) = match descr.as_bytes().first() {
            Some(b'<') => (false, &descr[1..]),
            Some(b'>') => (true, &descr[1..]),
            Some(b'|') | Some(b'=') => (default_big_endian, &descr[1..]),
            _ => (default_big_endian, descr),
        };
        let mut chars = rest.chars();
        let kind = match chars.next() {
            Some('f') => Kind::Float,
            Some('i') => Kind::Int,
            Some('u') => Kind::UInt,
            Some('b') | Some('?') => Kind::Bool,
            _ => return Err(bad()),
        };
        let size: usize = if rest == "?" { 1 } else { chars.as_str().parse().map_err(|_| bad())? };
        let ok = match kind {
            Kind::Float => matches!(size, 4 | 8),
            Kind::Int | Kind::UInt => matches!(size, 1 | 2 | 4 | 8),
            Kind::Bool => size == 1,
        };
        if !ok {
            return Err(bad());
        }
        Ok(DType { kind, size, big_endian })
    }

    fn descr(&self) -> String {
        let order = if self.size == 1 {
            '|'
        } else if self.big_endian {
            '>'
        } else {
            '<'
        };
        let k = match self.kind {
            Kind::Float => 'f',
            Kind::Int => 'i',
            Kind::UInt => 'u',
            Kind::Bool => 'b',
        };
        format!("{order}{k}{}", self.size)
    }
}

/// A dense n-d array: raw element bytes in the file's order.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub dtype: DType,
    pub shape: Vec<usize>,
    /// Column-major (Fortran) element order instead of row-major.
    pub fortran_order: bool,
    pub data: Vec<u8>,
}

impl NdArray {
    /// Validates that `data` holds exactly `prod(shape)` elements.
    pub fn new(dtype: DType, shape: Vec<usize>, fortran_order: bool, data: Vec<u8>) -> Result<Self, FormatError> {
        let n = shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .and_then(|n| n.checked_mul(dtype.size))
            .ok_or_else(|| FormatError::Invalid(format!("array shape {shape:?} is too large")))?;
        if data.len() < n {
            return Err(FormatError::truncated(format!("array of shape {shape:?}"), n, data.len()));
        }
        let mut data = data;
        data.truncate(n);
        Ok(NdArray { dtype, shape, fortran_order, data })
    }

    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn element_f64(&self, i: usize) -> f64 {
        let s = self.dtype.size;
        let b = &self.data[i * s..(i + 1) * s];
        let mut buf = [0u8; 8];
        buf[..s].copy_from_slice(b);
        if self.dtype.big_endian {
            buf[..s].reverse();
        }
        match (self.dtype.kind, s) {
            (Kind::Float, 4) => f32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64,
            (Kind::Float, _) => f64::from_le_bytes(buf),
            (Kind::Bool, _) => (buf[0] != 0) as u8 as f64,
            (Kind::UInt, _) => u64::from_le_bytes(buf) as f64,
            (Kind::Int, _) => {
                let shift = 64 - 8 * s as u32;
                ((i64::from_le_bytes(buf) << shift) >> shift) as f64
            }
        }
    }

    fn element_i64(&self, i: usize) -> i64 {
        let s = self.dtype.size;
        let mut buf = [0u8; 8];
        buf[..s].copy_from_slice(&self.data[i * s..(i + 1) * s]);
        if self.dtype.big_endian {
            buf[..s].reverse();
        }
        match self.dtype.kind {
            Kind::Int => {
                let shift = 64 - 8 * s as u32;
                (i64::from_le_bytes(buf) << shift) >> shift
            }
            Kind::UInt | Kind::Bool => u64::from_le_bytes(buf) as i64,
            Kind::Float => self.element_f64(i) as i64,
        }
    }

    /// Row-major position → storage position.
    fn storage_index(&self, flat: usize) -> usize {
        if !self.fortran_order || self.shape.len() < 2 {
            return flat;
        }
        let mut rem = flat;
        let mut idx = vec![0usize; self.shape.len()];
        for (d, &n) in self.shape.iter().enumerate().rev() {
            idx[d] = rem % n;
            rem /= n;
        }
        let mut pos = 0;
        let mut stride = 1;
        for (d, &n) in self.shape.iter().enumerate() {
            pos += idx[d] * stride;
            stride *= n;
        }
        pos
    }

    /// All elements in row-major order as f64.
    pub fn to_f64_vec(&self) -> Vec<f64> {
        (0..self.len()).map(|i| self.element_f64(self.storage_index(i))).collect()
    }

    /// All elements in row-major order as f32 (rounded to nearest).
    pub fn to_f32_vec(&self) -> Vec<f32> {
        (0..self.len()).map(|i| self.element_f64(self.storage_index(i)) as f32).collect()
    }

    /// All elements in row-major order as i64 (floats truncate).
    pub fn to_i64_vec(&self) -> Vec<i64> {
        (0..self.len()).map(|i| self.element_i64(self.storage_index(i))).collect()
    }

    pub fn to_bool_vec(&self) -> Vec<bool> {
        (0..self.len()).map(|i| self.element_i64(self.storage_index(i)) != 0).collect()
    }

    /// Interprets the array as an (N, ≥3) table of points and returns its first three columns.
    pub fn to_points(&self) -> Result<Vec<[f32; 3]>, FormatError> {
        let (n, c) = match self.shape.as_slice() {
            [n, c] => (*n, *c),
            [c] if *c == 3 => (1, 3),
            _ => {
                return Err(FormatError::Invalid(format!(
                    "expected an (N, 3) or (N, >=3) array of coordinates, found shape {:?}",
                    self.shape
                )))
            }
        };
        if c < 3 {
            return Err(FormatError::Invalid(format!(
                "expected at least 3 columns (x, y, z), found shape {:?}",
                self.shape
            )));
        }
        if self.dtype.kind == Kind::Bool {
            return Err(FormatError::Unsupported("boolean arrays are not coordinates".into()));
        }
        Ok((0..n)
            .map(|r| {
                let at = |k: usize| self.element_f64(self.storage_index(r * c + k)) as f32;
                [at(0), at(1), at(2)]
            })
            .collect())
    }
}

const MAGIC: &[u8] = b"\x93NUMPY";

/// Parses a `.npy` file.
pub fn parse_npy(bytes: &[u8]) -> Result<NdArray, FormatError> {
    if bytes.is_empty() {
        return Err(FormatError::Empty);
    }
    if !bytes.starts_with(MAGIC) {
        return Err(FormatError::Header("missing the \\x93NUMPY magic".into()));
    }
    if bytes.len() < 10 {
        return Err(FormatError::truncated("npy preamble", 10, bytes.len()));
    }
    let major = bytes[6];
    let (hlen, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(FormatError::truncated("npy preamble", 12, bytes.len()));
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(FormatError::Unsupported(format!("npy format version {v}"))),
    };
    let end = start
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| FormatError::truncated("npy header", hlen, bytes.len() - start))?;
    let header =
        std::str::from_utf8(&bytes[start..end]).map_err(|_| FormatError::Header("header is not text".into()))?;
    let descr = dict_value(header, "descr").ok_or_else(|| FormatError::Header("no 'descr' key".into()))?;
    let descr = descr.trim().trim_matches(|c| c == '\'' || c == '"');
    let dtype = DType::parse(descr, false)?;
    let fortran = dict_value(header, "fortran_order")
        .ok_or_else(|| FormatError::Header("no 'fortran_order' key".into()))?
        .trim()
        .starts_with("True");
    let shape_txt = dict_value(header, "shape").ok_or_else(|| FormatError::Header("no 'shape' key".into()))?;
    let shape_txt = shape_txt.trim();
    let inner = shape_txt
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(|| FormatError::Header(format!("bad shape {shape_txt:?}")))?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.trim_end_matches('L').parse::<usize>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| FormatError::Header(format!("bad shape {shape_txt:?}")))?;
    NdArray::new(dtype, shape, fortran, bytes[end..].to_vec())
}

/// The text after `'key':` in a python dict literal, up to the next top-level comma.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let pat1 = format!("'{key}':");
    let pat2 = format!("\"{key}\":");
    let pos = header.find(&pat1).map(|p| p + pat1.len()).or_else(|| header.find(&pat2).map(|p| p + pat2.len()))?;
    let rest = &header[pos..];
    let mut depth = 0i32;
    for (i, ch) in rest.char_indices() {
        match ch {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth <= 0 => return Some(&rest[..i]),
            _ => {}
        }
    }
    Some(rest)
}

/// Serialises a row-major array as `.npy` version 1.0.
pub fn to_npy_bytes(array: &NdArray) -> Vec<u8> {
    let shape = match array.shape.len() {
        1 => format!("({},)", array.shape[0]),
        _ => format!("({})", array.shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': {}, 'shape': {}, }}",
        array.dtype.descr(),
        if array.fortran_order { "True" } else { "False" },
        shape
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + array.data.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&array.data);
    out
}

/// An (N, 3) little-endian f32 array of points.
pub fn points_to_ndarray(points: &[[f32; 3]]) -> NdArray {
    let data = points.iter().flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes())).collect();
    NdArray {
        dtype: DType { kind: Kind::Float, size: 4, big_endian: false },
        shape: vec![points.len(), 3],
        fortran_order: false,
        data,
    }
}

/// Reads a `.npy` file from disk.
pub fn read_npy(path: &std::path::Path) -> Result<NdArray, crate::Error> {
    let bytes = std::fs::read(path).map_err(|source| crate::Error::Read { path: path.to_path_buf(), source })?;
    parse_npy(&bytes).map_err(|source| crate::Error::Format { path: path.to_path_buf(), format: "NPY", source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_points() {
        let pts = vec![[1.0f32, 2.0, 3.0], [-4.5, 5.25, 6e-3]];
        let bytes = to_npy_bytes(&points_to_ndarray(&pts));
        let a = parse_npy(&bytes).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.to_points().unwrap(), pts);
    }

    #[test]
    fn fortran_order_is_transposed() {
        // 2x3 in column-major: columns (1,4), (2,5), (3,6)
        let data: Vec<u8> = [1i32, 4, 2, 5, 3, 6].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = NdArray::new(DType::parse("<i4", false).unwrap(), vec![2, 3], true, data).unwrap();
        assert_eq!(a.to_i64_vec(), vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn big_endian_and_negative_ints() {
        let data: Vec<u8> = [-2i16, 7].iter().flat_map(|v| v.to_be_bytes()).collect();
        let a = NdArray::new(DType::parse(">i2", false).unwrap(), vec![2], false, data).unwrap();
        assert_eq!(a.to_i64_vec(), vec![-2, 7]);
    }

    #[test]
    fn truncated_data_is_an_error() {
        let mut bytes = to_npy_bytes(&points_to_ndarray(&[[1.0, 2.0, 3.0]]));
        bytes.truncate(bytes.len() - 1);
        assert!(matches!(parse_npy(&bytes), Err(FormatError::Truncated { .. })));
    }
}
