//! Plain-text clouds (`.xyz`, `.txt`, `.csv`, `.pts`): one point a line, values separated by
//! whitespace or commas, the first three are x, y, z. Comment lines (`#`, `//`) and one leading
//! non-numeric header line (such as `x,y,z`) are skipped.

use crate::error::FormatError;

pub fn parse_xyz(bytes: &[u8]) -> Result<Vec<[f32; 3]>, FormatError> {
    if bytes.is_empty() {
        return Err(FormatError::Empty);
    }
    let text = std::str::from_utf8(bytes).map_err(|_| FormatError::Invalid("the file is not text".into()))?;
    let mut out = Vec::new();
    let mut seen_data = false;
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("//") {
            continue;
        }
        let tokens: Vec<&str> =
            line.split(|c: char| c == ',' || c == ';' || c.is_whitespace()).filter(|t| !t.is_empty()).collect();
        let parsed: Vec<Option<f64>> = tokens.iter().take(3).map(|t| t.parse::<f64>().ok()).collect();
        if !seen_data && parsed.iter().all(Option::is_none) {
            continue; // a header line
        }
        seen_data = true;
        if tokens.len() < 3 {
            return Err(FormatError::Columns { line: ln + 1, expected: 3, found: tokens.len() });
        }
        let mut p = [0f32; 3];
        for k in 0..3 {
            p[k] = parsed[k].ok_or_else(|| FormatError::Number { line: ln + 1, text: tokens[k].into() })? as f32;
        }
        out.push(p);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_with_header_and_whitespace() {
        let t = "x,y,z,intensity\n1,2,3,9\n# c\n 4 5 6\n";
        assert_eq!(parse_xyz(t.as_bytes()).unwrap(), vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert!(matches!(parse_xyz(b"1 2 3\n4 5\n"), Err(FormatError::Columns { line: 2, .. })));
        assert!(matches!(parse_xyz(b"1 2 3\n4 b 5\n"), Err(FormatError::Number { line: 2, .. })));
    }
}
