//! Bad input gets a typed error with a message that says what to fix — never a panic.

use sgnet_io::{read_point_cloud, read_point_cloud_with, read_transform, Error, FormatError, ReadOptions};
use std::path::PathBuf;

fn tmp(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sgnet-io-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn format_err(r: Result<sgnet_io::PointCloud, Error>) -> FormatError {
    match r {
        Err(Error::Format { source, .. }) => source,
        other => panic!("expected a format error, got {other:?}"),
    }
}

#[test]
fn empty_files_in_every_format() {
    for ext in ["ply", "pcd", "npy", "pth", "bin", "xyz"] {
        let e = format_err(read_point_cloud(tmp(&format!("empty.{ext}"), b"")));
        assert_eq!(e, FormatError::Empty, "{ext}");
        assert!(e.to_string().contains("empty"));
    }
}

#[test]
fn non_finite_coordinates() {
    let p = tmp("nan.xyz", b"1 2 3\nnan 0 0\n4 5 inf\n");
    let e = format_err(read_point_cloud(&p));
    assert_eq!(e, FormatError::NonFinite { count: 2, first: 1 });
    assert!(e.to_string().contains("--drop-invalid"), "message says what to do: {e}");
    let c = read_point_cloud_with(&p, ReadOptions { drop_non_finite: true, ..Default::default() }).unwrap();
    assert_eq!(c.points, vec![[1.0, 2.0, 3.0]]);
    // all points invalid -> no points left is an error too
    let p = tmp("allnan.xyz", b"nan nan nan\n");
    let r = read_point_cloud_with(&p, ReadOptions { drop_non_finite: true, ..Default::default() });
    assert_eq!(format_err(r), FormatError::NoPoints);
}

#[test]
fn truncated_binaries() {
    let full = sgnet_io::ply::to_ply_bytes(&[[1.0, 2.0, 3.0]; 10]);
    let e = format_err(read_point_cloud(tmp("trunc.ply", &full[..full.len() - 5])));
    assert!(matches!(e, FormatError::Truncated { .. }), "{e}");
    let npy = sgnet_io::npy::to_npy_bytes(&sgnet_io::npy::points_to_ndarray(&[[1.0, 2.0, 3.0]; 10]));
    let e = format_err(read_point_cloud(tmp("trunc.npy", &npy[..npy.len() - 4])));
    assert!(matches!(e, FormatError::Truncated { .. }), "{e}");
    let e = format_err(read_point_cloud(tmp("trunc.bin", &[0u8; 35])));
    assert!(e.to_string().contains("multiple of 16"), "{e}");
    if let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) {
        let pth = std::fs::read(s.join("data/pairs/3dm_kitchen_6to5/cloud_bin_5.pth")).unwrap();
        for cut in [20, 200, pth.len() / 2, pth.len() - 30] {
            let e = format_err(read_point_cloud(tmp("trunc.pth", &pth[..cut])));
            assert!(matches!(e, FormatError::Truncated { .. } | FormatError::Invalid(_)), "cut {cut}: {e}");
        }
    }
}

#[test]
fn wrong_headers() {
    let e = format_err(read_point_cloud(tmp(
        "bad.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
    )));
    assert!(e.to_string().contains("'y'"), "{e}");
    let e = format_err(read_point_cloud(tmp("bad2.ply", b"ply\nformat binary_middle_endian 1.0\nend_header\n")));
    assert!(matches!(e, FormatError::Header(_)), "{e}");
    let e = format_err(read_point_cloud(tmp("bad.pcd", b"VERSION 0.7\nFIELDS a b c\nPOINTS 1\nDATA ascii\n1 2 3\n")));
    assert!(e.to_string().contains("x y z"), "{e}");
    let e = format_err(read_point_cloud(tmp("bad.npy", b"\x93NUMPY\x01\x00\x10\x00{'descr': '<c8'}")));
    assert!(matches!(e, FormatError::Header(_) | FormatError::Unsupported(_) | FormatError::Truncated { .. }), "{e}");
    // a PLY renamed to .pcd is recognised by its magic
    let ply = sgnet_io::ply::to_ply_bytes(&[[1.0, 2.0, 3.0]]);
    assert_eq!(read_point_cloud(tmp("really_ply.pcd", &ply)).unwrap().len(), 1);
    // an image is not a point cloud
    let r = read_point_cloud(tmp("photo.jpg", b"\xff\xd8\xff\xe0JFIF"));
    assert!(matches!(r, Err(Error::UnknownFormat { .. })), "{r:?}");
    // a (N, 2) array has no z
    let a = sgnet_io::npy::NdArray::new(
        sgnet_io::npy::DType::parse("<f4", false).unwrap(),
        vec![2, 2],
        false,
        vec![0u8; 16],
    )
    .unwrap();
    let e = format_err(read_point_cloud(tmp("twocols.npy", &sgnet_io::npy::to_npy_bytes(&a))));
    assert!(e.to_string().contains("3 columns"), "{e}");
}

#[test]
fn missing_path() {
    let r = read_point_cloud("/definitely/not/here.ply");
    let Err(e @ Error::Read { .. }) = r else { panic!("{r:?}") };
    assert!(e.to_string().contains("/definitely/not/here.ply"));
    assert!(matches!(read_transform("/nope/gt.txt"), Err(Error::Read { .. })));
}

#[test]
fn atomic_write_leaves_no_partial_file() {
    let dir = std::env::temp_dir().join(format!("sgnet-io-atomic-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("a.ply");
    sgnet_io::write_ply(&out, &[[1.0, 2.0, 3.0]]).unwrap();
    assert_eq!(read_point_cloud(&out).unwrap().len(), 1);
    // writing into a missing folder fails cleanly and creates nothing
    let bad = dir.join("missing/b.ply");
    assert!(matches!(sgnet_io::write_ply(&bad, &[[0.0; 3]]), Err(Error::Write { .. })));
    assert!(!bad.exists());
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
}

/// Inputs that crashed a fuzz target once; each must now be a clean error.
#[test]
fn fuzz_regressions() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions");
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        let r = read_point_cloud(&p);
        assert!(r.is_err(), "{}: {r:?}", p.display());
    }
}
