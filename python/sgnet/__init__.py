"""Point cloud registration: SGNet on a GeoTransformer-exact core, computed in Rust.

>>> import sgnet
>>> reg = sgnet.Registrar()                  # the bundled weights and their configuration
>>> res = reg.register(src, tgt)             # (N, 3) arrays; src moves into tgt's frame
>>> res.transform, res.confidence, res.status
"""

from __future__ import annotations

from typing import Any, Optional, Tuple, Union
import json
import os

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
        if weights is not None:
            weights = os.fspath(weights)
            if not os.path.exists(weights):
                raise FileNotFoundError(f"{weights}: no such checkpoint file")
        self._inner = _sgnet.Registrar(
            weights, config, refine, backend, scale, min_confidence, method, estimator, normals
        )

    @property
    def config(self) -> str:
        """The configuration's name, e.g. "sgnet-small"."""
        return self._inner.config

    def register(self, src: Any, tgt: Any) -> RegistrationResult:
        """The pose mapping `src` into `tgt`'s frame; both (N, 3) arrays. Releases the GIL."""
        return self._inner.register(_points(src, "src"), _points(tgt, "tgt"))

    def reconstruct(self, clouds: Any) -> dict:
        """Many scans to one map (see `sgnet.reconstruct`) with this registrar's method."""
        arrays = [_points(c, f"clouds[{k}]") for k, c in enumerate(clouds)]
        out = json.loads(self._inner.reconstruct_json(arrays))
        out["poses"] = [None if p is None else np.asarray(p, dtype=np.float64) for p in out["poses"]]
        return out

    def __repr__(self) -> str:
        return f"sgnet.Registrar(config={self.config!r})"


def reconstruct(clouds: Any, **registrar: Any) -> dict:
    """Registers every pair of `clouds` ((N, 3) arrays; neighbours and loop candidates above 30
    scans), optimises a robust pose graph and returns {"poses": [4x4 array or None per scan, scan 0
    the map frame], "edges": [{target, source, transform, confidence, method, status, line_process,
    bridge, origin, ...}], "unlinked": [scans nothing links], "scan_to_map": [{scan, source
    ("registration" for a weakly placed scan registered against the map, "rejected_edge" for a
    rival pose its rejected edges imply), current_confidence, found_confidence, moved, note}],
    "timings": {...}}. Keyword arguments go to
    `Registrar` (e.g. method="fpfh")."""
    return Registrar(**registrar).reconstruct(clouds)


def read_cloud(path: Union[str, "os.PathLike[str]"], drop_invalid: bool = False) -> np.ndarray:
    """Reads a point cloud file (PLY, PCD, NPY, .pth, KITTI .bin, XYZ/TXT/CSV) as (N, 3) float64."""
    return _sgnet.read_cloud(os.fspath(path), drop_invalid)
