"""sgnet on Dask (issue 29): batch registration, evaluation and reconstruction on a
`dask.distributed` cluster — a `LocalCluster` on one machine, `dask scheduler` / `dask worker` on
many (see the README's "Many machines").

>>> from sgnet.distributed import register_pairs
>>> table = register_pairs([("a.ply", "b.ply"), ("c.ply", "d.ply")], method="fpfh")
>>> table[["src", "tgt", "status", "confidence", "worker"]]

One task per pair; files are read on the workers. A pair whose files are missing or invalid, or
whose registration raises, comes back as a row with status "error" and the message, never as an
exception that ends the batch. A worker that dies mid-batch is replaced by its nanny and its tasks
run again elsewhere: every row still comes back. `client=None` starts a `LocalCluster` with one
single-threaded worker process per core (each worker's Rust pool one thread wide) and closes it
afterwards. Needs the extra: `pip install "./python[dask]"`.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

import numpy as np

import sgnet
from sgnet import _sgnet

from . import _tasks

try:
    import pandas as pd
    from distributed import Client, LocalCluster, as_completed
except ImportError as e:  # pragma: no cover - the extra is missing
    raise ImportError(
        'sgnet.distributed needs Dask and pandas: pip install "sgnet[dask]" (from a clone: pip install "./python[dask]")'
    ) from e

__all__ = ["register_pairs", "evaluate", "summarize", "reconstruct", "local_cluster", "COLUMNS", "EVAL_COLUMNS"]

#: The columns of `register_pairs`'s table ("reason": why a status is "failed").
COLUMNS = ["src", "tgt", "transform", "confidence", "status", "method", "time_s", "worker", "error", "reason"]
#: The columns of `evaluate`'s table: `sgnet eval --pairs`'s, then where it ran and any error.
EVAL_COLUMNS = [
    "name", "kind", "success", "rre_deg", "rte_m", "rmse_m", "time_s", "confidence", "status", "winner",
    "dir", "worker", "error",
]
#: `sgnet eval`'s default seed (of the noise and rotation draws).
EVAL_SEED = 7351


def local_cluster(n_workers: Optional[int] = None, **kwargs: Any) -> "LocalCluster":
    """A `LocalCluster` sized to this machine: `n_workers` (default: one per core) worker
    processes of one thread each, each with a one-thread Rust pool (SGNET_THREADS=1)."""
    n = n_workers or os.cpu_count() or 1
    env = {"SGNET_THREADS": "1", **kwargs.pop("env", {})}
    kwargs.setdefault("dashboard_address", None)
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=env, **kwargs)


@contextlib.contextmanager
def _session(client: Optional["Client"]) -> Iterator["Client"]:
    """`client`, or a local cluster for the length of one call."""
    if client is not None:
        yield client
        return
    cluster = local_cluster()
    c = Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def _registrar(kwargs: Dict[str, Any]) -> "sgnet.Registrar":
    """The `registrar=` given, else a `sgnet.Registrar(**kwargs)` (checked here, on the client)."""
    reg = kwargs.pop("registrar", None)
    if reg is not None:
        if kwargs:
            raise TypeError(f"give registrar= or Registrar settings, not both ({sorted(kwargs)})")
        if not isinstance(reg, sgnet.Registrar):
            raise TypeError(f"registrar=: expected a sgnet.Registrar, got {type(reg).__name__}")
        return reg
    return sgnet.Registrar(**kwargs)


def _shipped(client: "Client", reg: "sgnet.Registrar") -> Any:
    """The registrar as the tasks take it: inline (a few hundred bytes) with the bundled weights;
    with a checkpoint's bytes, once, as a task of its own that the pairs depend on (recomputed, not
    lost, if the worker holding it dies)."""
    if reg._weights is None:
        return reg
    return client.submit(_tasks.identity, reg, pure=False)


def _absolute(x: Any) -> Any:
    return os.path.abspath(os.fspath(x)) if isinstance(x, (str, os.PathLike)) else x


def _gather(
    futures: Sequence[Any],
    lost: Callable[[int, BaseException], Any],
    progress: bool,
    what: str,
    on_row: Optional[Callable[[int, Any], None]] = None,
) -> List[Any]:
    """Each future's value, in input order, as they finish; `lost(i, error)` stands for a task
    that Dask gave up on (e.g. its workers kept dying)."""
    index = {f.key: i for i, f in enumerate(futures)}
    out: List[Any] = [None] * len(futures)
    t0 = time.monotonic()
    for done, f in enumerate(as_completed(futures), 1):
        i = index[f.key]
        try:
            out[i] = f.result()
        except Exception as e:  # noqa: BLE001 - a lost task is its row's error
            out[i] = lost(i, e)
        if on_row is not None:
            on_row(i, out[i])
        if progress:
            el = time.monotonic() - t0
            eta = el / done * (len(futures) - done)
            print(f"\r{what}: {done}/{len(futures)}  {el:.0f} s, ~{eta:.0f} s left ", end="", file=sys.stderr, flush=True)
    if progress and futures:
        print(file=sys.stderr)
    return out


def register_pairs(
    pairs: Iterable[Tuple[Any, Any]],
    client: Optional["Client"] = None,
    *,
    progress: bool = False,
    on_row: Optional[Callable[[int, Dict[str, Any]], None]] = None,
    **registrar: Any,
) -> "pd.DataFrame":
    """Registers each (src, tgt) pair — file paths, read on the workers, or (N, 3) arrays — one
    task per pair. Returns one row per pair in input order: src, tgt, transform (4×4 array; None
    for an error), confidence, status ("ok", "failed" or "error"), method, time_s, worker, error,
    reason. Keyword arguments make the `sgnet.Registrar` (or pass `registrar=`). `on_row(i, row)`
    is called on the client as each row arrives (the command line's checkpoints)."""
    reg = _registrar(registrar)
    pairs = [tuple(p) for p in pairs]
    for i, p in enumerate(pairs):
        if len(p) != 2:
            raise ValueError(f"pairs[{i}]: expected (src, tgt), got {len(p)} values")
    labels = [(_tasks.label(s, i, "src"), _tasks.label(t, i, "tgt")) for i, (s, t) in enumerate(pairs)]

    def lost(i: int, e: BaseException) -> Dict[str, Any]:
        row = dict.fromkeys(COLUMNS)
        row.update(src=labels[i][0], tgt=labels[i][1], status="error", confidence=float("nan"),
                   time_s=float("nan"), error=f"{type(e).__name__}: {e}")
        return row

    with _session(client) as c:
        r = _shipped(c, reg)
        futures = [
            c.submit(_tasks.register_one, r, _absolute(s), _absolute(t), ls, lt, pure=False)
            for (s, t), (ls, lt) in zip(pairs, labels)
        ]
        rows = _gather(futures, lost, progress, "pairs", on_row)
    return table_of(rows)


def table_of(rows: List[Dict[str, Any]]) -> "pd.DataFrame":
    """Rows of `register_pairs` as its DataFrame (transforms as 4×4 arrays)."""
    df = pd.DataFrame(rows, columns=COLUMNS)
    df["transform"] = [None if t is None else np.asarray(t, dtype=np.float64).reshape(4, 4) for t in df["transform"]]
    return df


def evaluate(
    pair_dirs: Iterable[Any],
    client: Optional["Client"] = None,
    *,
    rotate_deg: float = 0.0,
    noise: float = 0.0,
    seed: int = EVAL_SEED,
    progress: bool = False,
    on_row: Optional[Callable[[int, Dict[str, Any]], None]] = None,
    indices: Optional[Sequence[int]] = None,
    **registrar: Any,
) -> Tuple["pd.DataFrame", Dict[str, Any]]:
    """`sgnet eval --pairs DIR...` on the cluster: each pairs folder (src/tgt clouds and gt.txt)
    registered and scored by its kind's rule, the same numbers as the command. Returns (table,
    summary): the per-pair table (EVAL_COLUMNS; a folder that cannot be read is a row with status
    "error") and the summary of the others (pairs, successes, registration_recall, rre_deg, rte_m,
    mean_time_s, errors). `indices`: each folder's place in the full list (its noise and rotation
    draws), when a batch is a part of one."""
    reg = _registrar(registrar)
    dirs = [os.fspath(d) for d in pair_dirs]
    idx = list(range(len(dirs))) if indices is None else list(indices)
    if len(idx) != len(dirs):
        raise ValueError(f"indices: {len(idx)} for {len(dirs)} folders")

    def lost(i: int, e: BaseException) -> Dict[str, Any]:
        row = dict.fromkeys(EVAL_COLUMNS)
        row.update(name=os.path.basename(os.path.normpath(dirs[i])), dir=_absolute(dirs[i]), success=False,
                   status="error", rre_deg=float("nan"), rte_m=float("nan"), rmse_m=float("nan"),
                   error=f"{type(e).__name__}: {e}")
        return row

    with _session(client) as c:
        r = _shipped(c, reg)
        futures = [
            c.submit(_tasks.evaluate_one, r, _absolute(d), k, float(rotate_deg), float(noise), int(seed), pure=False)
            for d, k in zip(dirs, idx)
        ]
        rows = _gather(futures, lost, progress, "pairs", on_row)
    table = pd.DataFrame(rows, columns=EVAL_COLUMNS)
    return table, summarize(table)


def summarize(table: "pd.DataFrame") -> Dict[str, Any]:
    """The summary of `sgnet eval` over the rows of `evaluate`'s table that ran (not "error")."""
    ran = table[table["status"] != "error"]
    s = json.loads(
        _sgnet.summarize_json(
            [str(k) for k in ran["kind"]], [bool(x) for x in ran["success"]],
            [float(x) for x in ran["rre_deg"]], [float(x) for x in ran["rte_m"]],
        )
    )
    s = {k: (float("nan") if v is None else v) for k, v in s.items()}
    s["mean_time_s"] = float(ran["time_s"].mean()) if len(ran) else 0.0
    s["errors"] = int(len(table) - len(ran))
    return s


def reconstruct(
    scans: Sequence[Any],
    client: Optional["Client"] = None,
    *,
    progress: bool = False,
    done: Optional[Dict[Tuple[int, int], str]] = None,
    on_edge: Optional[Callable[[Tuple[int, int], str], None]] = None,
    strict: bool = False,
    **registrar: Any,
) -> dict:
    """`sgnet.reconstruct` with its edges on the cluster: the plan (candidate pairs) and the solve
    (pose graph, pruning, scan-to-map and rival checks) here, on the client, and one task per
    candidate pair, each holding only its two scans. `scans`: file paths (read on the workers and
    here) or (N, 3) arrays. The same answer as `sgnet.reconstruct(scans, **registrar)`.
    `done`: edges already computed (by pair, as `on_edge(pair, edge)` gave them) are not
    computed again — how the command line resumes. `strict`: as `sgnet.reconstruct`'s."""
    reg = _registrar(registrar)
    t_all = time.perf_counter()
    clouds = [_tasks.load(x, f"scans[{k}]") for k, x in enumerate(scans)]
    t = time.perf_counter()
    pairs = _sgnet.reconstruct_plan(clouds)
    t_plan = time.perf_counter() - t

    def lost(i: int, e: BaseException) -> Any:
        raise RuntimeError(f"edge {todo[i]}: {type(e).__name__}: {e}") from e

    t = time.perf_counter()
    with _session(client) as c:
        r = _shipped(c, reg)
        # each scan once on the cluster: read there from its path, or sent once as an array
        held = [
            c.submit(_tasks.scan, _absolute(x) if isinstance(x, (str, os.PathLike)) else clouds[k], k, pure=False)
            for k, x in enumerate(scans)
        ]
        done = {tuple(k): v for k, v in (done or {}).items()}
        todo = [p for p in pairs if tuple(p) not in done]
        futures = [c.submit(_tasks.edge_one, r, held[a], held[b], a, b, pure=False) for a, b in todo]
        report = None if on_edge is None else (lambda i, e: on_edge(tuple(todo[i]), e))
        new = _gather(futures, lost, progress, "edges", report)
        found = dict(zip((tuple(p) for p in todo), new))
        edges = [done.get(tuple(p)) or found[tuple(p)] for p in pairs]
    t_edges = time.perf_counter() - t
    s = reg.settings
    out = sgnet._reconstruction(_sgnet.reconstruct_solve_json(clouds, edges, s["min_confidence"], s["normals"], strict))
    out["timings"].update(candidates=t_plan, registration=t_edges, total=time.perf_counter() - t_all)
    return out
