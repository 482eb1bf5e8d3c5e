//! PCD (Point Cloud Library) versions 0.5–0.7: `DATA ascii`, `binary` and `binary_compressed`
//! (LZF, fields stored one after another); x, y, z of any numeric TYPE/SIZE, other fields skipped.

use crate::error::FormatError;

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    ty: u8,
    count: usize,
}

fn value(ty: u8, size: usize, b: &[u8]) -> Option<f64> {
    Some(match (ty, size) {
        (b'F', 4) => f32::from_le_bytes(b[..4].try_into().ok()?) as f64,
        (b'F', 8) => f64::from_le_bytes(b[..8].try_into().ok()?),
        (b'I', 1) => b[0] as i8 as f64,
        (b'I', 2) => i16::from_le_bytes(b[..2].try_into().ok()?) as f64,
        (b'I', 4) => i32::from_le_bytes(b[..4].try_into().ok()?) as f64,
        (b'I', 8) => i64::from_le_bytes(b[..8].try_into().ok()?) as f64,
        (b'U', 1) => b[0] as f64,
        (b'U', 2) => u16::from_le_bytes(b[..2].try_into().ok()?) as f64,
        (b'U', 4) => u32::from_le_bytes(b[..4].try_into().ok()?) as f64,
        (b'U', 8) => u64::from_le_bytes(b[..8].try_into().ok()?) as f64,
        _ => return None,
    })
}

