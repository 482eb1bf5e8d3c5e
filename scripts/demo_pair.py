#!/usr/bin/env python3
"""Build the bundled demo pair in assets/demo from CGAL's hippo scans (Debian bookworm packages).

    python scripts/demo_pair.py [--out assets/demo] [--seed 7] [--starts 128] [--debs DIR]

What it does:
 1. `apt-get download libcgal-demo libcgal-dev` into a temporary folder (or takes the two .deb files
    from --debs DIR), `dpkg-deb -x` both. libcgal-demo ships usr/share/doc/libcgal-dev/data.tar.gz,
    which holds data/points_3/hippo1.ply (6,104 points) and hippo2.ply (4,387 points); libcgal-dev
    ships usr/share/doc/libcgal-dev/copyright (the licence check reads it).
 2. Reads both PLYs (binary little-endian, double x y z nx ny nz) with scripts/plyio.py and keeps
    x, y, z as float32: hippo2 is the SOURCE, hippo1 the TARGET.
 3. Ground truth, two independent derivations on the float32 points (as written):
    (a) Open3D: voxel downsample (voxel = 2.5 x spacing), normals (hybrid radius 2 voxel, 30 nn),
        FPFH (radius 5 voxel, 100 nn), RANSAC on feature matches with the mutual filter, then
        point-to-plane ICP on the full clouds (distance 2.5 spacing, then 1.5 spacing);
    (b) no features: point-to-plane ICP on the downsampled clouds from --starts rotations spread
        over SO(3) (a super-Fibonacci spiral of unit quaternions), centroids aligned, coarse to
        fine; the start with the best fitness (then RMSE) is refined with the same full-cloud ICP.
    They must agree (rotation < 0.5 deg, translation < 1 spacing) or nothing is written.
    gt.txt is (a) after its final ICP (rounded to 12 decimals, rotation re-orthonormalised).
 4. Writes src_xyz.ply, tgt_xyz.ply, gt.txt, SOURCE.md and README.md into --out, each to a
    temporary file first and then renamed, after everything has been computed.

Deterministic: Open3D runs single-threaded (OMP_NUM_THREADS=1, set before it is imported) with
its global seed set to --seed, so RANSAC gives the same answer on every run.
Needs: numpy, scipy, open3d (e.g. a venv with `pip install open3d scipy`), apt-get and dpkg-deb.
"""

import os

os.environ["OMP_NUM_THREADS"] = "1"  # before open3d / numpy load their thread pools

import argparse
import glob
import hashlib
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plyio  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA_TARBALL = "usr/share/doc/libcgal-dev/data.tar.gz"
COPYRIGHT = "usr/share/doc/libcgal-dev/copyright"
SRC_MEMBER = "data/points_3/hippo2.ply"
TGT_MEMBER = "data/points_3/hippo1.ply"
EXPECTED_COUNTS = {SRC_MEMBER: 4387, TGT_MEMBER: 6104}
# The statement in the copyright file that covers files without a notice of their own.
CC0_ANCHOR = "All other files that do not have an explicit copyright notice"
# A later Debian section of that file; its heading says CC0 but its body is an MIT-style notice.
CC0_HEADING = "statement for files under the CC0 license"


def log(*a):
    print(*a, flush=True)


def sha256_bytes(b):
    return hashlib.sha256(b).hexdigest()


