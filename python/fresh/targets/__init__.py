"""Targets as data: mesh, materials, named landmarks, wireframe, distances and symmetries.

A target is one folder holding ``target.json`` and the mesh file it names::

    satty/
      target.json     name, units, materials, landmarks (with names), wireframe,
                      distances, symmetries, source
      mesh.npz        vertices_mm (V, 3) float32, triangles (T, 3) uint32,
                      triangle_material (T,) uint16 (indices into "materials")

The mesh may also be an STL, OBJ or PLY file (``"mesh": "my.stl"``) in ``units``
(``mm``, ``cm`` or ``m``; everything in ``target.json`` itself is in mm); an OBJ's ``g`` / ``usemtl`` groups pick materials through
``"material_groups": {"group": "material name"}``. Everything is in the mesh file's own
frame, never re-centred or re-oriented, so that a pose means the same in fresh and in
any other tool. The file format is documented in ``docs/targets.md``.

The shipped targets are the FRESH dataset's three objects: ``satty`` (the real label
file's CAD wireframe as its mesh and its 18 ``landmarks_3d``), ``cassini`` and ``soho``
(NASA's models at the printed size, with landmarks chosen as the paper describes).
``scripts/make_targets.py`` rebuilds their folders from the source files.

:func:`load` reads a shipped target by name or any target folder by path;
:meth:`Target.synth_target` gives the renderer's object; :func:`save` writes a folder.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any, Union

import numpy as np
import numpy.typing as npt

from fresh.exceptions import FreshValueError

__all__ = [
    "BUILTIN",
    "MATERIALS",
    "Material",
    "Target",
    "box_wireframe",
    "builtin_dir",
    "default_distances_mm",
    "load",
    "randomize_material",
    "save",
    "symmetric_errors",
    "triangulate_polygons",
]

PathLike = Union[str, "os.PathLike[str]"]
F64 = npt.NDArray[np.float64]

SCHEMA = 1
BUILTIN = ("satty", "cassini", "soho")
"""The shipped targets: the FRESH dataset's three objects."""
_UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


@dataclass(frozen=True)
class Material:
    """A surface: linear albedo (r, g, b), Blinn-Phong specular weight and exponent."""

    name: str
    albedo: tuple[float, float, float]
    specular: float
    shininess: float

    def values(self) -> tuple[float, float, float, float, float]:
        """(r, g, b, specular, shininess), what the renderer takes."""
        return (*self.albedo, self.specular, self.shininess)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "albedo": [float(c) for c in self.albedo],
            "specular": float(self.specular),
            "shininess": float(self.shininess),
        }

    @staticmethod
    def from_json(d: Any, where: str) -> Material:
        if isinstance(d, str):
            if d not in MATERIALS:
                raise FreshValueError(
                    f"{where}: unknown material {d!r} (expected one of {sorted(MATERIALS)} "
                    "or an object with name, albedo, specular, shininess)"
                )
            return MATERIALS[d]
        try:
            albedo = tuple(float(c) for c in d["albedo"])
            m = Material(str(d["name"]), albedo, float(d["specular"]), float(d["shininess"]))  # type: ignore[arg-type]
        except (KeyError, TypeError, ValueError) as e:
            raise FreshValueError(
                f"{where}: a material needs name, albedo [r, g, b], specular and shininess ({e})"
            ) from None
        vals = m.values()
        if len(albedo) != 3 or not all(math.isfinite(v) and v >= 0 for v in vals):
            raise FreshValueError(
                f"{where}: material {m.name!r} needs 3 finite, non-negative albedo values and non-negative specular and shininess, got {vals}"
            )
        return m


