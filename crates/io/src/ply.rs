//! PLY (Stanford polygon format): ascii, binary little- and big-endian; x, y, z of the `vertex`
//! element in any scalar type; other properties, list properties and other elements (faces, range
//! grids) are skipped. Writing: binary little-endian float x, y, z.

use crate::error::FormatError;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn read(self, b: &[u8], big: bool) -> f64 {
        let mut buf = [0u8; 8];
        let n = self.size();
        buf[..n].copy_from_slice(&b[..n]);
        if big {
            buf[..n].reverse();
        }
        match self {
            Scalar::I8 => buf[0] as i8 as f64,
            Scalar::U8 => buf[0] as f64,
            Scalar::I16 => i16::from_le_bytes([buf[0], buf[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([buf[0], buf[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(buf),
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar(String, Scalar),
    List(Scalar, Scalar),
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Le,
    Be,
}

/// Parses a PLY file and returns the vertex positions.
pub fn parse_ply(bytes: &[u8]) -> Result<Vec<[f32; 3]>, FormatError> {
    if bytes.is_empty() {
        return Err(FormatError::Empty);
    }
    if !bytes.starts_with(b"ply") {
        return Err(FormatError::Header("the file does not start with 'ply'".into()));
    }
    let end = find(bytes, b"end_header").ok_or_else(|| FormatError::Header("no end_header line".into()))?;
    let mut body = end + b"end_header".len();
    // the header ends with "\n" or "\r\n"
    while body < bytes.len() && (bytes[body] == b'\r' || bytes[body] == b' ') {
        body += 1;
    }
    if body < bytes.len() && bytes[body] == b'\n' {
        body += 1;
    }
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| FormatError::Header("header is not text".into()))?;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    for (ln, line) in header.lines().enumerate().skip(1) {
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                encoding = Some(match t.get(1).copied() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::Le,
                    Some("binary_big_endian") => Encoding::Be,
                    other => return Err(FormatError::Header(format!("unknown format {other:?}"))),
                })
            }
            Some("element") => {
                let (Some(name), Some(count)) = (t.get(1), t.get(2)) else {
                    return Err(FormatError::Header(format!("line {}: element needs a name and a count", ln + 1)));
                };
                let count = count
                    .parse()
                    .map_err(|_| FormatError::Header(format!("line {}: bad element count {count:?}", ln + 1)))?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new() });
            }
            Some("property") => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| FormatError::Header(format!("line {}: property before any element", ln + 1)))?;
                let ty = |s: Option<&&str>| {
                    s.and_then(|s| Scalar::parse(s)).ok_or_else(|| {
                        FormatError::Header(format!("line {}: unknown property type in {line:?}", ln + 1))
                    })
                };
                if t.get(1) == Some(&"list") {
                    let (c, i) = (ty(t.get(2))?, ty(t.get(3))?);
                    t.get(4).ok_or_else(|| FormatError::Header(format!("line {}: list without name", ln + 1)))?;
                    el.props.push(Property::List(c, i));
                } else {
                    let s = ty(t.get(1))?;
                    let name = t
                        .get(2)
                        .ok_or_else(|| FormatError::Header(format!("line {}: property without name", ln + 1)))?;
                    el.props.push(Property::Scalar(name.to_string(), s));
                }
            }
            Some(other) => return Err(FormatError::Header(format!("line {}: unknown keyword {other:?}", ln + 1))),
        }
    }
    let encoding = encoding.ok_or_else(|| FormatError::Header("no format line".into()))?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| FormatError::Header("no 'vertex' element".into()))?;
    let xyz: Vec<usize> = ["x", "y", "z"]
        .iter()
        .map(|n| {
            elements[vi]
                .props
                .iter()
                .position(|p| matches!(p, Property::Scalar(name, _) if name == n))
                .ok_or_else(|| FormatError::Header(format!("vertex element has no scalar property '{n}'")))
        })
        .collect::<Result<_, _>>()?;
    let data = &bytes[body..];
    match encoding {
        Encoding::Ascii => read_ascii(data, &elements, vi, &xyz, header.lines().count() + 1),
        Encoding::Le | Encoding::Be => read_binary(data, &elements, vi, &xyz, encoding == Encoding::Be),
    }
}

