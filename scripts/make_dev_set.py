#!/usr/bin/env python3
"""A development set of low-overlap real pairs (issue 28 §5), written as pairs folders.

    python scripts/make_dev_set.py --shared ../shared --out dev-pairs [--seed 28] [--crops-only]

Two sources, neither of them one of the six test pairs in ../shared/data/pairs:

(a) Kitchen fragment pairs with the benchmark poses. The fragments of 7-scenes-redkitchen that
    ../shared carries (in the test pairs folders: bins 0, 5, 6, 21, 34) are paired as the
    3DLoMatch and 3DMatch benchmarks pair them (metadata/benchmarks/*/7-scenes-redkitchen/gt.log:
    "i j n" then the 4x4 mapping fragment j into fragment i's frame), leaving out the test
    pairings (the "fragments A (source) -> B (target)" line of each test pair's SOURCE.md). Their
    overlap comes from gt_overlap.log.

(b) Crops of the real scans in ../shared/data/train-scans at a chosen overlap: each scan is cut
    along its longest horizontal axis into two slabs that share a band, sized so that a share o of
    each crop's points (o drawn from --overlap, default 0.2-0.4) lies in the band. Each crop is
    then sampled on its own: a voxel grid at 1.5x the scan's spacing with its own random offset
    (centroids) and Gaussian noise of 0.15 voxels, so that no point of one crop is a point of the
    other. The source is moved by a random rotation (any angle) and a translation of up to half
    the scan's extent; gt.txt is the exact inverse. Kind: LiDAR sweeps are outdoor, the table-top
    frames object, the rest indoor (sgnet's success rules).

Every folder holds src_xyz.ply, tgt_xyz.ply (binary float32 xyz), gt.txt (maps SOURCE into TARGET)
and SOURCE.md with a `Kind:` line and where the pair comes from; the set's list with overlaps is
written to OUT/dev-set.json. Nothing here is tuned on; it is for measuring.
"""

import argparse
import json
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plyio  # noqa: E402

# (file stem, kind) of the train scans cropped; LiDAR sweeps are outdoor
CROP_SCANS = [
    ("ethasl_apartment_cloud_0", "indoor"),
    ("ethasl_apartment_cloud_1", "indoor"),
    ("scannet_scene0000_00", "indoor"),
    ("sunrgbd_000017", "indoor"),
    ("pcl_room_scan1", "indoor"),
    ("pcl_room_scan2", "indoor"),
    ("pcl_pairwise_capture0003", "indoor"),
    ("pcl_region_growing_rgb", "indoor"),
    ("pcl_mosd_test20", "object"),
    ("kitti00_000003", "outdoor"),
    ("nuscenes_n015_lidar_top", "outdoor"),
    ("opencalib_factory_1", "outdoor"),
    ("ethasl_lpm_cloud00002", "outdoor"),
]


def read_log(path):
    """{(i, j): 4x4} from a 3DMatch .log file."""
    with open(path) as f:
        rows = [r.split() for r in f if r.strip()]
    out = {}
    for k in range(0, len(rows) - 4, 5):
        i, j = int(rows[k][0]), int(rows[k][1])
        out[(i, j)] = np.array([[float(x) for x in r] for r in rows[k + 1:k + 5]])
    return out


def read_overlaps(path):
    out = {}
    if os.path.exists(path):
        with open(path) as f:
            for r in f:
                p = r.strip().split(",")
                if len(p) == 3:
                    out[(int(p[0]), int(p[1]))] = float(p[2])
    return out


def kitchen_fragments(pairs_root):
    """{bin: points} of the kitchen fragments in the test folders, and the test pairings."""
    frags, test = {}, set()
    for name in sorted(os.listdir(pairs_root)):
        d = os.path.join(pairs_root, name)
        try:
            text = open(os.path.join(d, "SOURCE.md"), encoding="utf-8").read()
        except OSError:
            continue
        m = re.search(r"7-scenes-redkitchen`?, fragments (\d+) \(source\) -> (\d+) \(target\)", text)
        if not m:
            continue
        s, t = int(m.group(1)), int(m.group(2))
        test.add(frozenset((s, t)))
        frags.setdefault(s, plyio.read_xyz(os.path.join(d, "src_xyz.ply")))
        frags.setdefault(t, plyio.read_xyz(os.path.join(d, "tgt_xyz.ply")))
    return frags, test


def write_pair(out, name, src, tgt, gt, note, meta, index):
    d = os.path.join(out, name)
    os.makedirs(d, exist_ok=True)
    plyio.write_xyz_ply(os.path.join(d, "src_xyz.ply"), src)
    plyio.write_xyz_ply(os.path.join(d, "tgt_xyz.ply"), tgt)
    plyio.atomic_write(os.path.join(d, "gt.txt"), plyio.format_matrix(gt))
    plyio.atomic_write(os.path.join(d, "SOURCE.md"), note + "\n")
    index.append(dict(name=name, **meta))
    print(f"{name}: {len(src)} / {len(tgt)} points, overlap {meta['overlap']:.2f}", file=sys.stderr)


