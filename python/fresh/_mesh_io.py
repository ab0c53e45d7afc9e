"""Small triangle-mesh and landmark readers (plain Python + NumPy, no extra packages).

:func:`read_mesh` reads STL (ASCII and binary), OBJ (``v`` / ``f`` lines, polygons
fan-triangulated, negative indices allowed) and PLY (ASCII, binary little- and
big-endian; the ``vertex`` element's x, y, z and the ``face`` element's index list).
:func:`read_landmarks` reads (N, 3) points from a ``.npy``, ``.json`` or ``.csv`` /
``.txt`` file. Errors are :class:`fresh.exceptions.FreshValueError` naming the file.
"""

from __future__ import annotations

import json
import os
import re
import struct
from pathlib import Path
from typing import Any, Union

import numpy as np
import numpy.typing as npt

from fresh.exceptions import FreshValueError

PathLike = Union[str, "os.PathLike[str]"]
Vertices = npt.NDArray[np.float64]
Triangles = npt.NDArray[np.int64]

__all__ = ["MESH_SUFFIXES", "read_landmarks", "read_mesh", "read_obj_groups"]

MESH_SUFFIXES = (".stl", ".obj", ".ply")


def read_mesh(path: PathLike) -> tuple[Vertices, Triangles]:
    """Reads a triangle mesh: ``(vertices (V, 3) float64, triangles (T, 3) int64)``.

    The format is chosen by the suffix (``.stl``, ``.obj``, ``.ply``). STL vertices
    are merged where their coordinates are identical (first-seen order).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise FreshValueError(f"{p}: unknown mesh format {suffix!r} (expected .stl, .obj or .ply)")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise FreshValueError(f"{p}: cannot read the mesh: {e}") from e
    try:
        if suffix == ".stl":
            v, t = _read_stl(data)
        elif suffix == ".obj":
            v, t = _read_obj(data.decode("utf-8", errors="replace"))
        else:
            v, t = _read_ply(data)
    except FreshValueError as e:
        raise FreshValueError(f"{p}: {e}") from None
    except (ValueError, IndexError, struct.error, UnicodeDecodeError) as e:
        raise FreshValueError(f"{p}: malformed {suffix[1:].upper()} file: {e}") from None
    if len(t) == 0:
        raise FreshValueError(f"{p}: the mesh has no triangles")
    if t.min() < 0 or t.max() >= len(v):
        raise FreshValueError(
            f"{p}: triangle vertex index out of range: indices span "
            f"[{int(t.min())}, {int(t.max())}] but there are {len(v)} vertices"
        )
    if not np.all(np.isfinite(v)):
        raise FreshValueError(f"{p}: the mesh has non-finite vertex coordinates")
    return v, t


def _merge(corners: npt.NDArray[np.float64]) -> tuple[Vertices, Triangles]:
    """(T, 3, 3) triangle corners → shared vertices (first-seen order) and indices."""
    flat = corners.reshape(-1, 3)
    if len(flat) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    uniq, first, inverse = np.unique(flat, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return uniq[order].astype(np.float64), rank[inverse.reshape(-1)].reshape(-1, 3)


def _read_stl(data: bytes) -> tuple[Vertices, Triangles]:
    if len(data) >= 84:
        (n,) = struct.unpack_from("<I", data, 80)
        if len(data) == 84 + 50 * n:
            rec = np.dtype(
                [("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")], align=False
            )
            tri = np.frombuffer(data, dtype=rec, count=n, offset=84)
            return _merge(tri["v"].astype(np.float64))
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise FreshValueError("neither a binary STL (size mismatch) nor an ASCII STL ('solid')")
    num = r"([-+0-9.eEinfaINFA]+)"
    xyz = re.findall(rf"vertex\s+{num}\s+{num}\s+{num}", text)
    if len(xyz) % 3:
        raise FreshValueError(f"ASCII STL: {len(xyz)} vertices is not a multiple of 3")
    corners = np.array(xyz, dtype=np.float64).reshape(-1, 3, 3)
    return _merge(corners)


def _read_obj(text: str) -> tuple[Vertices, Triangles]:
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        if parts[0] == "v":
            if len(parts) < 4:
                raise FreshValueError(f"line {lineno}: a vertex needs x y z")
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx: list[int] = []
            for tok in parts[1:]:
                i = int(tok.split("/", 1)[0])
                if i == 0:
                    raise FreshValueError(f"line {lineno}: OBJ indices start at 1, got 0")
                idx.append(i - 1 if i > 0 else len(verts) + i)
            if len(idx) < 3:
                raise FreshValueError(f"line {lineno}: a face needs at least 3 vertices")
            for k in range(1, len(idx) - 1):
                tris.append((idx[0], idx[k], idx[k + 1]))
    v = np.array(verts, dtype=np.float64).reshape(-1, 3)
    t = np.array(tris, dtype=np.int64).reshape(-1, 3)
    return v, t


def read_obj_groups(path: PathLike) -> list[str]:
    """The group of each triangle of an OBJ file, in :func:`read_mesh`'s order: the
    latest ``usemtl`` name if the file has any, else the latest ``g`` name ("" before
    the first)."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise FreshValueError(f"{p}: cannot read the mesh: {e}") from e
    use_mtl = re.search(r"^\s*usemtl\s", text, flags=re.M) is not None
    key = "usemtl" if use_mtl else "g"
    group = ""
    out: list[str] = []
    for line in text.splitlines():
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        if parts[0] == key:
            group = " ".join(parts[1:])
        elif parts[0] == "f":
            out += [group] * max(0, len(parts) - 3)
    return out


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def _ply_type(name: str) -> str:
    try:
        return _PLY_TYPES[name]
    except KeyError:
        raise FreshValueError(f"PLY: unknown property type {name!r}") from None


