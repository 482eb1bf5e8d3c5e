#!/usr/bin/env python3
"""Side-by-side registration comparison: Open3D FPFH + RANSAC + ICP against `sgnet eval`.

    python scripts/compare_open3d.py --pairs DIR... [--sgnet target/release/sgnet]
        [--rotate 0,90,180] [--seed 7] [--methods fpfh,auto] [--json out.json]
        [--threads N] [--sgnet-args "--weights W.bpk"] [--no-open3d] [--keep DIR]
        [--open3d-icp full|down]

Pairs folders are the folders holding a gt.txt at or below each --pairs root (as `sgnet eval`):
gt.txt (4x4, maps SOURCE points into the TARGET frame), src_xyz.ply / tgt_xyz.ply (or src.npy /
ref.npy, preferred when present, as sgnet's loader does) and SOURCE.md with a `Kind:` line.

For every angle of --rotate the script writes rotated copies of every pairs folder into a
temporary folder: the source is rotated by that angle about a random axis through its centroid
(A = the rotation; the axis is drawn per pair from numpy's default_rng([seed, pair index]), so the
same axis at every angle), gt.txt becomes gt . A^-1 (it still maps the moved source onto the
target), SOURCE.md is copied (the Kind line stays), and both clouds are written as binary float32
xyz PLY. Angle 0 copies the pair unchanged (but converted). Both sides then run on these copies.

(a) Open3D, per pair, timed with time.perf_counter over the whole pipeline (both clouds'
    downsampling, normals and FPFH, RANSAC, ICP; file reading excluded):
      voxel v: indoor 0.05, outdoor 0.3 (the pairs' units are metres); object: 2 s when the larger
      bounding-box diagonal is under 0.05 (surely not metres), else max(0.005, 2 s), where s is the
      larger median nearest-neighbour spacing of the two clouds: Open3D's usual 5 mm for dense
      metre-scale object scans, twice the spacing for sparse or non-metre ones.
      voxel_down_sample(v); estimate_normals(KDTreeSearchParamHybrid(2 v, 30));
      compute_fpfh_feature(KDTreeSearchParamHybrid(5 v, 100));
      registration_ransac_based_on_feature_matching(mutual_filter=True, distance 1.5 v,
          point-to-point, ransac_n 3, checkers edge length 0.9 and distance 1.5 v,
          RANSACConvergenceCriteria(100000, 0.999)); Open3D's global seed is set to --seed before
          each pair;
      point-to-plane ICP at 0.4 v from the RANSAC pose on the full-resolution clouds (target
          normals over 2 v, 30; --open3d-icp down: on the downsampled clouds instead)
          (ICPConvergenceCriteria(1e-6, 1e-6, 30), Open3D's defaults).
(b) `SGNET eval --json --pairs <the copies> --method <m>[,<m>...] [--sgnet-args]` once per angle
    (when that fails and several methods were asked, once per method). Output read:
    {"methods": [{"method", "summary", "pairs": [{"name", "kind", "success", "rre_deg", "rte_m",
    "rmse_m", "time_s", ...}]}]}, or the older {"summary", "pairs": [...]} (one method, named by
    the flag). `--methods none` runs without a --method flag (binaries that predate it).

Precision: each table's summary row and the overall summary give, per method, the median RRE (deg)
and RTE (m) over its successes; per kind, the same over the pairs where both it and Open3D succeed
(so the two medians compare the same pairs).

Success, as sgnet's evaluator: indoor RMSE < 0.2 m (RMS distance between the source points mapped
by the estimate and by the ground truth), outdoor RRE < 5 deg and RTE < 2 m, object RRE < 5 deg.
Open3D's thread count: --threads N sets OMP_NUM_THREADS before Open3D is loaded (default: as the
environment says); it is recorded in the JSON.
"""

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plyio  # noqa: E402

RANSAC_MAX_ITER, RANSAC_CONFIDENCE = 100000, 0.999
INDOOR_VOXEL, OUTDOOR_VOXEL, OBJECT_VOXEL = 0.05, 0.3, 0.005


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ---------------------------------------------------------------- pairs folders