def kitchen_pairs(shared, out, index):
    frags, test = kitchen_fragments(os.path.join(shared, "data/pairs"))
    root = os.path.join(shared, "data/3DMatch/metadata/benchmarks")
    seen = set()
    for bench in ("3DLoMatch", "3DMatch"):
        scene = os.path.join(root, bench, "7-scenes-redkitchen")
        overlaps = read_overlaps(os.path.join(scene, "gt_overlap.log"))
        for (i, j), T in sorted(read_log(os.path.join(scene, "gt.log")).items()):
            if i not in frags or j not in frags or frozenset((i, j)) in test or (i, j) in seen:
                continue
            seen.add((i, j))
            tag = "3dlm" if bench == "3DLoMatch" else "3dm"
            note = (f"Kind: indoor. 3DMatch test scene `7-scenes-redkitchen`, fragments {j} (source) -> {i} "
                    f"(target) with the {bench} benchmark pose (gt.log); dev set of issue 28, not a test pairing.")
            meta = {"source": f"{bench} kitchen {j}->{i}", "kind": "indoor", "overlap": overlaps.get((i, j), float("nan"))}
            write_pair(out, f"dev_{tag}_kitchen_{j}to{i}", frags[j], frags[i], T, note, meta, index)


def spacing(p, samples=3000):
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    q = p[rng.choice(len(p), min(samples, len(p)), replace=False)]
    d, _ = cKDTree(p).query(q, k=2)
    return float(np.median(d[:, 1]))


def resample(p, voxel, rng):
    """Voxel-grid centroids on a random grid offset, after Gaussian noise of 0.15 voxels."""
    off = rng.random(3) * voxel
    q = p + rng.normal(0.0, 0.15 * voxel, p.shape) + off
    keys = np.floor(q / voxel).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inv, q)
    return sums / counts[:, None] - off


def coarse_voxel(p, target=5000):
    """The voxel at which the cloud keeps about `target` points (sgnet's verification voxel)."""
    v = spacing(p)
    for _ in range(6):
        n = len(np.unique(np.floor(p / v).astype(np.int64), axis=0))
        if n <= target:
            break
        v *= max(np.sqrt(n / target), 1.01)
    return v


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def crop_pairs(shared, out, index, seed, lo, hi):
    for k, (stem, kind) in enumerate(CROP_SCANS):
        path = os.path.join(shared, "data/train-scans", stem + ".ply")
        if not os.path.exists(path):
            print(f"skipped {stem}: not in {os.path.dirname(path)}", file=sys.stderr)
            continue
        rng = np.random.default_rng([seed, k])
        p = plyio.read_xyz(path)
        p = p[np.isfinite(p).all(axis=1)]
        # the main axis of the plane of the two largest extents (z-up and y-up scans alike)
        c = p - p.mean(axis=0)
        axes = np.argsort(np.ptp(p, axis=0))[::-1][:2]
        cov = np.cov(c[:, axes].T)
        e = np.linalg.eigh(cov)[1][:, -1]
        u = c[:, axes] @ e
        o = lo + (hi - lo) * rng.random()
        # crops u <= q(0.5 + h) and u >= q(0.5 - h): a share 2h / (0.5 + h) = o of each in the
        # band, counted on a coarse voxel grid (surface area: a sensor's dense near field would
        # otherwise make the band far smaller than o of what a registration sees)
        g = np.unique(np.floor(c / coarse_voxel(c)).astype(np.int64), axis=0, return_index=True)[1]
        h = 0.5 * o / (2.0 - o)
        a, b = np.quantile(u[g], [0.5 + h, 0.5 - h])
        tgt_raw, src_raw = p[u <= a], p[u >= b]
        v = 1.5 * spacing(p)
        tgt = resample(tgt_raw, v, rng)
        src_world = resample(src_raw, v, rng)
        R = random_rotation(rng)
        t = (rng.random(3) - 0.5) * np.ptp(p, axis=0) * 0.5
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, t
        src = src_world @ R.T + t
        gt = np.linalg.inv(M)
        note = (f"Kind: {kind}. Two crops of the real scan ../shared/data/train-scans/{stem}.ply sharing "
                f"{100 * o:.0f}% of each crop's points, each resampled on its own voxel grid ({v:.4g}, random "
                f"offset, noise 0.15 voxels); source moved by a random rigid motion; dev set of issue 28 "
                f"(seed {seed}).")
        meta = {"source": f"crop of {stem}", "kind": kind, "overlap": o, "voxel": v}
        write_pair(out, f"dev_crop_{stem}", src, tgt, gt, note, meta, index)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shared", default="../shared")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=28)
    ap.add_argument("--overlap", default="0.2,0.4", help="the crops' overlap range (shares of each crop)")
    ap.add_argument("--crops-only", action="store_true")
    args = ap.parse_args()
    lo, hi = (float(x) for x in args.overlap.split(","))
    if not (0.0 < lo <= hi < 1.0):
        sys.exit(f"error: --overlap {args.overlap}: expected 0 < lo <= hi < 1")
    if not os.path.isdir(os.path.join(args.shared, "data")):
        sys.exit(f"error: {args.shared} has no data/ folder (the shared checkout)")
    os.makedirs(args.out, exist_ok=True)
    index = []
    if not args.crops_only:
        kitchen_pairs(args.shared, args.out, index)
    crop_pairs(args.shared, args.out, index, args.seed, lo, hi)
    plyio.atomic_write(os.path.join(args.out, "dev-set.json"), json.dumps(index, indent=1) + "\n")
    print(f"{len(index)} pairs under {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
