"""Minimal PLY reading/writing shared by the scripts in this folder (numpy only).

read_ply(path or bytes) -> dict element name -> dict property name -> numpy array (list properties give a
Python list of arrays). Handles `ascii`, `binary_little_endian` and `binary_big_endian`, scalar and
list properties, and `comment`/`obj_info` lines.

read_xyz(path) -> (N, 3) float64 array of the vertex x, y, z.

write_xyz_ply(path, points) writes the repository's pairs-folder format: binary little-endian,
`float x, y, z` only, header exactly
    ply / format binary_little_endian 1.0 / element vertex N /
    property float x / property float y / property float z / end_header
written to a temporary file beside `path` and renamed into place (never a partial file).
"""

import io
import os
import tempfile

import numpy as np

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _parse_header(f):
    first = f.readline()
    if first.strip() != b"ply":
        raise ValueError("not a PLY file (no 'ply' magic)")
    fmt = None
    elements = []  # [name, count, [(prop, dtype) or (prop, ("list", count_dtype, item_dtype))]]
    while True:
        line = f.readline()
        if not line:
            raise ValueError("PLY header has no end_header")
        words = line.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        if words[0] == "format":
            fmt = words[1]
            if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise ValueError(f"unknown PLY format {fmt!r}")
        elif words[0] == "element":
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property":
            if not elements:
                raise ValueError("PLY property before any element")
            if words[1] == "list":
                elements[-1][2].append((words[4], ("list", _TYPES[words[2]], _TYPES[words[3]])))
            else:
                elements[-1][2].append((words[2], _TYPES[words[1]]))
        else:
            raise ValueError(f"unexpected PLY header line {line!r}")
    if fmt is None:
        raise ValueError("PLY header has no format line")
    return fmt, elements


def read_ply(source):
    """source: a path, or the file's bytes."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        f = io.BytesIO(bytes(source))
        fmt, elements = _parse_header(f)
        body = f.read()
    else:
        with open(source, "rb") as f:
            fmt, elements = _parse_header(f)
            body = f.read()
    out = {}
    if fmt == "ascii":
        tokens = body.split()
        pos = 0
        for name, count, props in elements:
            cols = {p: [] for p, _ in props}
            for _ in range(count):
                for p, t in props:
                    if isinstance(t, tuple):
                        n = int(tokens[pos])
                        cols[p].append(np.array(tokens[pos + 1:pos + 1 + n], dtype=t[2]))
                        pos += 1 + n
                    else:
                        cols[p].append(tokens[pos])
                        pos += 1
            out[name] = {
                p: (cols[p] if isinstance(t, tuple) else np.array(cols[p], dtype=t)) for p, t in props
            }
        return out
    order = "<" if fmt == "binary_little_endian" else ">"
    pos = 0
    for name, count, props in elements:
        if all(not isinstance(t, tuple) for _, t in props):
            dt = np.dtype([(p, order + t) for p, t in props])
            need = dt.itemsize * count
            if pos + need > len(body):
                raise ValueError(f"PLY body too short for element {name!r}")
            rec = np.frombuffer(body, dtype=dt, count=count, offset=pos)
            pos += need
            out[name] = {p: rec[p].astype(rec[p].dtype.newbyteorder("=")) for p, _ in props}
        else:  # rows with list properties: walk them one by one
            cols = {p: [] for p, _ in props}
            for _ in range(count):
                for p, t in props:
                    if isinstance(t, tuple):
                        cdt = np.dtype(order + t[1])
                        n = int(np.frombuffer(body, dtype=cdt, count=1, offset=pos)[0])
                        pos += cdt.itemsize
                        idt = np.dtype(order + t[2])
                        cols[p].append(np.frombuffer(body, dtype=idt, count=n, offset=pos).copy())
                        pos += idt.itemsize * n
                    else:
                        sdt = np.dtype(order + t)
                        cols[p].append(np.frombuffer(body, dtype=sdt, count=1, offset=pos)[0])
                        pos += sdt.itemsize
            out[name] = {
                p: (cols[p] if isinstance(t, tuple) else np.array(cols[p], dtype=t)) for p, t in props
            }
    return out


def read_xyz(path):
    v = read_ply(path)["vertex"]
    return np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)


def xyz_ply_bytes(points):
    pts = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(pts)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    return header.encode("ascii") + pts.tobytes()


def atomic_write(path, data):
    """Write bytes (or str, as UTF-8) to a temp file in the same folder, then rename over path."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=d)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_xyz_ply(path, points):
    atomic_write(path, xyz_ply_bytes(points))


def format_matrix(T):
    """4x4 row-major, 17 significant digits, one row a line (the gt.txt format)."""
    return "".join(" ".join(f"{float(x):.17g}" for x in row) + "\n" for row in np.asarray(T))


def read_matrix(path):
    T = np.loadtxt(path, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{path}: expected a 4x4 matrix, got shape {T.shape}")
    return T