def pair_dirs(roots):
    out = []
    for root in roots:
        stack = [root]
        while stack:
            d = stack.pop()
            if os.path.isfile(os.path.join(d, "gt.txt")):
                out.append(os.path.normpath(d))
            elif os.path.isdir(d):
                stack.extend(os.path.join(d, e) for e in os.listdir(d) if os.path.isdir(os.path.join(d, e)))
    return sorted(set(out))


def kind_of(d):
    try:
        with open(os.path.join(d, "SOURCE.md"), encoding="utf-8", errors="replace") as f:
            text = f.read().lower()
    except OSError:
        text = ""
    if "kind: outdoor" in text:
        return "outdoor"
    if "kind: object" in text:
        return "object"
    return "indoor"


def load_cloud(d, names):
    for n in names:
        p = os.path.join(d, n)
        if os.path.exists(p):
            if n.endswith(".npy"):
                a = np.load(p)
                return np.asarray(a, dtype=np.float64).reshape(-1, a.shape[-1])[:, :3]
            return plyio.read_xyz(p)
    raise FileNotFoundError(f"{d}: none of {names}")


def load_pair(d):
    tgt = load_cloud(d, ["ref.npy", "tgt_xyz.ply"])
    src = load_cloud(d, ["src.npy", "src_xyz.ply"])
    return src, tgt, plyio.read_matrix(os.path.join(d, "gt.txt"))


def axis_angle(axis, deg):
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(deg)
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def random_axis(seed, index):
    rng = np.random.default_rng([seed, index])
    z = 2.0 * rng.random() - 1.0
    phi = 2.0 * np.pi * rng.random()
    r = np.sqrt(max(0.0, 1.0 - z * z))
    return np.array([r * np.cos(phi), r * np.sin(phi), z])


def transform(T, p):
    return p @ T[:3, :3].T + T[:3, 3]


def make_rotated(pairs, angle, seed, dest):
    """Rotated copies of every pair under dest; returns [(name, folder, info)]."""
    out = []
    for i, d in enumerate(pairs):
        src, tgt, gt = load_pair(d)
        axis = random_axis(seed, i)
        A = np.eye(4)
        if angle != 0:
            R = axis_angle(axis, angle)
            c = src.mean(axis=0)
            A[:3, :3] = R
            A[:3, 3] = c - R @ c
        name = os.path.basename(d)
        nd = os.path.join(dest, name)
        os.makedirs(nd)
        plyio.write_xyz_ply(os.path.join(nd, "src_xyz.ply"), transform(A, src))
        plyio.write_xyz_ply(os.path.join(nd, "tgt_xyz.ply"), tgt)
        with open(os.path.join(nd, "gt.txt"), "w") as f:
            f.write(plyio.format_matrix(gt @ np.linalg.inv(A)))
        if os.path.exists(os.path.join(d, "SOURCE.md")):
            shutil.copyfile(os.path.join(d, "SOURCE.md"), os.path.join(nd, "SOURCE.md"))
        out.append((name, nd, {"axis": axis.tolist()}))
    return out


# ---------------------------------------------------------------- metrics

def rot_angle_deg(R):
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(np.linalg.norm(v) / 2.0, (np.trace(R) - 1.0) / 2.0)))


def score(kind, est, gt, src):
    rre = rot_angle_deg(est[:3, :3].T @ gt[:3, :3])
    rte = float(np.linalg.norm(gt[:3, 3] - est[:3, 3]))
    rmse = float(np.sqrt(np.mean(np.sum((transform(est, src) - transform(gt, src)) ** 2, axis=1))))
    if kind == "indoor":
        ok = rmse < 0.2
    elif kind == "outdoor":
        ok = rre < 5.0 and rte < 2.0
    else:
        ok = rre < 5.0
    return {"success": bool(ok), "rre_deg": rre, "rte_m": rte, "rmse_m": rmse}


def median_spacing(p):
    from scipy.spatial import cKDTree

    d, _ = cKDTree(p).query(p, k=2)
    return float(np.median(d[:, 1]))