def sha256_file(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def deb_field(deb, field):
    return subprocess.run(["dpkg-deb", "-f", deb, field], check=True, capture_output=True, text=True).stdout.strip()


def fetch_debs(work, debs_dir):
    if debs_dir:
        found = {}
        for deb in sorted(glob.glob(os.path.join(debs_dir, "*.deb"))):
            found[deb_field(deb, "Package")] = deb
    else:
        log("apt-get download libcgal-demo libcgal-dev  (into a temporary folder)")
        subprocess.run(["apt-get", "download", "libcgal-demo", "libcgal-dev"], cwd=work, check=True)
        found = {deb_field(d, "Package"): d for d in sorted(glob.glob(os.path.join(work, "*.deb")))}
    for name in ("libcgal-demo", "libcgal-dev"):
        if name not in found:
            sys.exit(f"error: no {name} .deb found")
    return found["libcgal-demo"], found["libcgal-dev"]


def extract(deb, dest):
    os.makedirs(dest, exist_ok=True)
    subprocess.run(["dpkg-deb", "-x", deb, dest], check=True)


def header_lines(ply_bytes):
    end = ply_bytes.index(b"end_header")
    return ply_bytes[:end].decode("ascii", "replace").splitlines() + ["end_header"]


def cc0_lines(copyright_text):
    """The verbatim lines of the statement that puts notice-less files under CC0 1.0."""
    lines = copyright_text.splitlines()
    for i, line in enumerate(lines):
        if CC0_ANCHOR in line:
            block = []
            for l in lines[i:]:
                if not l.strip():
                    break
                block.append(l)
            text = " ".join(block)
            if "CC0 1.0" not in text and "CC0-1.0" not in text:
                sys.exit("error: the statement on files without a notice does not name CC0 1.0:\n" + "\n".join(block))
            return block
    sys.exit(f"error: {COPYRIGHT} has no line containing {CC0_ANCHOR!r}; check the licence by hand")


def cc0_section(copyright_text):
    """The Debian section whose heading names the CC0 licence: (heading, first lines of its body)."""
    lines = copyright_text.splitlines()
    for i, line in enumerate(lines):
        if CC0_HEADING in line:
            body = [l for l in lines[i + 2:i + 16]]
            return line, body
    return None, []


def median_spacing(p):
    d, _ = cKDTree(p).query(p, k=2)
    return float(np.median(d[:, 1]))


def transform(T, p):
    return p @ T[:3, :3].T + T[:3, 3]


def rot_angle_deg(R):
    """Rotation angle of R, accurate for tiny angles too (atan2 of sin and cos, not arccos)."""
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(np.linalg.norm(v) / 2.0, (np.trace(R) - 1.0) / 2.0)))


def overlap(src, tgt_tree, T, radius):
    d, _ = tgt_tree.query(transform(T, src), k=1)
    return float(np.mean(d < radius))


def tidy(T, decimals=12):
    """T rounded to `decimals` places and its rotation re-orthonormalised (nearest rotation, SVD):
    Open3D's parallel reductions vary in the last bits between runs, this makes gt.txt byte-stable."""
    R = np.round(T[:3, :3], decimals)
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    out = np.eye(4)
    out[:3, :3] = U @ D @ Vt
    out[:3, 3] = np.round(T[:3, 3], decimals)
    return out


def small(x, unit=""):
    """A difference for SOURCE.md: below 1e-9 it is run-to-run noise, so print it as such."""
    return f"< 1e-9{unit}" if abs(x) < 1e-9 else f"{x:.2e}{unit}"


