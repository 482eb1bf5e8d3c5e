//! Point cloud and benchmark-metadata formats (SPEC §1.1, §1.2, §9.1).
//!
//! Entry points:
//! - [`read_point_cloud`] — any supported cloud file, format from extension and magic bytes:
//!   PLY (ascii, binary LE/BE), PCD (ascii, binary, binary_compressed), NPY (f32/f64/int, N×≥3),
//!   `torch.save` files holding one array (legacy pickle stream and zip archive), KITTI `.bin`
//!   (x, y, z, reflectance f32) and XYZ/TXT/CSV text.
//! - [`write_ply`], [`write_transform`], [`read_transform`] — outputs; writes are atomic.
//! - [`npy`] — typed `.npy` arrays (used by the parity tests on `shared/ref`).
//! - [`metadata`] — `gt.log`, `gt.info`, `gt_overlap.log` and the 3DMatch / KITTI metadata pickles.
//! - [`pickle`] — the minimal pickle reader behind the torch and metadata formats.
//!
//! Every parser works on a byte slice and returns a [`FormatError`]; the file-level functions wrap it
//! with the path into an [`Error`] whose message says what to fix.

pub mod cloud;
pub mod error;
pub mod kitti;
pub mod metadata;
pub mod npy;
pub mod pcd;
pub mod pickle;
pub mod ply;
pub mod torch;
pub mod transform;
pub mod xyz;

pub use cloud::{
    detect_format, parse_point_cloud, read_point_cloud, read_point_cloud_with, write_ply, write_ply_rgb, Format,
    PointCloud, ReadOptions,
};
pub use error::{Error, FormatError};
pub use transform::{parse_transform_text, read_transform, write_transform, TransformFormat};

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, then a rename, so a
/// failure never leaves a partial output file behind.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), Error> {
    use std::io::Write;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let io_err = |source| Error::Write { path: path.to_path_buf(), source };
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(e));
    }
    Ok(())
}

/// Locates the read-only `shared/` folder with the reference vectors and real data (SPEC §11.2):
/// `$SGNET_SHARED`, else `<workspace>/../shared` where the workspace is two levels above
/// `manifest_dir` (a crate's `CARGO_MANIFEST_DIR`). Returns `None` when absent so tests can skip,
/// unless `SGNET_REQUIRE_SHARED=1` (set by CI), which turns absence into a panic.
pub fn shared_dir(manifest_dir: &str) -> Option<std::path::PathBuf> {
    let candidate = match std::env::var_os("SGNET_SHARED") {
        Some(p) => std::path::PathBuf::from(p),
        None => std::path::Path::new(manifest_dir).join("../../../shared"),
    };
    if candidate.join("ref").is_dir() {
        return Some(candidate);
    }
    if std::env::var("SGNET_REQUIRE_SHARED").as_deref() == Ok("1") {
        panic!("SGNET_REQUIRE_SHARED=1 but the shared folder is missing at {}", candidate.display());
    }
    eprintln!("skipping: shared test data not found at {} (set SGNET_SHARED)", candidate.display());
    None
}