/// Parses a PCD file and returns the point positions (NaN points of organised clouds are kept so
/// the caller can decide; see `ReadOptions::drop_non_finite`).
pub fn parse_pcd(bytes: &[u8]) -> Result<Vec<[f32; 3]>, FormatError> {
    if bytes.is_empty() {
        return Err(FormatError::Empty);
    }
    let mut pos = 0usize;
    let mut fields: Vec<Field> = Vec::new();
    let (mut sizes, mut types, mut counts) = (Vec::new(), Vec::new(), Vec::new());
    let (mut width, mut height, mut points): (Option<usize>, Option<usize>, Option<usize>) = (None, None, None);
    let data_kind;
    loop {
        let rest = &bytes[pos..];
        let n = rest.iter().position(|&c| c == b'\n').ok_or_else(|| FormatError::Header("no DATA line".into()))?;
        let line = std::str::from_utf8(&rest[..n]).map_err(|_| FormatError::Header("header is not text".into()))?;
        pos += n + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut t = line.split_whitespace();
        let key = t.next().unwrap_or("").to_ascii_uppercase();
        let vals: Vec<&str> = t.collect();
        let num = |v: &str| v.parse::<usize>().map_err(|_| FormatError::Header(format!("{key}: bad number {v:?}")));
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => {
                fields = vals.iter().map(|n| Field { name: n.to_string(), size: 4, ty: b'F', count: 1 }).collect()
            }
            "SIZE" => sizes = vals.iter().map(|v| num(v)).collect::<Result<_, _>>()?,
            "TYPE" => types = vals.iter().map(|v| v.as_bytes().first().copied().unwrap_or(b'?')).collect(),
            "COUNT" => counts = vals.iter().map(|v| num(v)).collect::<Result<_, _>>()?,
            "WIDTH" => width = Some(num(vals.first().copied().unwrap_or(""))?),
            "HEIGHT" => height = Some(num(vals.first().copied().unwrap_or(""))?),
            "POINTS" => points = Some(num(vals.first().copied().unwrap_or(""))?),
            "DATA" => {
                data_kind = vals.first().map(|s| s.to_ascii_lowercase()).unwrap_or_default();
                break;
            }
            other => return Err(FormatError::Header(format!("unknown header keyword {other:?}; is this a PCD file?"))),
        }
    }
    if fields.is_empty() {
        return Err(FormatError::Header("no FIELDS line".into()));
    }
    for (name, v) in [("SIZE", sizes.len()), ("TYPE", types.len()), ("COUNT", counts.len())] {
        if v != 0 && v != fields.len() {
            return Err(FormatError::Header(format!("{name} has {v} entries for {} fields", fields.len())));
        }
    }
    for (i, f) in fields.iter_mut().enumerate() {
        if let Some(&s) = sizes.get(i) {
            f.size = s;
        }
        if let Some(&t) = types.get(i) {
            f.ty = t;
        }
        if let Some(&c) = counts.get(i) {
            f.count = c;
        }
        if value(f.ty, f.size, &[0u8; 8]).is_none() {
            return Err(FormatError::Header(format!(
                "field {}: unsupported TYPE/SIZE {}{}",
                f.name, f.ty as char, f.size
            )));
        }
    }
    let n = match (points, width, height) {
        (Some(p), _, _) => p,
        (None, Some(w), h) => {
            w.checked_mul(h.unwrap_or(1)).ok_or_else(|| FormatError::Header("WIDTH*HEIGHT overflows".into()))?
        }
        _ => return Err(FormatError::Header("neither POINTS nor WIDTH given".into())),
    };
    let xyz: Vec<usize> = ["x", "y", "z"]
        .iter()
        .map(|n| {
            fields
                .iter()
                .position(|f| f.name == *n)
                .ok_or_else(|| FormatError::Header(format!("no field '{n}' (FIELDS must include x y z)")))
        })
        .collect::<Result<_, _>>()?;
    if let Some(&k) = xyz.iter().find(|&&k| fields[k].count == 0) {
        return Err(FormatError::Header(format!("field {} has COUNT 0", fields[k].name)));
    }
    let body = &bytes[pos..];
    match data_kind.as_str() {
        "ascii" => parse_ascii(body, &fields, &xyz, n),
        "binary" => {
            let row: usize = fields.iter().map(|f| f.size * f.count).sum();
            let needed = row.checked_mul(n).ok_or_else(|| FormatError::Header("POINTS overflows".into()))?;
            if body.len() < needed {
                return Err(FormatError::truncated(format!("{n} points of {row} bytes"), needed, body.len()));
            }
            let offs: Vec<usize> = fields
                .iter()
                .scan(0, |o, f| {
                    let r = *o;
                    *o += f.size * f.count;
                    Some(r)
                })
                .collect();
            Ok(body[..needed]
                .chunks_exact(row.max(1))
                .take(n)
                .map(|r| {
                    let g = |k: usize| {
                        let f = &fields[xyz[k]];
                        value(f.ty, f.size, &r[offs[xyz[k]]..]).unwrap_or(f64::NAN) as f32
                    };
                    [g(0), g(1), g(2)]
                })
                .collect())
        }
        "binary_compressed" => {
            if body.len() < 8 {
                return Err(FormatError::truncated("compressed sizes", 8, body.len()));
            }
            let csize = u32::from_le_bytes(body[0..4].try_into().unwrap()) as usize;
            let usize_ = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
            let comp = body
                .get(8..8 + csize)
                .ok_or_else(|| FormatError::truncated("compressed data", csize, body.len() - 8))?;
            let row: usize = fields.iter().map(|f| f.size * f.count).sum();
            if usize_ != row * n {
                return Err(FormatError::Invalid(format!(
                    "uncompressed size {usize_} does not match {n} points of {row} bytes"
                )));
            }
            let raw = lzf_decompress(comp, usize_)?;
            // Structure of arrays: field k occupies n*size*count bytes after the previous fields.
            let mut starts = Vec::new();
            let mut o = 0;
            for f in &fields {
                starts.push(o);
                o += n * f.size * f.count;
            }
            Ok((0..n)
                .map(|i| {
                    let g = |k: usize| {
                        let f = &fields[xyz[k]];
                        let at = starts[xyz[k]] + i * f.size * f.count;
                        value(f.ty, f.size, &raw[at..]).unwrap_or(f64::NAN) as f32
                    };
                    [g(0), g(1), g(2)]
                })
                .collect())
        }
        other => Err(FormatError::Unsupported(format!("PCD DATA {other:?}"))),
    }
}