def randomize_material(m: Material, rng: np.random.Generator, strength: float = 1.0) -> Material:
    """A material drawn about ``m``: albedo scaled by ×exp(N(0, 0.35·s)) per channel and
    overall (clipped to [0.005, 0.95]), specular weight ×exp(N(0, 0.5·s)) (clipped to
    [0, 1.5]), shininess ×exp(N(0, 0.7·s)) (clipped to [2, 3000]), s = ``strength``.
    Training data drawn this way does not fit one renderer's idea of the paint."""
    a = np.asarray(m.albedo) * np.exp(rng.normal(0, 0.35 * strength, 3))
    a = np.clip(a * math.exp(rng.normal(0, 0.35 * strength)), 0.005, 0.95)
    spec = float(np.clip(m.specular * math.exp(rng.normal(0, 0.5 * strength)), 0.0, 1.5))
    shin = float(np.clip(m.shininess * math.exp(rng.normal(0, 0.7 * strength)), 2, 3000))
    return Material(m.name, (float(a[0]), float(a[1]), float(a[2])), spec, shin)


MATERIALS: dict[str, Material] = {
    # the renderer's named palette (fresh-render's `materials`)
    "plastic": Material("plastic", (0.55, 0.55, 0.55), 0.05, 10.0),
    "chrome": Material("chrome", (0.12, 0.12, 0.13), 1.0, 800.0),
    "solar_panel": Material("solar_panel", (0.04, 0.06, 0.18), 0.9, 400.0),
    "gold": Material("gold", (0.55, 0.40, 0.12), 0.5, 60.0),
    "black": Material("black", (0.03, 0.03, 0.03), 0.2, 40.0),
}
"""Named materials a target file may use by name."""


@dataclass(frozen=True, eq=False)
class Target:
    """A target: mesh, materials, landmarks, wireframe, distances, symmetries (mm, the
    mesh file's frame).

    ``symmetries`` lists landmark relabellings (permutations ``p``: landmark ``i`` looks
    like landmark ``p[i]`` under the object's symmetry) other than the identity;
    ``distances_mm`` the camera distance of the ``close`` and ``far`` classes."""

    name: str
    vertices_mm: F64
    triangles: npt.NDArray[np.int64]
    triangle_material: npt.NDArray[np.int64]
    materials: tuple[Material, ...]
    landmarks_mm: F64
    landmark_names: tuple[str, ...]
    wireframe_points_mm: F64
    wireframe_faces: tuple[tuple[int, ...], ...]
    distances_mm: dict[str, float]
    symmetries: tuple[tuple[int, ...], ...] = ()
    source: str = ""
    description: str = ""
    path: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def num_landmarks(self) -> int:
        return len(self.landmarks_mm)

    def extent_mm(self) -> F64:
        """Extent of the mesh along x, y, z (mm)."""
        return np.asarray(self.vertices_mm.max(0) - self.vertices_mm.min(0), dtype=np.float64)

    def with_materials(self, materials: Sequence[Material]) -> Target:
        """The same target with another palette (same count, same order)."""
        if len(materials) != len(self.materials):
            raise FreshValueError(
                f"{self.name}: expected {len(self.materials)} materials, got {len(materials)}"
            )
        return replace(self, materials=tuple(materials))

    def randomized_materials(self, rng: np.random.Generator, strength: float = 1.0) -> Target:
        """A copy whose materials are drawn about the target's own
        (:func:`randomize_material`)."""
        return self.with_materials([randomize_material(m, rng, strength) for m in self.materials])

    def synth_target(self, name: str | None = None) -> Any:
        """The renderer's object (:class:`fresh._fresh.SynthTarget`)."""
        from fresh import _fresh

        return _fresh.SynthTarget.from_mesh(
            name if name is not None else self.name,
            self.vertices_mm,
            self.triangles,
            self.landmarks_mm,
            wireframe_points_mm=self.wireframe_points_mm,
            wireframe_faces=[list(f) for f in self.wireframe_faces],
            triangle_material=self.triangle_material,
            materials=[m.values() for m in self.materials],
        )

    def to_json(self, mesh_file: str = "mesh.npz") -> dict[str, Any]:
        """The ``target.json`` object (the mesh goes to ``mesh_file``)."""
        return {
            "schema": SCHEMA,
            "name": self.name,
            "units": "mm",
            "description": self.description,
            "source": self.source,
            "mesh": mesh_file,
            "materials": [m.to_json() for m in self.materials],
            "landmarks": [
                {"name": n, "xyz_mm": [float(c) for c in p]}
                for n, p in zip(self.landmark_names, self.landmarks_mm, strict=True)
            ],
            "wireframe": {
                "points_mm": [[float(c) for c in p] for p in self.wireframe_points_mm],
                "faces": [list(f) for f in self.wireframe_faces],
            },
            "distances_mm": {k: float(v) for k, v in self.distances_mm.items()},
            "symmetries": [list(p) for p in self.symmetries],
        }


