//! KITTI velodyne scans: little-endian f32 records (x, y, z, reflectance) (SPEC §1.2).

use crate::error::FormatError;

/// Parses a KITTI `.bin` scan; reflectance is dropped as the GeoTransformer preprocessing does.
pub fn parse_kitti_bin(bytes: &[u8]) -> Result<Vec<[f32; 3]>, FormatError> {
    if bytes.is_empty() {
        return Err(FormatError::Empty);
    }
    if !bytes.len().is_multiple_of(16) {
        return Err(FormatError::Invalid(format!(
            "size {} is not a multiple of 16 bytes (x, y, z, reflectance as f32); the file is truncated or not a KITTI scan",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(16)
        .map(|r| {
            let f = |k: usize| f32::from_le_bytes(r[4 * k..4 * k + 4].try_into().unwrap());
            [f(0), f(1), f(2)]
        })
        .collect())
}
