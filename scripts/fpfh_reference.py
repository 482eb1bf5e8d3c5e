#!/usr/bin/env python3
"""Open3D FPFH reference values for the Rust FPFH parity test.

    python scripts/fpfh_reference.py [--cloud assets/demo/tgt_xyz.ply]
                                     [--out crates/geom/tests/data/fpfh_open3d.json] [--count 300]

Reads the demo target cloud (float32 x y z, converted to float64 for Open3D, no downsampling),
takes the median nearest-neighbour spacing s, and computes with Open3D:
  normals: estimate_normals(KDTreeSearchParamHybrid(radius = 3 s, max_nn = 30)), then
           orient_normals_towards_camera_location(camera), camera = centroid + (0, 0, 10 * diagonal)
           (the CGAL hippo1 scan faces +z: every normal of the original file has nz > 0);
  FPFH:    compute_fpfh_feature(pcd, KDTreeSearchParamHybrid(radius = 6 s, max_nn = 100)).
It writes the parameters (float64, exact) and, for every k-th point (k = N // count), its index,
oriented normal and 33 FPFH values, all floats as Python repr (shortest round-trip form).

Open3D's FPFH as I understand it from its documentation (the registration tutorial and the
`compute_fpfh_feature` reference point to Rusu, Blodow & Beetz, "Fast Point Feature Histograms
(FPFH) for 3D registration", ICRA 2009), with the details the documentation leaves open pinned
down by this script's own independent numpy re-implementation (`check_formula` below, run on
every written point: it must agree to 1e-9; it agreed to ~2e-13 with Open3D 0.20.0). This is a
description, not Open3D's code:
  * Neighbours N(p): the hybrid search, i.e. at most max_nn nearest points within the radius
    (here the cap never binds); p itself, at distance 0, forms no pair.
  * Pair (p_i, n_i), (p_j, n_j), d = p_j - p_i, |d| > 0: the pair's source s is the point whose
    normal makes the smaller angle with the joining line: keep i as source unless
    acos(|n_i . d/|d||) > acos(|n_j . d/|d||), else swap the roles (and d becomes -d).
    Frame: u = n_s, v = normalise(d x u) (note: d x u, not u x d), w = u x v. Features:
        theta = atan2(w . n_t, u . n_t),   alpha = v . n_t,   phi = u . d / |d|.
  * Bins: 11 per feature, bin = floor(11 (x - lo) / (hi - lo)) clamped to 0..10, with
    theta in [-pi, pi], alpha and phi in [-1, 1]. The 33 values are the theta block, the alpha
    block, the phi block, in that order.
  * SPFH(p): every pair (p, q), q in N(p), adds 100 / (number of pairs) to its three bins, so each
    block sums to 100 (all zeros when p has no neighbour).
  * FPFH(p) = SPFH(p) + sum_q w_q SPFH(q) / sum_q w_q with w_q = 1 / |p - q|^2 (the inverse
    SQUARED distance; the paper writes 1/k * sum SPFH/w_k with w_k a distance). So each block of a
    point with neighbours sums to 200 (printed below as the block sums), and there is no final
    renormalisation.
  * Not exercised by this cloud: a pair whose d is parallel to n_s (v undefined) -- the check
    skips such pairs; Open3D may treat them differently.

Needs numpy and open3d. Deterministic (no randomness involved).
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plyio  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLOUD_REL = "assets/demo/tgt_xyz.ply"


def check_formula(pts, normals, fpfh, idx, radius):
    """Max |difference| between Open3D's FPFH and the formula in this file's docstring, at idx."""
    from scipy.spatial import cKDTree

    nbrs = cKDTree(pts).query_ball_point(pts, radius)
    ranges = ((-np.pi, np.pi), (-1.0, 1.0), (-1.0, 1.0))
    spfh_cache = {}

    def pair(i, j):
        d = pts[j] - pts[i]
        dist = np.linalg.norm(d)
        if dist == 0:
            return None
        s_, t_ = i, j
        if np.arccos(min(1.0, abs(normals[i] @ d) / dist)) > np.arccos(min(1.0, abs(normals[j] @ d) / dist)):
            s_, t_, d = j, i, -d
        u, nt = normals[s_], normals[t_]
        v = np.cross(d, u)
        nv = np.linalg.norm(v)
        if nv == 0:
            return None
        v /= nv
        w = np.cross(u, v)
        return np.arctan2(w @ nt, u @ nt), v @ nt, (u @ d) / dist

    def spfh(i):
        if i not in spfh_cache:
            h = np.zeros((3, 11))
            count = 0
            for j in nbrs[i]:
                f = pair(i, j) if j != i else None
                if f is None:
                    continue
                for k, (x, (lo, hi)) in enumerate(zip(f, ranges)):
                    h[k, min(10, max(0, int(np.floor(11 * (x - lo) / (hi - lo)))))] += 1
                count += 1
            spfh_cache[i] = h * (100.0 / count) if count else h
        return spfh_cache[i]

    worst = 0.0
    for i in idx:
        acc, wsum = np.zeros((3, 11)), 0.0
        for j in nbrs[i]:
            if j == i:
                continue
            wq = 1.0 / float(np.sum((pts[j] - pts[i]) ** 2))
            acc += wq * spfh(j)
            wsum += wq
        mine = spfh(i) + (acc / wsum if wsum > 0 else 0.0)
        worst = max(worst, float(np.abs(mine.reshape(33) - fpfh[i]).max()))
    return worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cloud", default=os.path.join(REPO, CLOUD_REL))
    ap.add_argument("--out", default=os.path.join(REPO, "crates", "geom", "tests", "data", "fpfh_open3d.json"))
    ap.add_argument("--count", type=int, default=300, help="about this many points are written")
    args = ap.parse_args()

    import open3d as o3d

    pts32 = plyio.read_xyz(args.cloud).astype(np.float32)
    pts = pts32.astype(np.float64)
    n = len(pts)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(pts)

    nn = np.asarray(pcd.compute_nearest_neighbor_distance())
    s = float(np.median(nn))
    normal_radius, normal_max_nn = 3.0 * s, 30
    fpfh_radius, fpfh_max_nn = 6.0 * s, 100
    lo, hi = pts.min(0), pts.max(0)
    diagonal = float(np.linalg.norm(hi - lo))
    centroid = pts.mean(0)
    camera = [float(x) for x in centroid + np.array([0.0, 0.0, 10.0 * diagonal])]

    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=normal_max_nn))
    pcd.orient_normals_towards_camera_location(camera)
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=fpfh_radius, max_nn=fpfh_max_nn))
    fpfh = np.asarray(feat.data).T  # (N, 33)
    normals = np.asarray(pcd.normals)

    step = max(1, n // args.count)
    idx = list(range(0, n, step))

    tree = o3d.geometry.KDTreeFlann(pcd)

    def counts(radius, max_nn, which):
        return np.array([tree.search_hybrid_vector_3d(pcd.points[i], radius, max_nn)[0] for i in which])

    nc_normal = counts(normal_radius, normal_max_nn, range(n))
    nc_fpfh = counts(fpfh_radius, fpfh_max_nn, range(n))
    blocks = fpfh.reshape(n, 3, 11).sum(axis=2)
    print(f"open3d {o3d.__version__}; {args.cloud}: {n} points, median NN spacing s = {s!r}")
    print(f"normals: radius {normal_radius!r} (3 s), max_nn {normal_max_nn}; camera {camera}")
    print(f"fpfh:    radius {fpfh_radius!r} (6 s), max_nn {fpfh_max_nn}")
    for name, c, cap in (("normal", nc_normal, normal_max_nn), ("fpfh", nc_fpfh, fpfh_max_nn)):
        print(f"{name} neighbours (incl. the point): min {c.min()}, median {int(np.median(c))}, max {c.max()}, "
              f"at max_nn {np.mean(c == cap):.1%}")
    print(f"normals facing the camera: {np.mean(((np.array(camera) - pts) * normals).sum(1) > 0):.1%}")
    print(f"fpfh 11-bin block sums: min {blocks.min():.6g}, max {blocks.max():.6g}; "
          f"zero bins {np.mean(fpfh == 0):.1%}; all-zero features {np.sum(~fpfh.any(axis=1))}")

    doc_head = {
        "open3d_version": o3d.__version__,
        "cloud": CLOUD_REL,
        "num_points": n,
        "spacing": s,
        "normal_radius": normal_radius,
        "normal_max_nn": normal_max_nn,
        "camera": camera,
        "fpfh_radius": fpfh_radius,
        "fpfh_max_nn": fpfh_max_nn,
    }
    # One point a line keeps the file small and diffable; every float as repr (round-trips exactly).
    lines = []
    for i in idx:
        nrm = ",".join(repr(float(x)) for x in normals[i])
        f = ",".join(repr(float(x)) for x in fpfh[i])
        lines.append(f'{{"index":{i},"normal":[{nrm}],"fpfh":[{f}]}}')
    head = json.dumps(doc_head, indent=1)[:-2]  # drop the closing "\n}"
    text = head + ',\n "points": [\n' + ",\n".join(lines) + "\n ]\n}\n"
    parsed = json.loads(text)  # self-check: valid JSON, values round-trip
    assert len(parsed["points"]) == len(idx)
    assert all(np.array_equal(np.array(p["fpfh"]), fpfh[p["index"]]) for p in parsed["points"])
    err = check_formula(pts, normals, fpfh, idx, fpfh_radius)
    print(f"own re-implementation of the formula above vs Open3D, on the {len(idx)} points: max |diff| {err:.3g}")
    if not err < 1e-9:
        sys.exit("error: the documented formula does not reproduce Open3D's FPFH; fix the comment first")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    plyio.atomic_write(args.out, text)
    print(f"wrote {args.out}: {len(idx)} points (every {step}th), {len(text.encode()) / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