def _validate(t: Target) -> None:
    def bad(msg: str) -> FreshValueError:
        return FreshValueError(f"target {t.name!r}: {msg}")

    if not t.name or not t.name.strip() or "/" in t.name:
        raise bad("the name must be non-empty and contain no '/'")
    v, tri = t.vertices_mm, t.triangles
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise bad(f"vertices_mm must have shape (V >= 3, 3), got {v.shape}")
    if not np.isfinite(v).all():
        raise bad("the mesh has non-finite vertex coordinates")
    if tri.ndim != 2 or tri.shape[1] != 3 or len(tri) == 0:
        raise bad(f"triangles must have shape (T >= 1, 3), got {tri.shape}")
    if tri.min() < 0 or tri.max() >= len(v):
        raise bad(f"a triangle index is out of range (have {len(v)} vertices)")
    if t.triangle_material.shape != (len(tri),):
        raise bad(
            f"triangle_material must have shape ({len(tri)},), got {t.triangle_material.shape}"
        )
    if not t.materials:
        raise bad("no materials")
    if t.triangle_material.min() < 0 or t.triangle_material.max() >= len(t.materials):
        raise bad(f"a triangle's material index is out of range (have {len(t.materials)})")
    lm = t.landmarks_mm
    if lm.ndim != 2 or lm.shape[1] != 3 or len(lm) < 4:
        raise bad(f"landmarks must have shape (Z >= 4, 3), got {lm.shape}")
    if not np.isfinite(lm).all():
        raise bad("a landmark has a non-finite coordinate")
    if len(t.landmark_names) != len(lm):
        raise bad(f"{len(t.landmark_names)} landmark names for {len(lm)} landmarks")
    if len(set(t.landmark_names)) != len(t.landmark_names):
        raise bad("landmark names must be unique")
    w = t.wireframe_points_mm
    if w.ndim != 2 or w.shape[1] != 3 or not np.isfinite(w).all():
        raise bad(f"wireframe points must be finite with shape (W, 3), got {w.shape}")
    for f, face in enumerate(t.wireframe_faces):
        if any(i < 0 or i >= len(w) for i in face):
            raise bad(f"wireframe face {f} has a point index out of range (have {len(w)})")
    for k in ("close", "far"):
        d = t.distances_mm.get(k)
        if d is None or not (math.isfinite(d) and d > 0):
            raise bad(f"distances_mm needs a positive {k!r} distance, got {d!r}")
    z = len(lm)
    for s, p in enumerate(t.symmetries):
        if sorted(p) != list(range(z)):
            raise bad(f"symmetry {s} is not a permutation of the {z} landmarks")


# --------------------------------------------------------------------------------------
# polygons → triangles


def _newell_normal(p: F64) -> F64:
    q = np.roll(p, -1, axis=0)
    return np.array(
        [
            np.sum((p[:, 1] - q[:, 1]) * (p[:, 2] + q[:, 2])),
            np.sum((p[:, 2] - q[:, 2]) * (p[:, 0] + q[:, 0])),
            np.sum((p[:, 0] - q[:, 0]) * (p[:, 1] + q[:, 1])),
        ]
    )