def voxel_for(kind, src, tgt):
    if kind == "indoor":
        return INDOOR_VOXEL, "indoor 0.05"
    if kind == "outdoor":
        return OUTDOOR_VOXEL, "outdoor 0.3"
    s = max(median_spacing(src), median_spacing(tgt))
    diag = max(float(np.linalg.norm(np.ptp(p, axis=0))) for p in (src, tgt))
    if diag < 0.05:
        return 2 * s, f"object 2 s (s {s:.3g}, diagonal {diag:.3g})"
    v = max(OBJECT_VOXEL, 2 * s)
    return v, f"object max(0.005, 2 s) (s {s:.3g}, diagonal {diag:.3g})"


# ---------------------------------------------------------------- (a) Open3D

def run_open3d(o3d, folder, kind, seed, icp_on="full"):
    reg = o3d.pipelines.registration
    src, tgt, gt = load_pair(folder)
    v, why = voxel_for(kind, src, tgt)

    def pcd(p):
        c = o3d.geometry.PointCloud()
        c.points = o3d.utility.Vector3dVector(p)
        return c

    s_pcd, t_pcd = pcd(src), pcd(tgt)
    o3d.utility.random.seed(seed)
    t0 = time.perf_counter()
    downs, feats = [], []
    for c in (s_pcd, t_pcd):
        d = c.voxel_down_sample(v)
        d.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
        feats.append(reg.compute_fpfh_feature(d, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100)))
        downs.append(d)
    t1 = time.perf_counter()
    dist = 1.5 * v
    ransac = reg.registration_ransac_based_on_feature_matching(
        downs[0], downs[1], feats[0], feats[1], True, dist,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(RANSAC_MAX_ITER, RANSAC_CONFIDENCE))
    t2 = time.perf_counter()
    if icp_on == "full":
        # the full-resolution clouds, target normals over the same 2 v (30 neighbours)
        t_pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
        icp_clouds = (s_pcd, t_pcd)
    else:
        icp_clouds = (downs[0], downs[1])
    icp = reg.registration_icp(icp_clouds[0], icp_clouds[1], 0.4 * v, ransac.transformation,
                               reg.TransformationEstimationPointToPlane(), reg.ICPConvergenceCriteria())
    t3 = time.perf_counter()
    est = np.asarray(icp.transformation)
    r = score(kind, est, gt, src)
    r.update({
        "time_s": t3 - t0, "time_features_s": t1 - t0, "time_ransac_s": t2 - t1, "time_icp_s": t3 - t2,
        "voxel": v, "voxel_rule": why, "points_down": [len(d.points) for d in downs],
        "ransac_fitness": ransac.fitness, "icp_fitness": icp.fitness,
        "ransac_rre_deg": rot_angle_deg(np.asarray(ransac.transformation)[:3, :3].T @ gt[:3, :3]),
        "transform": est.tolist(),
    })
    return r


# ---------------------------------------------------------------- (b) sgnet

def parse_sgnet(stdout, label):
    """{method: {name: row}} from sgnet's JSON (new "methods" form or old single "pairs" form)."""
    i = stdout.find("{")
    if i < 0:
        raise ValueError("no JSON object in sgnet's output")
    doc, _ = json.JSONDecoder().raw_decode(stdout[i:])
    out = {}
    if isinstance(doc.get("methods"), list):
        for m in doc["methods"]:
            out[str(m.get("method", label))] = {p.get("name"): p for p in m.get("pairs", [])}
    elif isinstance(doc.get("pairs"), list):
        out[label] = {p.get("name"): p for p in doc["pairs"]}
    else:
        raise ValueError(f"sgnet JSON has neither 'methods' nor 'pairs' (keys: {sorted(doc)})")
    return out


