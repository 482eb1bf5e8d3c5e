"""sgnet past one process (issue 29): registrars and results pickle; batches on a Dask
LocalCluster give the serial answers, name bad files in their rows, survive a killed worker, and
resume from their output file. Tiny clouds (the PCL bunny pair) and FPFH, so each test costs
seconds; one cluster (two single-threaded worker processes) serves the module.
"""

import concurrent.futures as cf
import copy
import multiprocessing
import os
import pathlib
import pickle
import signal

import numpy as np
import pytest

import sgnet
from test_sgnet import shared  # the shared data folder, or a skip (a failure in CI)


def bunny() -> pathlib.Path:
    return shared() / "data/pairs/pcl_bun0to4"


def same_rows(a, b):
    """Two registrations agree: status, method and the pose to 1e-6."""
    assert a["status"] == b["status"] and a["method"] == b["method"], (a, b)
    assert np.abs(np.asarray(a["transform"]) - np.asarray(b["transform"])).max() < 1e-6, (a, b)


def serial(reg, src, tgt):
    r = reg.register(sgnet.read_cloud(src), sgnet.read_cloud(tgt))
    return {"status": r.status, "method": r.method, "transform": r.transform, "confidence": r.confidence}


def test_a_registrar_pickles_small_and_registers_the_same():
    d = bunny()
    reg = sgnet.Registrar(method="fpfh")
    blob = pickle.dumps(reg)
    assert len(blob) < 10_000, f"{len(blob)} bytes with the bundled weights"
    back = pickle.loads(blob)
    twin = copy.deepcopy(reg)
    assert back.settings == reg.settings and back.config == reg.config
    # one engine per process for equal settings and weights
    assert back._native() is reg._native() and twin._native() is reg._native()
    a, b = serial(reg, d / "src_xyz.ply", d / "tgt_xyz.ply"), serial(back, d / "src_xyz.ply", d / "tgt_xyz.ply")
    same_rows(a, b)


def test_a_result_pickles_whole(tmp_path):
    d = bunny()
    res = sgnet.Registrar(method="fpfh").register(sgnet.read_cloud(d / "src_xyz.ply"), sgnet.read_cloud(d / "tgt_xyz.ply"))
    for back in (pickle.loads(pickle.dumps(res)), copy.deepcopy(res)):
        assert isinstance(back, sgnet.RegistrationResult)
        assert np.array_equal(back.transform, res.transform) and back.confidence == res.confidence
        assert (back.status, back.method, back.failure_reason) == (res.status, res.method, res.failure_reason)
        assert back.candidates == res.candidates and back.timings == res.timings
        for x, y in zip(back.correspondences, res.correspondences):
            assert np.array_equal(x, y)
        # the clouds its page draws travel with it: the same page
        back.to_html(tmp_path / "back.html")
        res.to_html(tmp_path / "res.html")
        assert (tmp_path / "back.html").read_bytes() == (tmp_path / "res.html").read_bytes()
    with pytest.raises(ValueError):
        sgnet._sgnet._result_from_bytes(b"not a result")


def _register_in_child(reg, src, tgt):
    r = reg.register(sgnet.read_cloud(src), sgnet.read_cloud(tgt))
    return reg.config, r.status, r.transform


def test_registrars_travel_to_spawned_processes_with_their_weights():
    """A custom checkpoint travels by its bytes (checked by hash), so a process that never saw the
    file loads the same model; the bundled weights travel by name."""
    s, d = shared(), bunny()
    ckpt = s / "ref/small/small_model.pth.tar"
    custom = sgnet.Registrar(weights=ckpt, method="fpfh")
    blob = pickle.dumps(custom)
    assert len(blob) > ckpt.stat().st_size, "the checkpoint's bytes travel with it"
    state = pickle.loads(blob).__getstate__()
    data = state["weights"]["data"]
    state["weights"]["data"] = bytes([data[0] ^ 1]) + data[1:]
    tampered = sgnet.Registrar.__new__(sgnet.Registrar)
    with pytest.raises(ValueError, match="SHA-256"):
        tampered.__setstate__(state)
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        jobs = [pool.submit(_register_in_child, r, d / "src_xyz.ply", d / "tgt_xyz.ply") for r in (custom, sgnet.Registrar(method="fpfh"))]
        (cfg_custom, st1, t1), (cfg_bundled, st2, t2) = [j.result(timeout=120) for j in jobs]
    assert cfg_custom == "small" and cfg_bundled == sgnet.Registrar(method="fpfh").config
    here = serial(custom, d / "src_xyz.ply", d / "tgt_xyz.ply")
    same_rows(here, {"status": st1, "method": here["method"], "transform": t1})
    assert st2 == st1 and np.abs(t2 - t1).max() < 1e-6  # fpfh: the weights do not enter