def _ear_clip(xy: F64) -> list[tuple[int, int, int]] | None:
    """Ear clipping of a simple counter-clockwise polygon; ``None`` if it gets stuck
    (a self-intersecting or degenerate outline)."""
    idx = list(range(len(xy)))
    out: list[tuple[int, int, int]] = []

    def cross(o: F64, a: F64, b: F64) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    scale = float(np.ptp(xy, axis=0).max()) or 1.0
    eps = 1e-12 * scale * scale
    guard = 0
    while len(idx) > 3:
        guard += 1
        if guard > 4 * len(xy) * len(xy):
            return None
        found = False
        n = len(idx)
        for k in range(n):
            i0, i1, i2 = idx[(k - 1) % n], idx[k], idx[(k + 1) % n]
            a, b, c = xy[i0], xy[i1], xy[i2]
            if cross(a, b, c) <= eps:
                continue  # reflex or flat corner
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                p = xy[j]
                if cross(a, b, p) >= -eps and cross(b, c, p) >= -eps and cross(c, a, p) >= -eps:
                    inside = True
                    break
            if inside:
                continue
            out.append((i0, i1, i2))
            del idx[k]
            found = True
            break
        if not found:
            return None
    if len(idx) == 3:
        a, b, c = (xy[i] for i in idx)
        if cross(a, b, c) > eps:
            out.append((idx[0], idx[1], idx[2]))
    return out


