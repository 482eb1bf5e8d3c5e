"""What runs on a Dask worker (issue 29): one registration, one evaluated pairs folder, one
reconstruction edge. Each task returns plain values (dicts, strings) that pickle small, and a
registration or evaluation that raises becomes an error row naming its pair instead of failing
the task: a batch never ends, and no pair vanishes, because one pair's files are bad.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any, Dict

import numpy as np

import sgnet
from sgnet import _sgnet

_threads_lock = threading.Lock()
_threads_done = False


def worker_name() -> str:
    """The Dask worker this runs on ("local" outside one)."""
    try:
        from distributed import get_worker

        w = get_worker()
        return str(w.name)
    except (ImportError, ValueError):
        return "local"


def set_rust_threads() -> None:
    """Once per process, before its first registration: the Rust pool's width in a Dask worker.
    SGNET_THREADS if set, else RAYON_NUM_THREADS if set (the pool reads it itself), else one
    thread per worker thread: with one single-threaded worker per core, the cores are not
    oversubscribed by each worker's own pool. Outside a worker the pool keeps all cores."""
    global _threads_done
    if _threads_done:
        return
    with _threads_lock:
        if _threads_done:
            return
        _threads_done = True
        n = os.environ.get("SGNET_THREADS")
        if n is None:
            if "RAYON_NUM_THREADS" in os.environ or worker_name() == "local":
                return
            n = "1"
        _sgnet.set_threads(max(1, int(n)))


def label(x: Any, index: int, side: str) -> str:
    """How a pair's cloud is named in the table: its path, or the array's place in the batch."""
    if isinstance(x, (str, os.PathLike)):
        return os.fspath(x)
    return f"<array {side} of pair {index}>"


def load(x: Any, name: str) -> np.ndarray:
    """A cloud from a path (read here, on the worker) or an array (checked)."""
    if isinstance(x, (str, os.PathLike)):
        return sgnet.read_cloud(x)
    return sgnet._points(x, name)


def identity(x: Any) -> Any:
    return x


def register_one(reg: "sgnet.Registrar", src: Any, tgt: Any, src_label: str, tgt_label: str) -> Dict[str, Any]:
    """One row of `register_pairs`."""
    set_rust_threads()
    t0 = time.perf_counter()
    row: Dict[str, Any] = dict(
        src=src_label, tgt=tgt_label, transform=None, confidence=float("nan"), status="error",
        method=None, time_s=float("nan"), worker=worker_name(), error=None, reason=None,
    )
    try:
        s, t = load(src, "src"), load(tgt, "tgt")
        res = reg.register(s, t)
        row.update(
            transform=res.transform.tolist(), confidence=res.confidence, status=res.status,
            method=res.method, reason=res.failure_reason,
        )
    except Exception as e:  # noqa: BLE001 - any failure is this pair's error row
        row["error"] = f"{type(e).__name__}: {e}"
    row["time_s"] = time.perf_counter() - t0
    return row


def evaluate_one(
    reg: "sgnet.Registrar", pair_dir: str, index: int, rotate_deg: float, noise: float, seed: int
) -> Dict[str, Any]:
    """One row of `evaluate`: `sgnet eval --pairs`'s row of the `index`-th folder."""
    import json

    set_rust_threads()
    t0 = time.perf_counter()
    base: Dict[str, Any] = dict(dir=pair_dir, worker=worker_name(), error=None)
    try:
        if not os.path.isdir(pair_dir):
            raise FileNotFoundError(f"{pair_dir}: no such pairs folder")
        row = json.loads(reg._native().evaluate_pair_json(pair_dir, index, rotate_deg, noise, seed))
        for k in ("rre_deg", "rte_m", "rmse_m"):
            if row.get(k) is None:
                row[k] = float("nan")
        row.pop("verification", None)
        return {**row, **base}
    except Exception as e:  # noqa: BLE001 - any failure is this folder's error row
        name = os.path.basename(os.path.normpath(pair_dir))
        return dict(
            name=name, kind=None, success=False, rre_deg=float("nan"), rte_m=float("nan"),
            rmse_m=float("nan"), time_s=time.perf_counter() - t0, confidence=None, status="error",
            winner=None, **{**base, "error": f"{type(e).__name__}: {e}"},
        )


def edge_one(reg: "sgnet.Registrar", tgt: np.ndarray, src: np.ndarray, t: int, s: int) -> str:
    """The reconstruction's edge stage for the pair (t, s): its edge as JSON."""
    set_rust_threads()
    return reg._native().reconstruct_edge(tgt, src, t, s)


def scan(x: Any, index: int) -> np.ndarray:
    """Scan `index` of a reconstruction, read on the worker when it is a path."""
    set_rust_threads()
    return load(x, f"scans[{index}]")