def _read_ply(data: bytes) -> tuple[Vertices, Triangles]:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise FreshValueError("not a PLY file (no 'ply' magic or 'end_header')")
    nl = data.find(b"\n", end)
    body_at = len(data) if nl < 0 else nl + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = ""
    # Elements: (name, count, [(prop name, type | None, (count type, item type) | None)])
    elements: list[tuple[str, int, list[tuple[str, str, tuple[str, str] | None]]]] = []
    for line in header[1:]:
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property":
            if not elements:
                raise FreshValueError("PLY: property before any element")
            if w[1] == "list":
                elements[-1][2].append((w[4], "", (_ply_type(w[2]), _ply_type(w[3]))))
            else:
                elements[-1][2].append((w[2], _ply_type(w[1]), None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FreshValueError(f"PLY: unsupported format {fmt!r}")
    vertices: Vertices | None = None
    faces: list[list[int]] | Triangles = []
    if fmt == "ascii":
        tokens = data[body_at:].decode("ascii", errors="replace").split()
        pos = 0
        for name, count, props in elements:
            rows: list[list[float]] = []
            lists: list[list[int]] = []
            for _ in range(count):
                row: list[float] = []
                for _pname, _ptype, lt in props:
                    if lt is None:
                        row.append(float(tokens[pos]))
                        pos += 1
                    else:
                        k = int(tokens[pos])
                        lists.append([int(x) for x in tokens[pos + 1 : pos + 1 + k]])
                        pos += 1 + k
                rows.append(row)
            if name == "vertex":
                vertices = _ply_xyz(props, np.array(rows, dtype=np.float64).reshape(count, -1))
            elif name == "face":
                faces = lists
    else:
        bo = "<" if fmt == "binary_little_endian" else ">"
        pos = body_at
        for name, count, props in elements:
            if all(lt is None for _, _, lt in props):
                dt = np.dtype([(pn, bo + pt) for pn, pt, _ in props])
                arr = np.frombuffer(data, dtype=dt, count=count, offset=pos)
                pos += dt.itemsize * count
                if name == "vertex":
                    cols = np.stack(
                        [arr[pn].astype(np.float64) for pn, _, _ in props], axis=1
                    ).reshape(count, -1)
                    vertices = _ply_xyz(props, cols)
                continue
            lists_b: list[list[int]] = []
            for _ in range(count):
                for _pname, ptype, lt in props:
                    if lt is None:
                        pos += np.dtype(ptype).itemsize
                        continue
                    ct, it = np.dtype(bo + lt[0]), np.dtype(bo + lt[1])
                    k = int(np.frombuffer(data, dtype=ct, count=1, offset=pos)[0])
                    pos += ct.itemsize
                    vals = np.frombuffer(data, dtype=it, count=k, offset=pos)
                    pos += it.itemsize * k
                    lists_b.append([int(x) for x in vals])
            if name == "face":
                faces = lists_b
    if vertices is None:
        raise FreshValueError("PLY: no 'vertex' element")
    tris: list[tuple[int, int, int]] = []
    for f in faces:
        if len(f) < 3:
            raise FreshValueError(f"PLY: a face with {len(f)} vertices")
        for k in range(1, len(f) - 1):
            tris.append((int(f[0]), int(f[k]), int(f[k + 1])))
    return vertices, np.array(tris, dtype=np.int64).reshape(-1, 3)


def _ply_xyz(props: list[tuple[str, str, tuple[str, str] | None]], cols: Any) -> Vertices:
    names = [pn for pn, _, lt in props if lt is None]
    try:
        idx = [names.index(c) for c in ("x", "y", "z")]
    except ValueError:
        raise FreshValueError("PLY: the vertex element lacks x, y or z") from None
    return np.ascontiguousarray(cols[:, idx], dtype=np.float64)


def read_landmarks(source: PathLike | npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(N, 3) float64 landmarks from an array-like or a file.

    Files: ``.npy``; ``.json`` (a list of [x, y, z], or an object with
    ``landmarks_3d`` or ``landmarks``); ``.csv`` / ``.txt`` (x, y, z per line, commas
    or whitespace, an optional header line).
    """
    if isinstance(source, (str, os.PathLike)):
        p = Path(source)
        suffix = p.suffix.lower()
        try:
            if suffix == ".npy":
                arr: Any = np.load(p, allow_pickle=False)
            elif suffix == ".json":
                obj = json.loads(p.read_text(encoding="utf-8"))
                if isinstance(obj, dict):
                    for key in ("landmarks_3d", "landmarks"):
                        if key in obj:
                            obj = obj[key]
                            break
                    else:
                        raise FreshValueError(
                            f"{p}: expected a list of points or a 'landmarks_3d' key"
                        )
                arr = obj
            elif suffix in (".csv", ".txt"):
                text = p.read_text(encoding="utf-8")
                rows = [
                    r.replace(",", " ").split()
                    for r in text.splitlines()
                    if r.strip() and not r.lstrip().startswith("#")
                ]
                if rows and not _numeric(rows[0]):
                    rows = rows[1:]
                arr = [[float(x) for x in r] for r in rows]
            else:
                raise FreshValueError(
                    f"{p}: unknown landmark format {suffix!r} (expected .npy, .json or .csv)"
                )
        except OSError as e:
            raise FreshValueError(f"{p}: cannot read landmarks: {e}") from e
        except ValueError as e:
            if isinstance(e, FreshValueError):
                raise
            raise FreshValueError(f"{p}: malformed landmarks: {e}") from None
        where = str(p)
    else:
        arr, where = source, "landmarks"
    try:
        pts = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise FreshValueError(f"{where}: not an (N, 3) array of numbers: {e}") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise FreshValueError(f"{where}: expected shape (N, 3), got {pts.shape}")
    return pts


def _numeric(row: list[str]) -> bool:
    try:
        [float(x) for x in row]
    except ValueError:
        return False
    return True
