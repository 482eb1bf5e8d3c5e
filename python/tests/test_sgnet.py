"""The Python package end to end: numpy in, poses out, bad input as Python exceptions.

Reads the shared reference data (../shared, or $SGNET_SHARED); skips without it unless
SGNET_REQUIRE_SHARED=1 (CI).
"""

import json
import os
import pathlib

import numpy as np
import pytest

import sgnet

ROOT = pathlib.Path(__file__).resolve().parents[2]
SHARED = pathlib.Path(os.environ.get("SGNET_SHARED", ROOT.parent / "shared"))


def shared() -> pathlib.Path:
    if not (SHARED / "ref").is_dir():
        if os.environ.get("SGNET_REQUIRE_SHARED") == "1":
            pytest.fail(f"SGNET_REQUIRE_SHARED=1 but the shared folder is missing at {SHARED}")
        pytest.skip(f"shared test data not found at {SHARED} (set SGNET_SHARED)")
    return SHARED


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    r = a[:3, :3].T @ b[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def test_small_reference_checkpoint_reproduces_the_reference_pose():
    s = shared()
    pair = s / "data/pairs/3dm_kitchen_6to0_geotr"
    src = np.load(pair / "src.npy")
    tgt = np.load(pair / "ref.npy")
    reg = sgnet.Registrar(weights=s / "ref/small/small_model.pth.tar", method="sgnet")
    assert reg.config == "small", "the configuration comes from the checkpoint's parameters"
    res = reg.register(src, tgt)
    want = np.load(s / "ref/small/estimated_transform.npy")
    t = res.transform
    assert t.shape == (4, 4) and t.dtype == np.float64
    assert rotation_angle_deg(t, want) < 0.02
    assert np.linalg.norm(t[:3, 3] - want[:3, 3]) < 1e-3
    # random-init reference weights: few correspondences agree, and the status says so
    assert res.status == "failed" and "confidence" in res.failure_reason
    src_c, tgt_c = res.correspondences
    assert src_c.shape == tgt_c.shape and src_c.shape[1] == 3 and src_c.shape[0] > 1000
    assert set(res.timings) >= {"preprocess", "backbone", "lgr", "total"}
    # float32 input and any __array__ object give the same pose
    class Cloud:
        def __init__(self, a):
            self.a = a

        def __array__(self, dtype=None, copy=None):
            return self.a

    res32 = reg.register(Cloud(src.astype(np.float32)), tgt.astype(np.float32))
    assert np.allclose(res32.transform, t, atol=1e-6)


def test_bundled_weights_register_a_real_pair():
    s = shared()
    pair = s / "data/pairs/3dm_kitchen_6to5"
    reg = sgnet.Registrar()
    res = reg.register(sgnet.read_cloud(pair / "src_xyz.ply"), sgnet.read_cloud(pair / "tgt_xyz.ply"))
    gt = np.loadtxt(pair / "gt.txt")
    assert rotation_angle_deg(res.transform, gt) < 5.0, res
    assert res.status == "ok" and 0.0 < res.confidence <= 1.0
    # the evidence behind it: a fused fragment is one view from its origin, the overlap not flat
    v = res.verification
    assert v["overlap_thickness"] > 1.0 and v["free_space_violation"] is not None, v
    assert v["free_space_violation"] < 0.15 and abs(v["reported"] - v["confidence"]) < 1e-12, v
    # no other proposed pose fits about as well (a rival would discount `reported`)
    assert v["rival"] is None or v["rival"]["ratio"] < 0.85, v


def test_methods_at_a_half_turn_report_which_won():
    s = shared()
    pair = s / "data/pairs/bunny_045to000"
    src, tgt = sgnet.read_cloud(pair / "src_xyz.ply"), sgnet.read_cloud(pair / "tgt_xyz.ply")
    gt = np.loadtxt(pair / "gt.txt")
    # the source turned 180° about its centroid; the ground truth follows
    c = src.mean(axis=0)
    r = np.diag([1.0, -1.0, -1.0])
    moved = (src - c) @ r.T + c
    a = np.eye(4)
    a[:3, :3], a[:3, 3] = r, c - r @ c
    gt2 = gt @ np.linalg.inv(a)
    fp = sgnet.Registrar(method="fpfh").register(moved, tgt)
    assert fp.method == "fpfh" and fp.status == "ok", fp
    assert rotation_angle_deg(fp.transform, gt2) < 5.0, fp
    auto = sgnet.Registrar().register(moved, tgt)
    assert rotation_angle_deg(auto.transform, gt2) < 5.0, auto
    methods = [c["method"] for c in auto.candidates]
    assert auto.method in methods and "fpfh" in methods, auto.candidates
    # the method kept is the candidate the shared verification scored highest; the fine finish
    # after it may move the confidence, by at most its guard's 0.02 downwards
    best = max(auto.candidates, key=lambda c: c["confidence"])
    assert auto.method == best["method"], auto.candidates
    assert auto.confidence >= best["confidence"] - 0.02, (auto.confidence, best)
    with pytest.raises(ValueError):
        sgnet.Registrar(method="ransac")


def test_bad_arrays_raise_value_error():
    reg = sgnet.Registrar()
    good = np.random.default_rng(0).uniform(size=(500, 3))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        reg.register(np.zeros((10, 2)), good)
    with pytest.raises(ValueError, match="NaN"):
        bad = good.copy()
        bad[7, 1] = np.nan
        reg.register(bad, good)
    with pytest.raises(ValueError, match="at least"):
        reg.register(good[:3], good)
    with pytest.raises(ValueError, match="numeric"):
        reg.register(np.array([["a", "b", "c"]] * 20), good)


def test_files_and_checkpoints_raise_the_right_exceptions(tmp_path):
    with pytest.raises(FileNotFoundError):
        sgnet.read_cloud(tmp_path / "missing.ply")
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        sgnet.read_cloud(empty)
    with pytest.raises(FileNotFoundError):
        sgnet.Registrar(weights=tmp_path / "missing.safetensors")
    s = shared()
    with pytest.raises(ValueError) as e:
        sgnet.Registrar(weights=s / "ref/small/small_model.pth.tar", config="3dmatch")
    msg = str(e.value)
    assert len(msg) < 1000 and "is for small" in msg, msg
    with pytest.raises(ValueError, match="refine"):
        sgnet.Registrar(refine="fast")


def test_reconstruct_three_kitchen_fragments():
    """Fragments 0, 5 and 6 of 7-scenes-redkitchen: all placed, poses near the benchmark's."""
    p = shared() / "data" / "pairs"
    clouds = [
        sgnet.read_cloud(p / "3dm_kitchen_6to0_geotr" / "tgt_xyz.ply"),
        sgnet.read_cloud(p / "3dm_kitchen_6to5" / "tgt_xyz.ply"),
        sgnet.read_cloud(p / "3dm_kitchen_6to5" / "src_xyz.ply"),
    ]
    out = sgnet.reconstruct(clouds, method="fpfh")
    assert out["unlinked"] == []
    assert len(out["edges"]) == 3
    assert all(e["status"] == "kept" and e["origin"] == "registered" for e in out["edges"])
    assert out["scan_to_map"] == [], "a triangle of kept edges: every scan is checked by a cycle"
    assert [s["support"] for s in out["support"]] == ["anchor", "loops", "loops"], out["support"]
    assert all(s["placed"] and s["kept_edges"] == 2 and s["loop_edges"] == 2 for s in out["support"])
    # fragment 6 → 0 as the shared pair's ground truth
    gt = np.loadtxt(p / "3dm_kitchen_6to0_geotr" / "gt.txt")
    pose6 = out["poses"][2]
    assert pose6.shape == (4, 4)
    assert rotation_angle_deg(pose6, gt) < 5.0
    assert np.linalg.norm(pose6[:3, 3] - gt[:3, 3]) < 0.2
    with pytest.raises(ValueError):
        sgnet.reconstruct([clouds[0]], method="fpfh")


def test_a_result_writes_its_page(tmp_path):
    demo = ROOT / "assets/demo"
    src, tgt = sgnet.read_cloud(demo / "src_xyz.ply"), sgnet.read_cloud(demo / "tgt_xyz.ply")
    res = sgnet.Registrar(method="fpfh").register(src, tgt)
    page = tmp_path / "view.html"
    res.to_html(page, truth=np.loadtxt(demo / "gt.txt"), points=5000, title="demo <pair>")
    html = page.read_text()
    # self-contained: three.js inlined, the data in the page, the truth state offered
    assert '"three":"data:text/javascript;base64,' in html and "<script src" not in html
    assert "demo &lt;pair&gt;" in html
    data = json.loads(html.split('id="sgnet-data">', 1)[1].split("</script>", 1)[0])
    assert data["states"] == ["before", "after", "truth"] and data["kind"] == "registration"
    assert 0 < data["shown"] <= 5000 and data["total"] == len(src) + len(tgt)
    frame = res._repr_html_()
    assert frame.startswith("<iframe srcdoc=") and "&lt;script type=&quot;importmap&quot;&gt;" in frame
    assert frame.isascii(), "the notebook's page survives any encoding around it"
    with pytest.raises(ValueError, match="budget"):
        res.to_html(tmp_path / "none.html", points=0)
    with pytest.raises(ValueError, match="4×4"):
        res.to_html(tmp_path / "bad.html", truth=np.eye(3))
    assert not (tmp_path / "none.html").exists() and not (tmp_path / "bad.html").exists()