fn parse_ascii(body: &[u8], fields: &[Field], xyz: &[usize], n: usize) -> Result<Vec<[f32; 3]>, FormatError> {
    let text = std::str::from_utf8(body).map_err(|_| FormatError::Invalid("ascii data is not text".into()))?;
    // column of each field's first value
    let cols: Vec<usize> = fields
        .iter()
        .scan(0, |o, f| {
            let r = *o;
            *o += f.count;
            Some(r)
        })
        .collect();
    let need = fields.iter().map(|f| f.count).sum::<usize>();
    let mut out = Vec::with_capacity(n.min(1 << 24));
    for (ln, line) in text.lines().enumerate() {
        if out.len() == n {
            break;
        }
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let t: Vec<&str> = line.split_whitespace().collect();
        if t.len() < need {
            return Err(FormatError::Columns { line: ln + 1, expected: need, found: t.len() });
        }
        let g = |k: usize| -> Result<f32, FormatError> {
            let s = t[cols[xyz[k]]];
            match s.to_ascii_lowercase().as_str() {
                "nan" => Ok(f32::NAN),
                _ => {
                    s.parse::<f64>().map(|v| v as f32).map_err(|_| FormatError::Number { line: ln + 1, text: s.into() })
                }
            }
        };
        out.push([g(0)?, g(1)?, g(2)?]);
    }
    if out.len() < n {
        return Err(FormatError::Invalid(format!("ascii data holds {} points, the header promises {n}", out.len())));
    }
    Ok(out)
}

/// LZF decompression (liblzf format, as used by PCL's binary_compressed).
pub fn lzf_decompress(input: &[u8], out_len: usize) -> Result<Vec<u8>, FormatError> {
    let bad = || FormatError::Invalid("corrupt LZF data".into());
    let mut out = Vec::with_capacity(out_len);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            let lit = input.get(i..i + len).ok_or_else(bad)?;
            if out.len() + len > out_len {
                return Err(bad());
            }
            out.extend_from_slice(lit);
            i += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(i).ok_or_else(bad)? as usize;
                i += 1;
            }
            len += 2;
            let back = ((ctrl & 0x1f) << 8) + *input.get(i).ok_or_else(bad)? as usize + 1;
            i += 1;
            if back > out.len() || out.len() + len > out_len {
                return Err(bad());
            }
            let start = out.len() - back;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != out_len {
        return Err(bad());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n";

    #[test]
    fn ascii_and_binary_agree() {
        let a = format!("{HEAD}DATA ascii\n1 2 3 0\n4 5 6 7\n");
        let mut b = format!("{HEAD}DATA binary\n").into_bytes();
        for (p, c) in [([1f32, 2., 3.], 0u32), ([4., 5., 6.], 7)] {
            for v in p {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&c.to_le_bytes());
        }
        let want = vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]];
        assert_eq!(parse_pcd(a.as_bytes()).unwrap(), want);
        assert_eq!(parse_pcd(&b).unwrap(), want);
        assert!(matches!(parse_pcd(&b[..b.len() - 1]), Err(FormatError::Truncated { .. })));
    }

    #[test]
    fn binary_compressed_literals_and_backrefs() {
        // x,y,z as SoA: x = [1, 1], y = [1, 1], z = [1, 1] -> 24 bytes of repeated 1.0f32.
        let one = 1f32.to_le_bytes();
        // literal run of 4 bytes, then a back-reference of length 20 at distance 4
        let mut comp = vec![3u8];
        comp.extend_from_slice(&one);
        let len = 20 - 2; // encoded length
        comp.push((7 << 5) as u8);
        comp.push((len - 7) as u8);
        comp.push(3); // distance 4 = 3 + 1
        let mut b = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary_compressed\n".as_bytes().to_vec();
        b.extend_from_slice(&(comp.len() as u32).to_le_bytes());
        b.extend_from_slice(&24u32.to_le_bytes());
        b.extend_from_slice(&comp);
        assert_eq!(parse_pcd(&b).unwrap(), vec![[1.0; 3]; 2]);
    }
}
