//! The point cloud type and format dispatch (extension first, magic bytes to confirm or decide).

use crate::error::{Error, FormatError};
use std::path::Path;

/// A cloud of 3-D points in f32 (the network's precision, SPEC §0).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    pub points: Vec<[f32; 3]>,
}

impl PointCloud {
    pub fn new(points: Vec<[f32; 3]>) -> Self {
        PointCloud { points }
    }
    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
    /// Axis-aligned bounds (min, max); `None` for an empty cloud.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.points.first()?;
        Some(self.points.iter().fold((first, first), |(mut lo, mut hi), p| {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
            (lo, hi)
        }))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Ply,
    Pcd,
    Npy,
    Torch,
    KittiBin,
    Xyz,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::Ply => "PLY",
            Format::Pcd => "PCD",
            Format::Npy => "NPY",
            Format::Torch => "torch.save (.pth)",
            Format::KittiBin => "KITTI .bin",
            Format::Xyz => "XYZ text",
        }
    }
}

/// Options of [`read_point_cloud_with`].
#[derive(Debug, Clone, Copy, Default)]
pub struct ReadOptions {
    /// Skip points with NaN or infinite coordinates instead of failing (organised depth-camera
    /// clouds mark invalid pixels this way).
    pub drop_non_finite: bool,
    /// Force a format instead of detecting it.
    pub format: Option<Format>,
}

fn by_magic(bytes: &[u8]) -> Option<Format> {
    if bytes.starts_with(b"ply") {
        Some(Format::Ply)
    } else if bytes.starts_with(b"\x93NUMPY") {
        Some(Format::Npy)
    } else if bytes.starts_with(b"# .PCD") || bytes.starts_with(b"VERSION") || bytes.starts_with(b"FIELDS") {
        Some(Format::Pcd)
    } else if crate::torch::looks_like_torch(bytes) {
        Some(Format::Torch)
    } else {
        None
    }
}

/// Detects the format from the extension; when the extension is unknown or contradicts a
/// recognisable magic, the magic decides.
pub fn detect_format(path: &Path, bytes: &[u8]) -> Option<Format> {
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    let by_ext = match ext.as_deref() {
        Some("ply") => Some(Format::Ply),
        Some("pcd") => Some(Format::Pcd),
        Some("npy") => Some(Format::Npy),
        Some("pth") | Some("pt") | Some("pkl") | Some("pickle") => Some(Format::Torch),
        Some("bin") => Some(Format::KittiBin),
        Some("xyz") | Some("txt") | Some("csv") | Some("pts") | Some("asc") => Some(Format::Xyz),
        _ => None,
    };
    match (by_ext, by_magic(bytes)) {
        (Some(Format::KittiBin), _) | (Some(Format::Xyz), None) => by_ext,
        (_, Some(m)) => Some(m),
        (e, None) => e,
    }
}

/// Parses bytes in the given format and validates the result.
pub fn parse_point_cloud(bytes: &[u8], format: Format, opts: ReadOptions) -> Result<PointCloud, FormatError> {
    if bytes.is_empty() {
        return Err(FormatError::Empty);
    }
    let mut points = match format {
        Format::Ply => crate::ply::parse_ply(bytes)?,
        Format::Pcd => crate::pcd::parse_pcd(bytes)?,
        Format::Npy => crate::npy::parse_npy(bytes)?.to_points()?,
        Format::Torch => crate::torch::parse_torch_array(bytes)?.to_points()?,
        Format::KittiBin => crate::kitti::parse_kitti_bin(bytes)?,
        Format::Xyz => crate::xyz::parse_xyz(bytes)?,
    };
    let bad: Vec<usize> =
        points.iter().enumerate().filter(|(_, p)| !p.iter().all(|v| v.is_finite())).map(|(i, _)| i).collect();
    if !bad.is_empty() {
        if opts.drop_non_finite {
            points.retain(|p| p.iter().all(|v| v.is_finite()));
        } else {
            return Err(FormatError::NonFinite { count: bad.len(), first: bad[0] });
        }
    }
    if points.is_empty() {
        return Err(FormatError::NoPoints);
    }
    Ok(PointCloud { points })
}

/// Reads a point cloud file of any supported format.
pub fn read_point_cloud(path: impl AsRef<Path>) -> Result<PointCloud, Error> {
    read_point_cloud_with(path, ReadOptions::default())
}

pub fn read_point_cloud_with(path: impl AsRef<Path>, opts: ReadOptions) -> Result<PointCloud, Error> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    let format = match opts.format {
        Some(f) => f,
        None => detect_format(path, &bytes).ok_or_else(|| Error::UnknownFormat { path: path.to_path_buf() })?,
    };
    parse_point_cloud(&bytes, format, opts).map_err(|source| Error::Format {
        path: path.to_path_buf(),
        format: format.name(),
        source,
    })
}

/// Writes a binary little-endian PLY (float x, y, z), atomically.
pub fn write_ply(path: impl AsRef<Path>, points: &[[f32; 3]]) -> Result<(), Error> {
    crate::write_atomic(path.as_ref(), &crate::ply::to_ply_bytes(points))
}

/// [`write_ply`] with one colour per point (`rgb` as long as `points`).
pub fn write_ply_rgb(path: impl AsRef<Path>, points: &[[f32; 3]], rgb: &[[u8; 3]]) -> Result<(), Error> {
    assert_eq!(points.len(), rgb.len(), "one colour per point");
    crate::write_atomic(path.as_ref(), &crate::ply::to_ply_bytes_rgb(points, rgb))
}