fn find(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

fn read_binary(
    data: &[u8],
    elements: &[Element],
    vi: usize,
    xyz: &[usize],
    big: bool,
) -> Result<Vec<[f32; 3]>, FormatError> {
    let mut pos = 0usize;
    for el in &elements[..vi] {
        pos = skip_binary(data, pos, el, big)?;
    }
    let el = &elements[vi];
    let fixed: Option<usize> = el
        .props
        .iter()
        .map(|p| match p {
            Property::Scalar(_, s) => Some(s.size()),
            Property::List(..) => None,
        })
        .sum();
    let mut out = Vec::new();
    if let Some(row) = fixed {
        // Fast path: fixed-size vertex records.
        let needed = row.checked_mul(el.count).ok_or_else(|| FormatError::Invalid("vertex count overflows".into()))?;
        let avail = data.len().saturating_sub(pos);
        if needed > avail {
            return Err(FormatError::truncated(format!("{} vertices of {row} bytes", el.count), needed, avail));
        }
        let mut offs = Vec::new();
        let mut o = 0;
        for p in &el.props {
            if let Property::Scalar(_, s) = p {
                offs.push((o, *s));
                o += s.size();
            }
        }
        out.reserve(el.count);
        for r in data[pos..pos + needed].chunks_exact(row) {
            let g = |k: usize| {
                let (o, s) = offs[xyz[k]];
                s.read(&r[o..], big) as f32
            };
            out.push([g(0), g(1), g(2)]);
        }
        return Ok(out);
    }
    for _ in 0..el.count {
        let mut vals = [0f32; 3];
        for (k, p) in el.props.iter().enumerate() {
            match p {
                Property::Scalar(_, s) => {
                    let b = data.get(pos..pos + s.size()).ok_or_else(|| {
                        FormatError::truncated("vertex property", s.size(), data.len().saturating_sub(pos))
                    })?;
                    if let Some(j) = xyz.iter().position(|&x| x == k) {
                        vals[j] = s.read(b, big) as f32;
                    }
                    pos += s.size();
                }
                Property::List(c, i) => pos = skip_list(data, pos, *c, *i, big)?,
            }
        }
        out.push(vals);
    }
    Ok(out)
}

fn skip_list(data: &[u8], pos: usize, c: Scalar, i: Scalar, big: bool) -> Result<usize, FormatError> {
    let b = data
        .get(pos..pos + c.size())
        .ok_or_else(|| FormatError::truncated("list length", c.size(), data.len().saturating_sub(pos)))?;
    let n = c.read(b, big);
    if !(0.0..=1e9).contains(&n) {
        return Err(FormatError::Invalid(format!("list length {n} is not valid")));
    }
    let len = n as usize * i.size();
    let end = pos + c.size() + len;
    if end > data.len() {
        return Err(FormatError::truncated("list items", len, data.len().saturating_sub(pos + c.size())));
    }
    Ok(end)
}

fn skip_binary(data: &[u8], mut pos: usize, el: &Element, big: bool) -> Result<usize, FormatError> {
    for _ in 0..el.count {
        for p in &el.props {
            match p {
                Property::Scalar(_, s) => {
                    pos += s.size();
                    if pos > data.len() {
                        return Err(FormatError::truncated(format!("element '{}'", el.name), pos, data.len()));
                    }
                }
                Property::List(c, i) => pos = skip_list(data, pos, *c, *i, big)?,
            }
        }
    }
    Ok(pos)
}

fn read_ascii(
    data: &[u8],
    elements: &[Element],
    vi: usize,
    xyz: &[usize],
    first_line: usize,
) -> Result<Vec<[f32; 3]>, FormatError> {
    let text = std::str::from_utf8(data).map_err(|_| FormatError::Invalid("ascii body is not text".into()))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let skip: usize = elements[..vi].iter().map(|e| e.count).sum();
    for _ in 0..skip {
        lines.next().ok_or_else(|| FormatError::Invalid("ascii body ends before the vertex element".into()))?;
    }
    let el = &elements[vi];
    let mut out = Vec::with_capacity(el.count.min(1 << 24));
    for k in 0..el.count {
        let (ln, line) = lines.next().ok_or_else(|| {
            FormatError::Invalid(format!("ascii body holds {k} vertices, the header promises {}", el.count))
        })?;
        let line_no = first_line + ln;
        let mut tokens = line.split_whitespace();
        let mut vals = [0f32; 3];
        for (pi, p) in el.props.iter().enumerate() {
            let mut next =
                || tokens.next().ok_or(FormatError::Columns { line: line_no, expected: el.props.len(), found: pi });
            match p {
                Property::Scalar(..) => {
                    let t = next()?;
                    if let Some(j) = xyz.iter().position(|&x| x == pi) {
                        vals[j] =
                            t.parse::<f64>().map_err(|_| FormatError::Number { line: line_no, text: t.into() })? as f32;
                    }
                }
                Property::List(..) => {
                    let t = next()?;
                    let n: usize = t.parse().map_err(|_| FormatError::Number { line: line_no, text: t.into() })?;
                    for _ in 0..n {
                        next()?;
                    }
                }
            }
        }
        out.push(vals);
    }
    Ok(out)
}

/// Serialises points as binary little-endian PLY with float x, y, z.
pub fn to_ply_bytes(points: &[[f32; 3]]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by sgnet\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    );
    let mut out = Vec::with_capacity(header.len() + points.len() * 12);
    out.extend_from_slice(header.as_bytes());
    for p in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Binary little-endian PLY with one colour per point (uchar red, green, blue).
pub fn to_ply_bytes_rgb(points: &[[f32; 3]], rgb: &[[u8; 3]]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by sgnet\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    );
    let mut out = Vec::with_capacity(header.len() + points.len() * 15);
    out.extend_from_slice(header.as_bytes());
    for (p, c) in points.iter().zip(rgb) {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coloured_points_read_back_as_points() {
        let pts = [[1.0, 2.0, 3.0], [-4.5, 0.0, 7.25]];
        let bytes = to_ply_bytes_rgb(&pts, &[[255, 0, 0], [0, 10, 200]]);
        assert_eq!(parse_ply(&bytes).unwrap(), pts.to_vec());
    }

    #[test]
    fn ascii_with_faces_and_extra_props() {
        let s = "ply\r\nformat ascii 1.0\r\ncomment x\r\nelement vertex 2\r\nproperty double z\r\nproperty float x\r\nproperty uchar red\r\nproperty float y\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n3 1 255 2\r\n6 4 0 5\r\n3 0 1 1\r\n";
        assert_eq!(parse_ply(s.as_bytes()).unwrap(), vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
    }

    #[test]
    fn big_endian_binary_with_list_in_vertex() {
        let mut b = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty list uchar int idx\nproperty double x\nproperty double y\nproperty double z\nend_header\n".to_vec();
        b.push(2);
        b.extend_from_slice(&7i32.to_be_bytes());
        b.extend_from_slice(&8i32.to_be_bytes());
        for v in [1.5f64, -2.0, 3.25] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        assert_eq!(parse_ply(&b).unwrap(), vec![[1.5, -2.0, 3.25]]);
    }

    #[test]
    fn roundtrip_and_truncation() {
        let pts = vec![[0.5f32, 1.0, -2.0]; 5];
        let b = to_ply_bytes(&pts);
        assert_eq!(parse_ply(&b).unwrap(), pts);
        assert!(matches!(parse_ply(&b[..b.len() - 3]), Err(FormatError::Truncated { .. })));
    }
}