def run_sgnet(exe, folders, methods, extra):
    def call(ms):
        cmd = [exe, "eval", "--json"]
        if ms != ["none"]:
            cmd += ["--method", ",".join(ms)]
        cmd += list(extra) + ["--pairs"] + folders
        log("  $ " + " ".join(shlex.quote(c) for c in cmd[:8]) + (" ..." if len(cmd) > 8 else ""))
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            hint = ""
            if "--method" in p.stderr and "unexpected argument" in p.stderr:
                hint = " (this binary has no --method flag: use --methods none)"
            raise RuntimeError(f"sgnet exited {p.returncode}{hint}: {p.stderr.strip()[-800:]}")
        label = "sgnet" if ms == ["none"] else ",".join(ms)
        return parse_sgnet(p.stdout, label), wall

    try:
        return call(methods)
    except (RuntimeError, ValueError) as e:
        if len(methods) < 2:
            raise
        log(f"  one call with all methods failed ({str(e)[:200]}); calling once per method")
    out, wall = {}, 0.0
    for m in methods:
        r, w = call([m])
        out.update(r)
        wall += w
    return out, wall


def num(x):
    return float(x) if isinstance(x, (int, float)) and x is not None else float("nan")


def median(rows, key):
    """Median of `key` over the successful rows (NaN when none succeeded)."""
    v = [num(x.get(key)) for x in rows if x is not None and x.get("success")]
    return float(np.median(v)) if v else float("nan")


def precision(all_rows, kinds):
    """Per kind: successes, median RRE/RTE of the successes, and the same where Open3D succeeded too."""
    out = {}
    for k in kinds:
        rs = [(x, o) for kk, x, o in all_rows if kk == k]
        pairs_both = [(x, o) for x, o in rs if x.get("success") and o is not None and o.get("success")]
        both, peer = [x for x, _ in pairs_both], [o for _, o in pairs_both]
        out[k] = {"successes": sum(1 for x, _ in rs if x.get("success")), "total": len(rs),
                  "median_rre_deg": median([x for x, _ in rs], "rre_deg"),
                  "median_rte_m": median([x for x, _ in rs], "rte_m"),
                  "both_succeed": len(both),
                  "median_rre_deg_both": median(both, "rre_deg"), "median_rte_m_both": median(both, "rte_m"),
                  "open3d_median_rre_deg_both": median(peer, "rre_deg"),
                  "open3d_median_rte_m_both": median(peer, "rte_m")}
    return out


# ---------------------------------------------------------------- report

def fmt_cell(r):
    if r is None:
        return f"{'-':<2}{'-':>7} {'-':>7}"
    mark = "✓" if r.get("success") else "·"
    return f"{mark:<2}{num(r.get('rre_deg')):7.2f} {num(r.get('time_s')):7.2f}"


def print_table(angle, rows, methods):
    cols = (["open3d"] if any("open3d" in r for r in rows) else []) + methods
    w = max([len(r["name"]) for r in rows] + [12])
    print(f"\n== rotation {angle:g} deg")
    print(f"{'pair':<{w}} {'kind':<7} | " + " | ".join(f"{c[:17]:<17}" for c in cols))
    print(f"{'':<{w}} {'':<7} | " + " | ".join(f"{'ok':<2}{'RRE°':>7} {'time s':>7}" for _ in cols))
    for r in rows:
        cells = [fmt_cell(r.get("open3d") if c == "open3d" else r["sgnet"].get(c)) for c in cols]
        print(f"{r['name']:<{w}} {r['kind']:<7} | " + " | ".join(cells))
    summ = []
    for c in cols:
        rs = [r.get("open3d") if c == "open3d" else r["sgnet"].get(c) for r in rows]
        rs = [x for x in rs if x is not None]
        if not rs:
            summ.append(f"{'-':<17}")
            continue
        ok = sum(1 for x in rs if x.get("success"))
        t = np.mean([num(x.get("time_s")) for x in rs])
        summ.append(f"{f'{ok}/{len(rs)}':<2}{median(rs, 'rre_deg'):7.2f} {t:7.2f}")
    print(f"{'summary (ok, median RRE° of the successes, mean s)':<{w + 8}} | " + " | ".join(summ))