def quat_to_matrix(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def so3_spiral(n):
    """n rotations spread evenly over SO(3): a super-Fibonacci spiral of unit quaternions
    (Alexa, CVPR 2022): s = i + 1/2, r = sqrt(s/n), R = sqrt(1 - s/n), alpha = 2 pi s / phi,
    beta = 2 pi s / psi with phi = sqrt(2) and psi the root of psi^4 = psi + 4."""
    phi = np.sqrt(2.0)
    psi = 1.533751168755204288118041
    out = []
    for i in range(n):
        s = i + 0.5
        r, R = np.sqrt(s / n), np.sqrt(1.0 - s / n)
        a, b = 2 * np.pi * s / phi, 2 * np.pi * s / psi
        out.append(quat_to_matrix(np.array([r * np.sin(a), r * np.cos(a), R * np.sin(b), R * np.cos(b)])))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(REPO, "assets", "demo"))
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--starts", type=int, default=128, help="start rotations of derivation (b)")
    ap.add_argument("--debs", help="folder holding libcgal-demo_*.deb and libcgal-dev_*.deb (skips apt-get)")
    args = ap.parse_args()

    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    o3d.utility.random.seed(args.seed)
    reg = o3d.pipelines.registration
    log(f"open3d {o3d.__version__}, numpy {np.__version__}, seed {args.seed}, OMP_NUM_THREADS=1")

    work = tempfile.mkdtemp(prefix="demo_pair-")
    try:
        deb_demo, deb_dev = fetch_debs(work, args.debs)
        debs = {}
        for deb in (deb_demo, deb_dev):
            debs[deb_field(deb, "Package")] = {
                "file": os.path.basename(deb), "version": deb_field(deb, "Version"), "sha256": sha256_file(deb)}
        for name, d in debs.items():
            log(f"  {name} {d['version']}  {d['file']}  sha256 {d['sha256']}")
        extract(deb_demo, os.path.join(work, "demo"))
        extract(deb_dev, os.path.join(work, "dev"))
        tarball = os.path.join(work, "demo", DATA_TARBALL)
        if not os.path.exists(tarball):
            sys.exit(f"error: {DATA_TARBALL} is not in libcgal-demo")
        raw = {}
        with tarfile.open(tarball, "r:gz") as tar:
            for m in (SRC_MEMBER, TGT_MEMBER):
                raw[m] = tar.extractfile(m).read()
        with open(os.path.join(work, "dev", COPYRIGHT), encoding="utf-8") as f:
            copyright_text = f.read()
        copyright_sha = sha256_bytes(copyright_text.encode("utf-8"))
    finally:
        shutil.rmtree(work, ignore_errors=True)

    licence = cc0_lines(copyright_text)
    log(f"licence statement in {COPYRIGHT} (libcgal-dev):")
    for l in licence:
        log("  | " + l)

    clouds = {}
    for m in (SRC_MEMBER, TGT_MEMBER):
        hdr = header_lines(raw[m])
        if any(("copyright" in l.lower() or "licen" in l.lower()) for l in hdr):
            sys.exit(f"error: {m} carries its own notice in its header; check its licence by hand")
        ply = plyio.read_ply(raw[m])
        v = ply["vertex"]
        p = np.stack([v["x"], v["y"], v["z"]], axis=1)
        if len(p) != EXPECTED_COUNTS[m]:
            sys.exit(f"error: {m} has {len(p)} points, expected {EXPECTED_COUNTS[m]}")
        if not np.all(np.isfinite(p)):
            sys.exit(f"error: {m} has non-finite coordinates")
        clouds[m] = {"points": p.astype(np.float32).astype(np.float64), "header": hdr, "sha256": sha256_bytes(raw[m]),
                     "props": list(v.keys())}
        log(f"{m}: {len(p)} points, properties {list(v.keys())}, sha256 {clouds[m]['sha256']}")
    src = clouds[SRC_MEMBER]["points"]
    tgt = clouds[TGT_MEMBER]["points"]

    s_src, s_tgt = median_spacing(src), median_spacing(tgt)
    s = max(s_src, s_tgt)
    voxel = 2.5 * s
    log(f"median NN spacing: source {s_src:.6g}, target {s_tgt:.6g}; s = {s:.6g}, voxel = 2.5 s = {voxel:.6g}")

    def pcd(p):
        c = o3d.geometry.PointCloud()
        c.points = o3d.utility.Vector3dVector(p)
        return c

    def normals(c, radius):
        c.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))

    src_full, tgt_full = pcd(src), pcd(tgt)
    normals(src_full, 2 * voxel)
    normals(tgt_full, 2 * voxel)
    src_down, tgt_down = src_full.voxel_down_sample(voxel), tgt_full.voxel_down_sample(voxel)
    normals(src_down, 2 * voxel)
    normals(tgt_down, 2 * voxel)
    log(f"downsampled: source {len(src_down.points)}, target {len(tgt_down.points)} points")

    p2l = reg.TransformationEstimationPointToPlane()
    fine_schedule = (2.5 * s, 1.5 * s)

    def refine_full(T):
        for dist in fine_schedule:
            r = reg.registration_icp(src_full, tgt_full, dist, T, p2l,
                                     reg.ICPConvergenceCriteria(1e-10, 1e-10, 200))
            T = r.transformation
        return T, r

    # (a) FPFH + RANSAC + ICP.
    def fpfh(c):
        return reg.compute_fpfh_feature(c, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))

    t0 = time.perf_counter()
    f_src, f_tgt = fpfh(src_down), fpfh(tgt_down)
    ransac_dist = 1.5 * voxel
    ransac = reg.registration_ransac_based_on_feature_matching(
        src_down, tgt_down, f_src, f_tgt, True, ransac_dist,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(ransac_dist)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    log(f"(a) RANSAC: fitness {ransac.fitness:.4f}, inlier RMSE {ransac.inlier_rmse:.6g}, "
        f"rotation {rot_angle_deg(ransac.transformation[:3, :3]):.3f} deg ({time.perf_counter() - t0:.1f} s)")
    T_a, icp_a = refine_full(np.asarray(ransac.transformation))
    log(f"(a) final ICP (full clouds, {fine_schedule[-1]:.4g}): fitness {icp_a.fitness:.4f}, "
        f"inlier RMSE {icp_a.inlier_rmse:.6g}")

    # (b) multi-start ICP, no features.
    c_src = np.asarray(src_down.points).mean(0)
    c_tgt = np.asarray(tgt_down.points).mean(0)
    coarse_schedule = (8 * voxel, 4 * voxel, 2 * voxel, voxel)
    score_dist = 1.5 * voxel
    starts = []
    t0 = time.perf_counter()
    for R0 in so3_spiral(args.starts):
        T = np.eye(4)
        T[:3, :3] = R0
        T[:3, 3] = c_tgt - R0 @ c_src
        for dist in coarse_schedule:
            T = reg.registration_icp(src_down, tgt_down, dist, T, p2l,
                                     reg.ICPConvergenceCriteria(1e-8, 1e-8, 50)).transformation
        ev = reg.evaluate_registration(src_down, tgt_down, score_dist, T)
        starts.append((ev.fitness, -ev.inlier_rmse, np.asarray(T)))
    starts.sort(key=lambda x: (x[0], x[1]), reverse=True)
    best_fit, best_rmse, T_b0 = starts[0][0], -starts[0][1], starts[0][2]
    near = [x for x in starts if rot_angle_deg(x[2][:3, :3].T @ T_b0[:3, :3]) < 2.0]
    other = [x for x in starts if rot_angle_deg(x[2][:3, :3].T @ T_b0[:3, :3]) >= 5.0]
    runner_up = other[0][0] if other else float("nan")
    log(f"(b) {args.starts} starts: best fitness {best_fit:.4f} (RMSE {best_rmse:.6g}); {len(near)} starts "
        f"converged within 2 deg of it; best other solution (>= 5 deg away) fitness {runner_up:.4f} "
        f"({time.perf_counter() - t0:.1f} s)")
    T_b, icp_b = refine_full(T_b0)
    log(f"(b) final ICP: fitness {icp_b.fitness:.4f}, inlier RMSE {icp_b.inlier_rmse:.6g}")

    def diff(Ta, Tb):
        return (rot_angle_deg(Ta[:3, :3].T @ Tb[:3, :3]), float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])),
                float(np.sqrt(np.mean(np.sum((transform(Ta, src) - transform(Tb, src)) ** 2, axis=1)))))

    d_coarse = diff(T_a, T_b0)
    d_final = diff(T_a, T_b)
    d_ransac = diff(T_a, np.asarray(ransac.transformation))
    for name, d in (("(a) vs (b) before its full-cloud ICP", d_coarse), ("(a) vs (b), both final", d_final),
                    ("(a) RANSAC vs (a) final", d_ransac)):
        log(f"{name}: rotation {d[0]:.3g} deg, translation {d[1]:.3g}, point RMS {d[2]:.3g} "
            f"({d[2] / s:.3g} spacings)")
    if not (d_final[0] < 0.5 and d_final[1] < s and d_coarse[0] < 0.5 and d_coarse[1] < s):
        sys.exit("error: derivations (a) and (b) disagree; nothing written")

    gt = tidy(T_a)
    tree = cKDTree(tgt)
    ov_radius = 2 * s
    ov = {"gt": overlap(src, tree, gt, ov_radius), "identity": overlap(src, tree, np.eye(4), ov_radius),
          "inverse of gt": overlap(src, tree, np.linalg.inv(gt), ov_radius)}
    gt_angle = rot_angle_deg(gt[:3, :3])
    for k, v in ov.items():
        log(f"overlap at {k}: {v:.4f}")
    log(f"gt: rotation {gt_angle:.3f} deg, translation {np.linalg.norm(gt[:3, 3]):.4g}")

    ext = {"src": (src.min(0), src.max(0)), "tgt": (tgt.min(0), tgt.max(0))}
    f3 = lambda v: "(" + ", ".join(f"{x:.4f}" for x in v) + ")"  # noqa: E731
    dev, demo = debs["libcgal-dev"], debs["libcgal-demo"]
    md = []
    md.append("Kind: object.")
    md.append("")
    md.append("# Demo pair: CGAL hippo scans (hippo2 -> hippo1)")
    md.append("")
    md.append("Two partial range scans of a hippo figurine from CGAL's example data. Made by "
              "`scripts/demo_pair.py` (re-runnable; deterministic).")
    md.append("")
    md.append("- SOURCE cloud: `src_xyz.ply` = `hippo2.ply` "
              f"({len(src)} points)")
    md.append(f"- TARGET cloud: `tgt_xyz.ply` = `hippo1.ply` ({len(tgt)} points)")
    md.append("- both binary little-endian PLY, `float x, y, z` only (the originals' double x y z converted "
              "to float32; their normals dropped)")
    md.append("- `gt.txt`: 4x4 row-major homogeneous matrix T (17 significant digits) mapping SOURCE points "
              "into the TARGET frame: p_target = T[:3,:3] @ p_source + T[:3,3].")
    md.append(f"- GT magnitude: rotation {gt_angle:.2f} deg, translation {np.linalg.norm(gt[:3, 3]):.4f} (units)")
    md.append("")
    md.append("## Provenance")
    md.append("")
    md.append(f"- Debian bookworm package `libcgal-demo` version `{demo['version']}` (`{demo['file']}`, "
              f"SHA256 `{demo['sha256']}`), fetched with `apt-get download libcgal-demo`.")
    md.append(f"- Inside it: `/{DATA_TARBALL}`; inside that tarball: `{TGT_MEMBER}` and `{SRC_MEMBER}`.")
    for m, role in ((SRC_MEMBER, "source"), (TGT_MEMBER, "target")):
        c = clouds[m]
        md.append(f"- `{m}` ({role}): SHA256 `{c['sha256']}`, {len(c['points'])} vertices, header:")
        md.append("")
        md.append("  ```")
        md.extend("  " + l for l in c["header"])
        md.append("  ```")
    md.append(f"- Licence text from Debian package `libcgal-dev` version `{dev['version']}` (`{dev['file']}`, "
              f"SHA256 `{dev['sha256']}`): `/{COPYRIGHT}` (SHA256 `{copyright_sha}`).")
    md.append("")
    md.append("## Licence: CC0-1.0")
    md.append("")
    md.append("The two data files carry no copyright notice of their own (their only header comment is the one "
              "shown above). CGAL's copyright file, in its section \"Copyright (from upstream file LICENSE)\", "
              "puts such files under CC0 1.0; verbatim:")
    md.append("")
    md.append("```")
    md.extend(licence)
    md.append("```")
    md.append("")
    heading, body = cc0_section(copyright_text)
    if heading:
        md.append("The same file also has a Debian-written section whose heading names CC0 but whose body is an "
                  "MIT-style permission notice (it grants at least the same rights; the upstream LICENSE "
                  "statement above is what assigns the licence); verbatim, its start:")
        md.append("")
        md.append("```")
        md.append(heading)
        md.extend(body)
        md.append("   ...")
        md.append("```")
        md.append("")
    md.append("## Extent, units, spacing")
    md.append("")
    md.append("Units are not documented (the coordinates look normalised: the figurine is about 1 unit long), "
              "so `Kind: object` (success = RRE < 5 deg) is the meaningful rule; RTE/RMSE are in these units.")
    md.append("")
    md.append("| cloud | points | min | max | extent | median NN spacing |")
    md.append("|---|---|---|---|---|---|")
    for k, name, n, sp in (("src", "source (hippo2)", len(src), s_src), ("tgt", "target (hippo1)", len(tgt), s_tgt)):
        lo, hi = ext[k]
        md.append(f"| {name} | {n} | {f3(lo)} | {f3(hi)} | {f3(hi - lo)} | {sp:.6f} |")
    md.append("")
    md.append(f"s = the larger median nearest-neighbour spacing = {s:.6f}.")
    md.append("")
    md.append("## How the GT was obtained")
    md.append("")
    md.append(f"Open3D {o3d.__version__}, single-threaded, seed {args.seed}, on the float32 points as written. "
              f"Voxel v = 2.5 s = {voxel:.6f}; downsampled to {len(src_down.points)} / {len(tgt_down.points)} "
              "points; normals hybrid radius 2v, max_nn 30.")
    md.append("")
    md.append("(a) FPFH (radius 5v, max_nn 100) on the downsampled clouds; "
              "`registration_ransac_based_on_feature_matching` with mutual filter, distance 1.5v, "
              "point-to-point, ransac_n 3, edge-length (0.9) and distance checkers, "
              f"RANSACConvergenceCriteria(100000, 0.999) -> fitness {ransac.fitness:.3f}; then point-to-plane "
              f"ICP on the full clouds at 2.5 s then 1.5 s -> fitness {icp_a.fitness:.3f}, inlier RMSE "
              f"{icp_a.inlier_rmse:.6f}. **gt.txt is this result**, rounded to 12 decimals and re-orthonormalised (so that "
              f"reruns write the same bytes). (RANSAC alone was off by {d_ransac[0]:.2f} deg.)")
    md.append("")
    md.append(f"(b) Without features: {args.starts} start rotations spread over SO(3) (super-Fibonacci spiral), "
              "source centroid moved onto the target centroid, point-to-plane ICP on the downsampled clouds at "
              "8v, 4v, 2v, v; the start with the best fitness at 1.5v (then RMSE) wins: fitness "
              f"{best_fit:.3f}, {len(near)} of {args.starts} starts ended within 2 deg of it, the best solution "
              f">= 5 deg away from it has fitness {runner_up:.3f}. It is then refined with the same full-cloud ICP.")
    md.append("")
    md.append("| comparison | rotation difference | translation difference | RMS point displacement |")
    md.append("|---|---|---|---|")
    for name, d in (("(a) final vs (b) before full-cloud ICP", d_coarse), ("(a) final vs (b) final", d_final)):
        md.append(f"| {name} | {small(d[0], ' deg')} | {small(d[1])} ({small(d[1] / s, ' s')}) | "
                  f"{small(d[2])} ({small(d[2] / s, ' s')}) |")
    md.append("")
    md.append("## Verification (scipy cKDTree)")
    md.append("")
    md.append(f"Share of source points whose nearest target point is within 2 s = {ov_radius:.6f}:")
    md.append("")
    md.append("| transform | overlap |")
    md.append("|---|---|")
    for k, v in ov.items():
        md.append(f"| {k} | {v:.3f} |")
    md.append("")
    source_md = "\n".join(md)

    readme = (
        "# Bundled demo pair\n\n"
        "Two partial range scans of a hippo figurine from CGAL's example data (Debian package "
        f"`libcgal-demo` {demo['version']}, `data/points_3/`): `src_xyz.ply` = hippo2 ({len(src)} points, the "
        f"source), `tgt_xyz.ply` = hippo1 ({len(tgt)} points, the target), about {gt_angle:.0f} deg apart; "
        "`gt.txt` maps the source onto the target. Object pair, units undocumented, CC0-1.0.\n\n"
        "Made by `scripts/demo_pair.py` (it downloads the packages, converts the clouds and derives and "
        "cross-checks the ground truth); provenance, licence and checks: `SOURCE.md`.\n"
    )

    os.makedirs(args.out, exist_ok=True)
    outputs = {
        "src_xyz.ply": plyio.xyz_ply_bytes(src),
        "tgt_xyz.ply": plyio.xyz_ply_bytes(tgt),
        "gt.txt": plyio.format_matrix(gt),
        "SOURCE.md": source_md,
        "README.md": readme,
    }
    for name, data in outputs.items():
        plyio.atomic_write(os.path.join(args.out, name), data)
        log(f"wrote {os.path.join(args.out, name)}")


if __name__ == "__main__":
    main()