@pytest.fixture(scope="module")
def client():
    shared()  # no cluster for tests that would skip
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, env={"SGNET_THREADS": "1"}
    )
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def test_a_batch_gives_the_serial_rows_in_order_and_names_bad_files(client, tmp_path):
    from sgnet.distributed import COLUMNS, register_pairs

    d = bunny()
    src, tgt = d / "src_xyz.ply", d / "tgt_xyz.ply"
    bad = tmp_path / "bad.ply"
    bad.write_text("ply\nformat nonsense\n")
    pairs = [
        (str(src), str(tgt)),
        (str(tmp_path / "missing.ply"), str(tgt)),
        (sgnet.read_cloud(src), sgnet.read_cloud(tgt)),
        (str(bad), str(tgt)),
        (np.zeros((3, 3)), sgnet.read_cloud(tgt)),
        (str(tgt), str(src)),
    ]
    table = register_pairs(pairs, client, method="fpfh")
    assert list(table.columns) == COLUMNS and len(table) == len(pairs)
    rows = table.to_dict("records")
    reg = sgnet.Registrar(method="fpfh")
    want = serial(reg, src, tgt)
    same_rows(rows[0], want)
    same_rows(rows[2], want)
    same_rows(rows[5], serial(reg, tgt, src))
    assert rows[0]["src"] == str(src) and rows[2]["src"].startswith("<array")
    for i, what in ((1, "missing.ply"), (3, "bad.ply"), (4, "at least")):
        r = rows[i]
        assert r["status"] == "error" and r["transform"] is None and what in (r["src"] + r["error"]), r
    assert {r["worker"] for r in rows} <= {str(w["name"]) for w in client.scheduler_info()["workers"].values()}
    # each worker's Rust pool is one thread wide (SGNET_THREADS=1), set before its first registration
    assert set(client.run(sgnet._sgnet.set_threads, 4).values()) == {1}


def test_a_killed_worker_loses_no_row(client):
    """A worker process killed mid-batch: its nanny starts another, Dask runs its tasks again, and
    every row equals the undisturbed run's."""
    from sgnet.distributed import register_pairs

    d = bunny()
    pairs = [(str(d / "src_xyz.ply"), str(d / "tgt_xyz.ply")), (str(d / "tgt_xyz.ply"), str(d / "src_xyz.ply"))] * 5
    calm = register_pairs(pairs, client, method="fpfh")
    pids = client.run(os.getpid)
    victim = sorted(pids)[0]
    killed = []

    def kill_once(i, row):
        if not killed:
            killed.append(len(client.processing()[victim]))  # its tasks in flight
            os.kill(pids[victim], signal.SIGKILL)

    hurt = register_pairs(pairs, client, method="fpfh", on_row=kill_once)
    assert killed and killed[0] > 0, f"the worker was killed with a task in flight: {killed}"
    assert len(hurt) == len(pairs) and (hurt["status"] != "error").all(), hurt[["status", "error"]]
    for a, b in zip(calm.to_dict("records"), hurt.to_dict("records")):
        assert (a["src"], a["tgt"]) == (b["src"], b["tgt"])
        same_rows(a, b)
    client.wait_for_workers(2, timeout=60)
    assert pids[victim] not in client.run(os.getpid).values(), "the killed worker was replaced"


def test_evaluate_gives_the_rows_of_sgnet_eval(client, tmp_path):
    import json

    from sgnet.distributed import evaluate

    d = bunny()
    table, summary = evaluate([d, tmp_path / "nowhere"], client, method="fpfh")
    row, err = table.to_dict("records")
    want = json.loads(sgnet.Registrar(method="fpfh")._native().evaluate_pair_json(str(d), 0))
    for k in ("name", "kind", "success", "status", "winner"):
        assert row[k] == want[k], k
    for k in ("rre_deg", "rte_m", "rmse_m", "confidence"):
        assert abs(row[k] - want[k]) < 1e-9, k
    assert err["status"] == "error" and "nowhere" in err["error"]
    assert summary["pairs"] == 1 and summary["errors"] == 1 and summary["successes"] == int(want["success"])


def test_reconstruct_on_the_cluster_is_sgnet_reconstruct(client):
    from sgnet.distributed import reconstruct

    d = bunny()
    a, b = sgnet.read_cloud(d / "src_xyz.ply"), sgnet.read_cloud(d / "tgt_xyz.ply")
    rng = np.random.default_rng(29)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    scans = [a, b, (b - b.mean(0)) @ q.T + 0.05]
    want = sgnet.reconstruct(scans, method="fpfh")
    got = reconstruct(scans, client, method="fpfh")
    assert got["unlinked"] == want["unlinked"]
    for p, w in zip(got["poses"], want["poses"]):
        assert (p is None) == (w is None) and (p is None or np.abs(p - w).max() < 1e-6)
    key = lambda r: sorted((e["target"], e["source"], json_status(e), e["origin"]) for e in r["edges"])  # noqa: E731
    assert key(got) == key(want)


def json_status(e):
    return e["status"] if isinstance(e["status"], str) else next(iter(e["status"]))


def test_the_command_resumes_from_its_output(client, tmp_path):
    import pandas as pd

    from sgnet.distributed.__main__ import main

    d = bunny()
    csv = tmp_path / "pairs.csv"
    csv.write_text(f"src,tgt\n{d / 'src_xyz.ply'},{d / 'tgt_xyz.ply'}\nmissing.ply,{d / 'tgt_xyz.ply'}\n")
    for out in (tmp_path / "out.csv", tmp_path / "out.parquet"):
        args = ["register", str(csv), "--out", str(out), "--scheduler", client.cluster.scheduler_address, "--method", "fpfh", "--quiet"]
        assert main(args) == 0
        first = pd.read_parquet(out) if out.suffix == ".parquet" else pd.read_csv(out)
        assert list(first["status"]) == ["ok", "error"] and "missing.ply" in first["error"][1]
        t = np.array([float(x) for x in first["transform"][0].split()]).reshape(4, 4)
        same_rows({"status": "ok", "method": "fpfh", "transform": t}, serial(sgnet.Registrar(method="fpfh"), d / "src_xyz.ply", d / "tgt_xyz.ply"))
        # a second run keeps the finished row (its time unchanged) and retries only the error
        assert main(args) == 0
        again = pd.read_parquet(out) if out.suffix == ".parquet" else pd.read_csv(out)
        assert again["time_s"][0] == first["time_s"][0] and list(again["status"]) == ["ok", "error"]
