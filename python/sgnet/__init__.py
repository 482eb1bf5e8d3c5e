"""Point cloud registration: SGNet on a GeoTransformer-exact core, computed in Rust.

>>> import sgnet
>>> reg = sgnet.Registrar()                  # the bundled weights and their configuration
>>> res = reg.register(src, tgt)             # (N, 3) arrays; src moves into tgt's frame
>>> res.transform, res.confidence, res.status
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Tuple, Union
import hashlib
import json
import os
import tempfile
import threading

import numpy as np

from . import _sgnet
from ._sgnet import RegistrationError, RegistrationResult, MIN_POINTS

__all__ = ["Registrar", "RegistrationResult", "RegistrationError", "read_cloud", "reconstruct", "MIN_POINTS"]


def _points(a: Any, name: str) -> np.ndarray:
    """An (N, 3) finite float64 array from anything numpy can read (`__array__`, lists)."""
    try:
        arr = np.asarray(a)
    except Exception as e:  # noqa: BLE001 - anything unconvertible is the caller's value error
        raise ValueError(f"{name}: cannot be read as an array: {e}") from e
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name}: expected a numeric (N, 3) array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected an (N, 3) array, got shape {arr.shape}")
    if arr.shape[0] < MIN_POINTS:
        raise ValueError(f"{name}: {arr.shape[0]} points; at least {MIN_POINTS} are needed")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{name}: {int(bad.sum())} point(s) have NaN or infinite coordinates "
            f"(first at index {int(np.argmax(bad))}); remove them"
        )
    return arr


# Engines (loaded models) of this process by (weights hash, settings): a registrar unpickled
# many times in one worker builds its model once.
_ENGINES: Dict[Tuple[Any, ...], "_sgnet.Registrar"] = {}
_ENGINES_LOCK = threading.Lock()
_PICKLE_VERSION = 1


def _sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _cached_checkpoint(name: str, sha256: str, data: bytes) -> str:
    """A received checkpoint on this machine's disk (the engine loads files): written once,
    atomically, to a folder named by its hash, under its own file name (the format's suffix)."""
    folder = os.path.join(tempfile.gettempdir(), f"sgnet-weights-{sha256[:16]}")
    path = os.path.join(folder, os.path.basename(name) or "checkpoint")
    if not (os.path.exists(path) and os.path.getsize(path) == len(data)):
        os.makedirs(folder, exist_ok=True)
        tmp = f"{path}.tmp{os.getpid()}.{threading.get_ident()}"
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    return path


class Registrar:
    """Registers point clouds with a loaded model.

    weights: a checkpoint (official GeoTransformer .pth.tar, safetensors, .bpk); default: bundled.
    config: a built-in configuration name or TOML file; default: the checkpoint's own.
    refine: "fine" (default: multi-scale point-to-plane ICP down to the full-resolution clouds,
        kept only as a refinement), "none", or "icp" (one ICP at the method's resolution).
    backend: "flex" (CPU) or a GPU backend compiled in ("wgpu").
    scale: None (automatic) or the factor both clouds are multiplied by.
    min_confidence: below it, the result's status is "failed" (the shared verification: the
        overlap of the two clouds after the pose, the same measure for every method).
    method: "auto" (the network, and FPFH + SC²-PCR too unless the network's pose verifies; the
        better verified pose is kept), "sgnet" (the paper's pipeline) or "fpfh" (FPFH + SC² only).
    estimator: "lgr" (the paper's) or "sc2" on the network's correspondences.
    normals: "centroid" (the same at any pose), "origin" (sensor at each cloud's origin) or "none":
        the sign of the classical path's normals.

    A registrar pickles (and deep-copies) as its settings and its weights: the bundled file by
    name (a few hundred bytes), any other checkpoint by its bytes and SHA-256, checked when it is
    read back. An unpickled registrar loads its model on first use, once per process for equal
    (settings, weights), so a worker that receives it with every task loads it once.
    """

    def __init__(
        self,
        weights: Optional[Union[str, "os.PathLike[str]"]] = None,
        config: Optional[str] = None,
        refine: str = "fine",
        backend: str = "flex",
        scale: Optional[float] = None,
        min_confidence: float = 0.2,
        method: str = "auto",
        estimator: str = "lgr",
        normals: str = "centroid",
    ) -> None:
        self._settings = dict(
            config=config,
            refine=refine,
            backend=backend,
            scale=None if scale is None else float(scale),
            min_confidence=float(min_confidence),
            method=method,
            estimator=estimator,
            normals=normals,
        )
        # the checkpoint: None (bundled), else its name, hash and where its bytes are
        self._weights: Optional[Dict[str, Any]] = None
        if weights is not None:
            path = os.path.abspath(os.fspath(weights))
            if not os.path.exists(path):
                raise FileNotFoundError(f"{os.fspath(weights)}: no such checkpoint file")
            self._weights = {"name": os.path.basename(path), "sha256": _sha256_file(path), "path": path}
        self._inner: Optional[_sgnet.Registrar] = None
        self._native()  # settings and weights are checked here, not at the first registration

    def _key(self) -> Tuple[Any, ...]:
        w = "bundled" if self._weights is None else self._weights["sha256"]
        return (w,) + tuple(sorted(self._settings.items()))

    def _native(self) -> "_sgnet.Registrar":
        """The engine, built on first use (per process, cached by weights hash and settings)."""
        if self._inner is None:
            key = self._key()
            with _ENGINES_LOCK:
                engine = _ENGINES.get(key)
                if engine is None:
                    engine = self._build()
                    _ENGINES[key] = engine
            self._inner = engine
        return self._inner

    def _build(self) -> "_sgnet.Registrar":
        s = self._settings
        path = None
        if self._weights is not None:
            w = self._weights
            path = w.get("path") or _cached_checkpoint(w["name"], w["sha256"], w["data"])
        return _sgnet.Registrar(
            path, s["config"], s["refine"], s["backend"], s["scale"], s["min_confidence"], s["method"],
            s["estimator"], s["normals"],
        )

    def __getstate__(self) -> Dict[str, Any]:
        weights = None
        if self._weights is not None:
            w = self._weights
            data = w.get("data")
            if data is None:
                with open(w["path"], "rb") as f:
                    data = f.read()
                if hashlib.sha256(data).hexdigest() != w["sha256"]:
                    raise ValueError(f"{w['path']}: the checkpoint changed since this Registrar loaded it")
            weights = {"name": w["name"], "sha256": w["sha256"], "data": data}
        return {"version": _PICKLE_VERSION, "settings": dict(self._settings), "weights": weights}

    def __setstate__(self, state: Dict[str, Any]) -> None:
        if state.get("version") != _PICKLE_VERSION:
            raise ValueError(f"a Registrar pickled by another sgnet (format {state.get('version')!r})")
        w = state["weights"]
        if w is not None and hashlib.sha256(w["data"]).hexdigest() != w["sha256"]:
            raise ValueError(f"checkpoint {w['name']}: its bytes do not match their SHA-256 {w['sha256']}")
        self._settings = dict(state["settings"])
        self._weights = None if w is None else {"name": w["name"], "sha256": w["sha256"], "data": w["data"]}
        self._inner = None

    @property
    def settings(self) -> Dict[str, Any]:
        """The keyword arguments this registrar was made with (weights aside)."""
        return dict(self._settings)

    @property
    def config(self) -> str:
        """The configuration's name, e.g. "sgnet-small"."""
        return self._native().config

    def register(self, src: Any, tgt: Any) -> RegistrationResult:
        """The pose mapping `src` into `tgt`'s frame; both (N, 3) arrays. Releases the GIL."""
        return self._native().register(_points(src, "src"), _points(tgt, "tgt"))

    def reconstruct(self, clouds: Any, strict: bool = False) -> dict:
        """Many scans to one map (see `sgnet.reconstruct`) with this registrar's method."""
        arrays = [_points(c, f"clouds[{k}]") for k, c in enumerate(clouds)]
        return _reconstruction(self._native().reconstruct_json(arrays, strict))

    def __repr__(self) -> str:
        w = "bundled" if self._weights is None else self._weights["name"]
        return f"sgnet.Registrar(weights={w!r}, method={self._settings['method']!r})"


def _reconstruction(text: str) -> dict:
    """The JSON of a reconstruction with its poses as arrays."""
    out = json.loads(text)
    out["poses"] = [None if p is None else np.asarray(p, dtype=np.float64) for p in out["poses"]]
    return out


def reconstruct(clouds: Any, strict: bool = False, **registrar: Any) -> dict:
    """Registers every pair of `clouds` ((N, 3) arrays; neighbours and loop candidates above 30
    scans), optimises a robust pose graph and returns {"poses": [4x4 array or None per scan, scan 0
    the map frame], "support": [{scan, support ("anchor", "loops", "bridge_only": it rests on a
    kept edge no loop checks, "unlinked"), placed, kept_edges, loop_edges, bridges, confidence}
    per scan], "edges": [{target, source, transform, confidence, method, status, line_process,
    bridge, origin, ...}], "unlinked": [scans nothing links], "scan_to_map": [{scan, source
    ("registration" for a weakly placed scan registered against the map, "rejected_edge" for a
    rival pose its rejected edges imply), current_confidence, found_confidence, moved, note}],
    "timings": {...}}. `strict`: scans that rest on one unchecked edge stay unplaced (None) rather
    than placed on it. Keyword arguments go to `Registrar` (e.g. method="fpfh")."""
    return Registrar(**registrar).reconstruct(clouds, strict)


def read_cloud(path: Union[str, "os.PathLike[str]"], drop_invalid: bool = False) -> np.ndarray:
    """Reads a point cloud file (PLY, PCD, NPY, .pth, KITTI .bin, XYZ/TXT/CSV) as (N, 3) float64."""
    return _sgnet.read_cloud(os.fspath(path), drop_invalid)