def summarize(results, methods):
    """Per method: successes and mean time, per angle and overall; per kind mean time."""
    out = {}
    for c in ["open3d"] + methods:
        per_angle, all_rows = {}, []
        for angle, rows in results.items():
            rs = [(r["kind"], r.get("open3d") if c == "open3d" else r["sgnet"].get(c), r.get("open3d")) for r in rows]
            rs = [(k, x, o) for k, x, o in rs if x is not None]
            if rs:
                per_angle[f"{angle:g}"] = {"successes": sum(1 for _, x, _ in rs if x.get("success")), "total": len(rs),
                                         "mean_time_s": float(np.mean([num(x.get("time_s")) for _, x, _ in rs])),
                                         "median_rre_deg": median([x for _, x, _ in rs], "rre_deg")}
            all_rows += rs
        if not all_rows:
            continue
        kinds = sorted({k for k, _, _ in all_rows})
        out[c] = {
            "per_angle": per_angle,
            "successes": sum(1 for _, x, _ in all_rows if x.get("success")),
            "total": len(all_rows),
            "mean_time_s": float(np.mean([num(x.get("time_s")) for _, x, _ in all_rows])),
            "median_rre_deg": median([x for _, x, _ in all_rows], "rre_deg"),
            "median_rte_m": median([x for _, x, _ in all_rows], "rte_m"),
            "mean_time_s_per_kind": {k: float(np.mean([num(x.get("time_s")) for kk, x, _ in all_rows if kk == k]))
                                     for k in kinds},
            "per_kind": precision(all_rows, kinds),
        }
    if "open3d" in out:
        base = out["open3d"]["mean_time_s"]
        for c in methods:
            if c in out and base > 0:
                out[c]["time_ratio_vs_open3d"] = out[c]["mean_time_s"] / base
    return out