def triangulate_polygons(
    points: npt.ArrayLike, faces: Iterable[Sequence[int]]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Triangles of closed polygons (lists of point indices, 3 or more, planar or
    nearly so, convex or not): ``(triangles (T, 3), face index of each triangle)``.

    Each polygon is projected onto the plane of its Newell normal and cut by ear
    clipping; repeated consecutive points are dropped first; a polygon ear clipping
    cannot cut (self-intersecting outline) is fanned from its first point; polygons
    of zero area give no triangles."""
    p = np.asarray(points, dtype=np.float64)
    tris: list[tuple[int, int, int]] = []
    owner: list[int] = []
    for f, face in enumerate(faces):
        ids: list[int] = []
        for i in face:
            i = int(i)
            if i < 0 or i >= len(p):
                raise FreshValueError(f"polygon {f}: point index {i} out of range (have {len(p)})")
            if not ids or np.linalg.norm(p[i] - p[ids[-1]]) > 1e-9:
                ids.append(i)
        while len(ids) > 1 and np.linalg.norm(p[ids[0]] - p[ids[-1]]) <= 1e-9:
            ids.pop()
        if len(ids) < 3:
            continue
        q = p[ids]
        n = _newell_normal(q)
        area2 = float(np.linalg.norm(n))
        scale = float(np.ptp(q, axis=0).max())
        if area2 <= 1e-9 * scale * scale:
            continue
        n /= area2
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        xy = np.stack([(q - q[0]) @ u, (q - q[0]) @ v], axis=1)  # counter-clockwise about n
        local = _ear_clip(xy)
        if local is None:
            local = [(0, k, k + 1) for k in range(1, len(ids) - 1)]
        for a, b, c in local:
            tris.append((ids[a], ids[b], ids[c]))
            owner.append(f)
    if not tris:
        raise FreshValueError("the polygons have no area: no triangles")
    return np.asarray(tris, dtype=np.int64), np.asarray(owner, dtype=np.int64)


# --------------------------------------------------------------------------------------
# symmetry


def symmetric_errors(
    pred_px: npt.ArrayLike, truth_px: npt.ArrayLike, symmetries: Sequence[Sequence[int]]
) -> tuple[F64, int]:
    """Per-landmark errors (px) under the relabelling that fits best: the identity or
    one of ``symmetries`` (permutations ``p``: landmark ``i`` looks like ``p[i]``),
    chosen by the median error. Returns ``(errors (Z,), index of the relabelling`` (0
    the identity, k the k-th symmetry ``+ 1``)``)``. ``pred_px`` and ``truth_px`` are
    (Z, 2)."""
    pred = np.asarray(pred_px, dtype=np.float64)
    truth = np.asarray(truth_px, dtype=np.float64)
    best = np.linalg.norm(pred - truth, axis=1)
    which = 0
    for k, perm in enumerate(symmetries, start=1):
        e = np.linalg.norm(pred - truth[np.asarray(perm)], axis=1)
        if np.median(e) < np.median(best):
            best, which = e, k
    return best, which


# --------------------------------------------------------------------------------------
# files


def builtin_dir(name: str) -> Path:
    """The folder of a shipped target."""
    return Path(__file__).resolve().parent / name


def _as_points(v: Any, what: str) -> F64:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise FreshValueError(f"{what}: expected a list of [x, y, z] points") from None
    if a.size == 0:
        return np.zeros((0, 3))
    if a.ndim != 2 or a.shape[1] != 3:
        raise FreshValueError(f"{what}: expected shape (N, 3), got {a.shape}")
    return a


def _read_mesh_file(
    path: Path, material_groups: dict[str, str], names: list[str]
) -> tuple[F64, npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(vertices, triangles, per-triangle material index) of the mesh a target names."""
    from fresh._mesh_io import read_mesh, read_obj_groups

    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                v = np.asarray(z["vertices_mm"], dtype=np.float64)
                t = np.asarray(z["triangles"], dtype=np.int64)
                tm = (
                    np.asarray(z["triangle_material"], dtype=np.int64)
                    if "triangle_material" in z
                    else np.zeros(len(t), np.int64)
                )
        except (OSError, KeyError, ValueError) as e:
            raise FreshValueError(
                f"{path}: expected an .npz with vertices_mm, triangles and triangle_material ({e})"
            ) from None
        return v, t, tm
    v, t = read_mesh(path)
    tm = np.zeros(len(t), np.int64)
    if material_groups:
        if path.suffix.lower() != ".obj":
            raise FreshValueError(f"{path}: material_groups need an OBJ mesh (its g/usemtl groups)")
        groups = read_obj_groups(path)
        for g, mat in material_groups.items():
            if mat not in names:
                raise FreshValueError(
                    f"{path}: material_groups maps {g!r} to unknown material {mat!r}"
                )
        lookup = {g: names.index(m) for g, m in material_groups.items()}
        tm = np.array([lookup.get(g, 0) for g in groups], dtype=np.int64)
    return v, t, tm


def load(target: str | PathLike) -> Target:
    """A shipped target by name (``satty``, ``cassini``, ``soho``), or a target folder
    (or its ``target.json``) by path. Errors name the file and the field."""
    if isinstance(target, str) and target in BUILTIN:
        return _load_builtin(target)
    p = Path(target)
    if p.is_dir():
        p = p / "target.json"
    if not p.is_file():
        raise FreshValueError(
            f"target: {str(target)!r} is neither a shipped target ({', '.join(BUILTIN)}) "
            "nor a target folder with target.json"
        )
    return _load_file(p)


@cache
def _load_builtin(name: str) -> Target:
    return _load_file(builtin_dir(name) / "target.json")


def _load_file(path: Path) -> Target:
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FreshValueError(f"{path}: cannot read the target file: {e}") from None
    if not isinstance(d, dict):
        raise FreshValueError(f"{path}: expected a JSON object")
    where = str(path)
    if int(d.get("schema", SCHEMA)) > SCHEMA:
        raise FreshValueError(
            f"{path}: schema {d['schema']} is newer than this fresh reads ({SCHEMA})"
        )
    for key in ("name", "mesh", "landmarks"):
        if key not in d:
            raise FreshValueError(f"{path}: missing field {key!r}")
    units = str(d.get("units", "mm"))
    if units not in _UNITS_TO_MM:
        raise FreshValueError(
            f"{path}: units: expected one of {sorted(_UNITS_TO_MM)}, got {units!r}"
        )
    to_mm = _UNITS_TO_MM[units]
    mats_json = d.get("materials") or ["plastic"]
    materials = tuple(
        Material.from_json(m, f"{where}: materials[{i}]") for i, m in enumerate(mats_json)
    )
    names = [m.name for m in materials]
    mesh_path = (path.parent / str(d["mesh"])).resolve()
    v, t, tm = _read_mesh_file(mesh_path, dict(d.get("material_groups") or {}), names)
    v = v * to_mm
    lms = d["landmarks"]
    if not isinstance(lms, list) or not lms:
        raise FreshValueError(f"{path}: landmarks: expected a list")
    pts, lnames = [], []
    for i, lm in enumerate(lms):
        if isinstance(lm, dict):
            pts.append(lm.get("xyz_mm", lm.get("xyz")))
            lnames.append(str(lm.get("name", f"L{i}")))
        else:
            pts.append(lm)
            lnames.append(f"L{i}")
    landmarks = _as_points(pts, f"{where}: landmarks")  # target.json is in mm
    wire = d.get("wireframe") or {}
    if wire:
        wp = _as_points(wire.get("points_mm", []), f"{where}: wireframe.points_mm")
        try:
            wf = tuple(tuple(int(i) for i in f) for f in wire.get("faces", []))
        except (TypeError, ValueError):
            raise FreshValueError(f"{where}: wireframe.faces: expected lists of indices") from None
    else:
        wp, wf = box_wireframe(v)
    dist = d.get("distances_mm")
    if dist is None:
        dist = default_distances_mm(v)
    try:
        distances = {  # always millimetres
            str(k): float(x) for k, x in dict(dist).items()
        }
        sym = tuple(tuple(int(i) for i in s) for s in d.get("symmetries", []))
    except (TypeError, ValueError) as e:
        raise FreshValueError(f"{where}: distances_mm / symmetries: {e}") from None
    return Target(
        name=str(d["name"]),
        vertices_mm=v,
        triangles=t,
        triangle_material=tm,
        materials=materials,
        landmarks_mm=landmarks,
        landmark_names=tuple(lnames),
        wireframe_points_mm=wp,
        wireframe_faces=wf,
        distances_mm=distances,
        symmetries=sym,
        source=str(d.get("source", "")),
        description=str(d.get("description", "")),
        path=path.parent,
    )


def box_wireframe(v: npt.ArrayLike) -> tuple[F64, tuple[tuple[int, ...], ...]]:
    """The axis-aligned bounding box of ``v`` as a wireframe (8 points, 6 quads)."""
    p = np.asarray(v, dtype=np.float64)
    lo, hi = p.min(axis=0), p.max(axis=0)
    pts = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
    faces = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
    return pts, faces


def default_distances_mm(vertices_mm: npt.ArrayLike) -> dict[str, float]:
    """Close / far distances for a target without its own: the mesh's bounding sphere
    about the model origin spans 80 % of the FRESH image height at ``close`` (at least
    2.5 radii away), ``far`` is 1.5 × that."""
    v = np.asarray(vertices_mm, dtype=np.float64)
    r = float(np.linalg.norm(v, axis=1).max())
    f_px, height = 1289.07, 720.0
    close = max(f_px * 2.0 * r / (0.8 * height), 2.5 * r)
    return {"close": round(close, 1), "far": round(1.5 * close, 1)}


def save(target: Target, folder: PathLike) -> Path:
    """Writes ``folder/target.json`` and ``folder/mesh.npz``; returns the folder."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out / "mesh.npz",
        vertices_mm=target.vertices_mm.astype(np.float32),
        triangles=target.triangles.astype(np.uint32),
        triangle_material=target.triangle_material.astype(np.uint16),
    )
    (out / "target.json").write_text(json.dumps(target.to_json(), indent=1) + "\n")
    return out
