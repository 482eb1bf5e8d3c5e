"""Batch jobs on Dask from the command line (issue 29):

    python -m sgnet.distributed register PAIRS.csv --scheduler tcp://HOST:8786 --out results.csv
    python -m sgnet.distributed evaluate PAIR_DIR... --out table.parquet
    python -m sgnet.distributed reconstruct SCAN...|DIR --out reconstruction.json

Without --scheduler, a local cluster (one single-threaded worker per core, or --workers). PAIRS.csv
has columns src,tgt (a header line; relative paths are taken from the CSV's folder). `register`
and `evaluate` can be resumed: rows already in --out (.csv or .parquet) are kept and skipped,
except "error" rows, which run again; --out is rewritten atomically as rows arrive, so a batch
stopped half-way keeps what it finished. `reconstruct` logs its edges to OUT.edges.jsonl as they
arrive and, run again on the same scans and settings, computes only the missing ones. Exit status 0 when every row ran (errors are rows).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any, Callable, Dict, List, Optional

import numpy as np

import sgnet

from . import COLUMNS, EVAL_COLUMNS, EVAL_SEED, evaluate, local_cluster, reconstruct, register_pairs, summarize

#: --out is rewritten at most this often while rows arrive (seconds), and at the end.
CHECKPOINT_S = 10.0


def _registrar_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("registrar (as sgnet.Registrar)")
    g.add_argument("--weights", help="checkpoint file (default: the bundled weights)")
    g.add_argument("--config")
    g.add_argument("--method", default="auto", choices=["auto", "sgnet", "fpfh"])
    g.add_argument("--refine", default="fine", choices=["fine", "none", "icp"])
    g.add_argument("--estimator", default="lgr", choices=["lgr", "sc2"])
    g.add_argument("--normals", default="centroid", choices=["centroid", "origin", "none"])
    g.add_argument("--scale", type=float)
    g.add_argument("--min-confidence", type=float, default=0.2)
    g.add_argument("--backend", default="flex")


def _registrar_of(a: argparse.Namespace) -> Dict[str, Any]:
    return dict(
        weights=a.weights, config=a.config, method=a.method, refine=a.refine, estimator=a.estimator,
        normals=a.normals, scale=a.scale, min_confidence=a.min_confidence, backend=a.backend,
    )


def _cluster_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--workers", type=int, help="local cluster: worker processes (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def _client(a: argparse.Namespace) -> Any:
    from distributed import Client

    if a.scheduler:
        return Client(a.scheduler), None
    cluster = local_cluster(a.workers)
    return Client(cluster), cluster


def _matrix_text(t: Any) -> str:
    """A 4×4 pose as 16 numbers (row-major), each written exactly (repr round-trips)."""
    if t is None or (isinstance(t, float) and np.isnan(t)):
        return ""
    if isinstance(t, str):  # a row kept from --out, already written so
        return t
    return " ".join(repr(float(x)) for x in np.asarray(t, dtype=np.float64).ravel())


def _matrix_of(text: Any) -> Optional[np.ndarray]:
    if not isinstance(text, str) or not text.strip():
        return None
    return np.array([float(x) for x in text.split()], dtype=np.float64).reshape(4, 4)


def _read(path: str) -> Any:
    import pandas as pd

    if not os.path.exists(path):
        return None
    return pd.read_parquet(path) if path.endswith(".parquet") else pd.read_csv(path, keep_default_na=False, na_values=[""])


def _write(df: Any, path: str) -> None:
    """`df` to `path` (.csv or .parquet) atomically: a reader never sees half a file."""
    tmp = f"{path}.tmp{os.getpid()}"
    if path.endswith(".parquet"):
        df.to_parquet(tmp, index=False)
    else:
        df.to_csv(tmp, index=False)
    os.replace(tmp, path)


def _check_out(path: str) -> None:
    if not (path.endswith(".csv") or path.endswith(".parquet")):
        raise SystemExit(f"--out {path}: expected a .csv or .parquet file")


class _Checkpoints:
    """Rows as they arrive, merged with the kept ones and written to --out now and then."""

    def __init__(self, out: str, kept: List[Dict[str, Any]], order: Callable[[Dict[str, Any]], int], frame: Callable):
        self.out, self.rows, self.order, self.frame = out, list(kept), order, frame
        self.last = time.monotonic()

    def add(self, row: Dict[str, Any]) -> None:
        self.rows.append(row)
        if time.monotonic() - self.last > CHECKPOINT_S:
            self.flush()

    def flush(self) -> None:
        self.rows.sort(key=self.order)
        _write(self.frame(self.rows), self.out)
        self.last = time.monotonic()


def _pairs_of_csv(path: str) -> List[tuple]:
    import pandas as pd

    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    if not {"src", "tgt"} <= set(df.columns):
        raise SystemExit(f"{path}: expected columns src,tgt (a header line), found {list(df.columns)}")
    base = os.path.dirname(os.path.abspath(path))
    at = lambda p: p if os.path.isabs(p) else os.path.join(base, p)  # noqa: E731
    return [(at(s), at(t)) for s, t in zip(df["src"], df["tgt"])]


def _register_frame(rows: List[Dict[str, Any]]) -> Any:
    import pandas as pd

    df = pd.DataFrame([{k: r.get(k) for k in COLUMNS} for r in rows], columns=COLUMNS)
    df["transform"] = [_matrix_text(t) for t in df["transform"]]
    return df


def cmd_register(a: argparse.Namespace) -> int:
    _check_out(a.out)
    pairs = _pairs_of_csv(a.pairs)
    place = {p: i for i, p in enumerate(pairs)}
    old = _read(a.out)
    kept = []
    if old is not None:
        for r in old.to_dict("records"):
            if (r.get("src"), r.get("tgt")) in place and r.get("status") in ("ok", "failed"):
                kept.append(r)
    done = {(r["src"], r["tgt"]) for r in kept}
    todo = [p for p in pairs if p not in done]
    print(f"{len(pairs)} pairs: {len(done)} already in {a.out}, {len(todo)} to register", file=sys.stderr)
    ck = _Checkpoints(a.out, kept, lambda r: place[(r["src"], r["tgt"])], _register_frame)
    client, cluster = _client(a)
    try:
        table = register_pairs(
            todo, client, progress=not a.quiet, on_row=lambda i, row: ck.add(row), **_registrar_of(a)
        )
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    ck.rows = kept + [dict(r, transform=t) for r, t in zip(table.to_dict("records"), table["transform"])]
    ck.flush()
    counts = table["status"].value_counts().to_dict()
    print(f"wrote {a.out}: {len(ck.rows)} rows; this run {counts}", file=sys.stderr)
    return 0


def _pair_dirs(roots: List[str]) -> List[str]:
    """Each folder with a gt.txt, or those below it (sorted), as `sgnet eval` finds training sets."""
    out = []
    for r in roots:
        if os.path.exists(os.path.join(r, "gt.txt")) or not os.path.isdir(r):
            out.append(r)
            continue
        found = sorted(d for d, _, files in os.walk(r) if "gt.txt" in files)
        out.extend(found or [r])
    return out


def cmd_evaluate(a: argparse.Namespace) -> int:
    _check_out(a.out)
    import pandas as pd

    dirs = [os.path.abspath(d) for d in _pair_dirs(a.pair_dirs)]
    place = {d: i for i, d in enumerate(dirs)}
    old = _read(a.out)
    kept = [] if old is None else [r for r in old.to_dict("records") if r.get("dir") in place and r.get("status") != "error"]
    done = {r["dir"] for r in kept}
    todo = [d for d in dirs if d not in done]
    print(f"{len(dirs)} pairs folders: {len(done)} already in {a.out}, {len(todo)} to evaluate", file=sys.stderr)
    frame = lambda rows: pd.DataFrame(rows, columns=EVAL_COLUMNS)  # noqa: E731
    ck = _Checkpoints(a.out, kept, lambda r: place[r["dir"]], frame)
    client, cluster = _client(a)
    try:
        table, _ = evaluate(
            todo, client, rotate_deg=a.rotate, noise=a.noise, seed=a.seed, progress=not a.quiet,
            indices=[place[d] for d in todo], on_row=lambda i, row: ck.add(row), **_registrar_of(a),
        )
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    ck.rows = kept + table.to_dict("records")
    ck.flush()
    summary = summarize(frame(ck.rows))
    print(json.dumps(summary, indent=2))
    return 0


def _scan_files(args: List[str]) -> List[str]:
    """Scan files, or every cloud file of one folder (sorted by name)."""
    if len(args) == 1 and os.path.isdir(args[0]):
        exts = (".ply", ".pcd", ".npy", ".pth", ".bin", ".xyz", ".txt", ".csv")
        return sorted(os.path.join(args[0], f) for f in os.listdir(args[0]) if f.lower().endswith(exts))
    return args


def cmd_reconstruct(a: argparse.Namespace) -> int:
    if not a.out.endswith(".json"):
        raise SystemExit(f"--out {a.out}: expected a .json file")
    scans = [os.path.abspath(f) for f in _scan_files(a.scans)]
    # the edges as they arrive, one JSON line each after a header naming the job: a stopped run
    # resumes from them (the same scans and settings), and the file goes once --out is written
    log = f"{a.out}.edges.jsonl"
    header = {"scans": scans, "registrar": {k: v for k, v in _registrar_of(a).items()}}
    done: Dict[Any, str] = {}
    if os.path.exists(log):
        with open(log) as f:
            lines = f.read().splitlines()
        if lines and _json_or_none(lines[0]) == header:
            for line in lines[1:]:
                e = _json_or_none(line)
                if e is not None:  # a torn last line is computed again
                    done[tuple(e["pair"])] = e["edge"]
    print(f"{len(scans)} scans; {len(done)} edges already in {log}", file=sys.stderr)
    with open(log, "w") as f:
        f.write(json.dumps(header) + "\n")
        f.writelines(json.dumps({"pair": list(p), "edge": e}) + "\n" for p, e in done.items())

    def keep(pair: Any, edge: str) -> None:
        with open(log, "a") as f:
            f.write(json.dumps({"pair": list(pair), "edge": edge}) + "\n")

    client, cluster = _client(a)
    try:
        rec = reconstruct(scans, client, progress=not a.quiet, done=done, on_edge=keep, **_registrar_of(a))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rec["scans"] = scans
    rec["poses"] = [None if p is None else p.tolist() for p in rec["poses"]]
    tmp = f"{a.out}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(rec, f, indent=1)
    os.replace(tmp, a.out)
    os.remove(log)
    placed = sum(p is not None for p in rec["poses"])
    print(f"wrote {a.out}: {placed}/{len(scans)} scans placed, unlinked {rec['unlinked']}", file=sys.stderr)
    return 0


def _json_or_none(line: str) -> Any:
    try:
        return json.loads(line)
    except ValueError:
        return None


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sgnet.distributed", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("register", help="register the pairs of a CSV (src,tgt)")
    r.add_argument("pairs", help="CSV with columns src,tgt")
    r.add_argument("--out", required=True, help="results .csv or .parquet (resumed if it exists)")
    e = sub.add_parser("evaluate", help="sgnet eval --pairs on the cluster")
    e.add_argument("pair_dirs", nargs="+", help="pairs folders (src/tgt clouds, gt.txt), or folders of them")
    e.add_argument("--out", required=True, help="per-pair table .csv or .parquet (resumed if it exists)")
    e.add_argument("--rotate", type=float, default=0.0, help="rotate each source by this many degrees")
    e.add_argument("--noise", type=float, default=0.0)
    e.add_argument("--seed", type=int, default=EVAL_SEED)
    c = sub.add_parser("reconstruct", help="sgnet.reconstruct with its edges on the cluster")
    c.add_argument("scans", nargs="+", help="scan files, or one folder of them")
    c.add_argument("--out", required=True, help="reconstruction .json (poses, edges, unlinked scans)")
    for q in (r, e, c):
        _cluster_args(q)
        _registrar_args(q)
    a = p.parse_args(argv)
    try:
        return {"register": cmd_register, "evaluate": cmd_evaluate, "reconstruct": cmd_reconstruct}[a.command](a)
    except (ValueError, FileNotFoundError, sgnet.RegistrationError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