def clean(x):
    """JSON-safe copy: NaN/inf become null, numpy scalars plain numbers."""
    if isinstance(x, dict):
        return {k: clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", nargs="+", required=True)
    ap.add_argument("--sgnet", help="the sgnet binary (omit, or a missing file, to run Open3D only)")
    ap.add_argument("--rotate", default="0", help="comma-separated angles in degrees (default 0)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--methods", default="fpfh,auto", help="sgnet --method values, comma-separated; 'none': no flag")
    ap.add_argument("--sgnet-args", default="", help="extra arguments for `sgnet eval`, one shell-quoted string")
    ap.add_argument("--json", help="write all numbers here")
    ap.add_argument("--threads", type=int, help="Open3D threads (OMP_NUM_THREADS); default: the environment's")
    ap.add_argument("--no-open3d", action="store_true", help="run only the sgnet side")
    ap.add_argument("--open3d-icp", choices=["full", "down"], default="full",
                    help="Open3D's ICP on the full-resolution (default) or the downsampled clouds")
    ap.add_argument("--keep", help="keep the rotated pairs folders under this folder (must not exist)")
    args = ap.parse_args()

    angles = [float(a) for a in args.rotate.split(",") if a.strip()]
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    pairs = pair_dirs(args.pairs)
    if not pairs:
        sys.exit("error: no pairs folders (with gt.txt) under " + " ".join(args.pairs))
    if len({os.path.basename(p) for p in pairs}) != len(pairs):
        sys.exit("error: two pairs folders share a name; sgnet's output could not be matched")
    sgnet = args.sgnet if args.sgnet and os.path.isfile(args.sgnet) else None
    if args.sgnet and not sgnet:
        log(f"note: {args.sgnet} does not exist; running the Open3D side only")
    if args.threads:
        os.environ["OMP_NUM_THREADS"] = str(args.threads)
    o3d = None
    if not args.no_open3d:
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        log(f"open3d {o3d.__version__}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '(unset)')}")
    labels = (["sgnet"] if methods == ["none"] else methods) if sgnet else []

    if args.keep:
        os.makedirs(args.keep)
        work = args.keep
    else:
        work = tempfile.mkdtemp(prefix="compare_open3d-")
    results, sgnet_wall = {}, {}
    try:
        for ai, angle in enumerate(angles):
            dest = os.path.join(work, f"rot{ai}_{angle:g}")
            os.makedirs(dest)
            copies = make_rotated(pairs, angle, args.seed, dest)
            rows = []
            for name, folder, info in copies:
                row = {"name": name, "kind": kind_of(folder), "axis": info["axis"], "sgnet": {}}
                if o3d is not None:
                    row["open3d"] = run_open3d(o3d, folder, row["kind"], args.seed, args.open3d_icp)
                    r = row["open3d"]
                    log(f"  {angle:g} deg {name}: open3d {'ok' if r['success'] else 'FAIL'} RRE {r['rre_deg']:.2f} "
                        f"time {r['time_s']:.2f} s (voxel {r['voxel']:.4g}, {r['points_down']} pts)")
                rows.append(row)
            if sgnet:
                try:
                    got, wall = run_sgnet(sgnet, [f for _, f, _ in copies], methods, shlex.split(args.sgnet_args))
                    sgnet_wall[f"{angle:g}"] = wall
                    for m, by_name in got.items():
                        if m not in labels:
                            labels.append(m)
                        for row in rows:
                            if row["name"] in by_name:
                                row["sgnet"][m] = by_name[row["name"]]
                except (RuntimeError, ValueError, OSError) as e:
                    log(f"  sgnet failed at {angle:g} deg: {e}")
            results[angle] = rows
            print_table(angle, rows, labels)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)

    summary = summarize(results, labels)
    print("\n== overall")
    for c, sm in summary.items():
        per = ", ".join(f"{a}°: {v['successes']}/{v['total']}" for a, v in sm["per_angle"].items())
        kinds = ", ".join(f"{k} {t:.2f} s" for k, t in sm["mean_time_s_per_kind"].items())
        ratio = f"; time ratio vs open3d {sm['time_ratio_vs_open3d']:.2f}x" if "time_ratio_vs_open3d" in sm else ""
        print(f"{c:<10} {sm['successes']}/{sm['total']} ({per}); mean time {sm['mean_time_s']:.2f} s "
              f"(per kind: {kinds}){ratio}; median RRE {sm['median_rre_deg']:.3f}° RTE {sm['median_rte_m']:.4f} m")
    print("\n== precision per kind (median RRE° / RTE m over the successes)")
    for c, sm in summary.items():
        for k, p in sm["per_kind"].items():
            both = "" if c == "open3d" else (
                f"; where both succeed ({p['both_succeed']}): {p['median_rre_deg_both']:.3f}° / "
                f"{p['median_rte_m_both']:.4f} m against open3d {p['open3d_median_rre_deg_both']:.3f}° / "
                f"{p['open3d_median_rte_m_both']:.4f} m")
            print(f"{c:<10} {k:<8} {p['successes']}/{p['total']}  {p['median_rre_deg']:.3f}° / "
                  f"{p['median_rte_m']:.4f} m{both}")
    if args.json:
        doc = {
            "open3d_version": o3d.__version__ if o3d is not None else None,
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            "seed": args.seed,
            "angles_deg": angles,
            "pairs": [os.path.abspath(p) for p in pairs],
            "sgnet": os.path.abspath(sgnet) if sgnet else None,
            "methods": labels,
            "open3d_params": {
                "voxel": {"indoor": INDOOR_VOXEL, "outdoor": OUTDOOR_VOXEL,
                          "object": "2 s if diagonal < 0.05 else max(0.005, 2 s)"},
                "normals": "hybrid(2 v, 30)", "fpfh": "hybrid(5 v, 100)",
                "ransac": {"mutual_filter": True, "distance": "1.5 v", "ransac_n": 3,
                           "checkers": ["edge_length 0.9", "distance 1.5 v"],
                           "max_iteration": RANSAC_MAX_ITER, "confidence": RANSAC_CONFIDENCE},
                "icp": f"point-to-plane, 0.4 v, {args.open3d_icp} clouds, ICPConvergenceCriteria()",
            },
            "sgnet_wall_s": sgnet_wall,
            "results": {f"{a:g}": rows for a, rows in results.items()},
            "summary": summary,
        }
        plyio.atomic_write(args.json, json.dumps(clean(doc), indent=1, allow_nan=False) + "\n")
        log(f"wrote {args.json}")


if __name__ == "__main__":
    main()
