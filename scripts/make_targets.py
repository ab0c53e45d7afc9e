#!/usr/bin/env python3
"""Builds the shipped target folders (python/fresh/targets/{satty,cassini,soho}) from
the source files in the shared data folder, so that anyone can regenerate them:

    python scripts/make_targets.py [--data ../shared/data] [--out python/fresh/targets]
    python scripts/make_targets.py --check        # rebuild in memory, compare with the shipped

- satty: the real FRESH label file (fresh-labels/satty-4-far/test.json): its
  wireframe_points / wireframe_faces (508 points, 262 polygons of 3 to 32 vertices)
  triangulated as the mesh and kept as the wireframe, its 18 landmarks_3d as the
  landmarks. Materials after the paper's mock-up: the top plate's upper face is the
  printed solar-panel texture under glossy film, the small attached parts liquid chrome,
  the printed body grey plastic.
- cassini: meshes/cassini-mm.stl with the 18 landmarks of
  python/fresh/targets/cassini/landmarks.json (chosen the paper's way: corners and
  pronounced structures); regions by geometry (dish and boom chrome, the body's
  blankets gold).
- soho: meshes/soho-mm.obj with its material groups, the 26 landmarks of
  python/fresh/targets/soho/landmarks.json and its two-fold symmetry.

The landmark files are the inputs chosen by hand (with the helper functions below that
snap a chosen point to the mesh); this script only assembles them with the meshes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
try:  # the installed package (a wheel, pip install .) has the compiled extension
    import fresh  # noqa: F401
except ImportError:  # not installed: the source tree's python/, extension built in place
    sys.path.insert(0, str(REPO / "python"))

from fresh import targets  # noqa: E402
from fresh._mesh_io import read_mesh, read_obj_groups  # noqa: E402

M = targets.MATERIALS


def _newell(p: np.ndarray) -> np.ndarray:
    q = np.roll(p, -1, axis=0)
    return np.array(
        [
            np.sum((p[:, 1] - q[:, 1]) * (p[:, 2] + q[:, 2])),
            np.sum((p[:, 2] - q[:, 2]) * (p[:, 0] + q[:, 0])),
            np.sum((p[:, 0] - q[:, 0]) * (p[:, 1] + q[:, 1])),
        ]
    )


def satty(data: Path) -> targets.Target:
    lab = json.loads((data / "fresh-labels" / "satty-4-far" / "test.json").read_text())
    pts = np.asarray(lab["wireframe_points"], dtype=np.float64)
    faces = [tuple(int(i) for i in f) for f in lab["wireframe_faces"]]
    lm = np.asarray(lab["landmarks_3d"], dtype=np.float64)
    tris, owner = targets.triangulate_polygons(pts, faces)
    # materials per polygon: 0 plastic body, 1 solar panel (the top plate's upper face),
    # 2 chrome (the small attached parts: every polygon off the bus box and top plate)
    top_z = pts[:, 2].max()
    bus_lo, bus_hi = np.array([-30.3, -31.0, 0.3]), np.array([38.9, 38.1, 28.5])
    plate_lo, plate_hi = np.array([-34.0, -31.0, 26.9]), np.array([42.9, 52.5, 34.0])
    face_mat = []
    for f in faces:
        q = pts[list(f)]
        n = _newell(q)
        area = np.linalg.norm(n) / 2
        nz = abs(n[2]) / max(2 * area, 1e-12)

        def on(lo: np.ndarray, hi: np.ndarray, q: np.ndarray = q) -> bool:
            return bool(np.all(q >= lo - 0.3) and np.all(q <= hi + 0.3))

        if area > 1000 and nz > 0.99 and q[:, 2].min() > top_z - 1.0:
            face_mat.append(1)
        elif (on(bus_lo, bus_hi) or on(plate_lo, plate_hi)) and area > 300:
            face_mat.append(0)
        else:
            face_mat.append(2)
    tm = np.asarray(face_mat, dtype=np.int64)[owner]
    names = []
    for i, p in enumerate(lm):
        sx = "+x" if p[0] > 5 else "-x"
        sy = "+y" if p[1] > 5 else "-y"
        if p[2] > 33.0:
            names.append(f"panel-corner{sx}{sy}")
        elif p[2] < 1.0:
            names.append(f"bus-bottom-corner{sx}{sy}")
        else:
            names.append(f"feature-{i:02d}")
    return targets.Target(
        name="satty",
        vertices_mm=pts,
        triangles=tris,
        triangle_material=tm,
        materials=(M["plastic"], M["solar_panel"], M["chrome"]),
        landmarks_mm=lm,
        landmark_names=tuple(names),
        wireframe_points_mm=pts,
        wireframe_faces=tuple(faces),
        # the paper: Satty ≈ 0.3 m (close) and ≈ 0.7 m (far)
        distances_mm={"close": 300.0, "far": 700.0},
        source="FRESH dataset label file satty-4-far/test.json (corrected labels): "
        "wireframe_points/wireframe_faces as the mesh, landmarks_3d as the landmarks",
        description="Satty, the FRESH paper's custom 3D-printed satellite mock-up",
    )


def _landmark_file(out: Path, name: str) -> tuple[np.ndarray, tuple[str, ...], list[list[int]]]:
    d = json.loads((out / name / "landmarks.json").read_text())
    pts = np.asarray([lm["xyz_mm"] for lm in d["landmarks"]], dtype=np.float64)
    names = tuple(str(lm["name"]) for lm in d["landmarks"])
    return pts, names, [list(map(int, s)) for s in d.get("symmetries", [])]


def _feature_wireframe(v: np.ndarray, t: np.ndarray, angle_deg: float, max_edges: int):
    """Sharp edges of a mesh (dihedral angle above ``angle_deg`` or open edges), longest
    first, at most ``max_edges``, as 2-point wireframe faces."""
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    edges: dict[tuple[int, int], list[int]] = {}
    for k, tri in enumerate(t):
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            edges.setdefault((min(a, b), max(a, b)), []).append(k)
    cos = np.cos(np.radians(angle_deg))
    sharp = []
    for (a, b), ts in edges.items():
        if len(ts) == 2 and abs(float(n[ts[0]] @ n[ts[1]])) > cos:
            continue
        sharp.append((float(np.linalg.norm(v[a] - v[b])), a, b))
    sharp.sort(reverse=True)
    sharp = sharp[:max_edges]
    used = sorted({i for _, a, b in sharp for i in (a, b)})
    remap = {old: new for new, old in enumerate(used)}
    return v[used], tuple((remap[a], remap[b]) for _, a, b in sharp)


def _nasa_target(
    name: str,
    out: Path,
    v: np.ndarray,
    t: np.ndarray,
    tm: np.ndarray,
    materials: tuple[targets.Material, ...],
    *,
    source: str,
    description: str,
) -> targets.Target:
    """A target of one of NASA's meshes: its landmark file, a sharp-edge wireframe and
    the paper's Cassini / SOHO distances (0.8 / 1.2 m)."""
    lm, names, sym = _landmark_file(out, name)
    wp, wf = _feature_wireframe(v, t, 35.0, 900)
    return targets.Target(
        name=name,
        vertices_mm=v,
        triangles=t,
        triangle_material=tm,
        materials=materials,
        landmarks_mm=lm,
        landmark_names=names,
        wireframe_points_mm=wp,
        wireframe_faces=wf,
        distances_mm={"close": 800.0, "far": 1200.0},
        symmetries=tuple(tuple(s) for s in sym),
        source=source,
        description=description,
    )


def cassini(data: Path, out: Path) -> targets.Target:
    v, t = read_mesh(data / "meshes" / "cassini-mm.stl")
    c = v[t].mean(axis=1)
    # regions: 0 chrome (the high-gain dish above the bus, the magnetometer boom, the
    # RTGs and thrusters), 1 gold (the bus's thermal blankets), 2 black (the engine
    # nozzles' insides are not modelled: the lower equipment module)
    z_dish = np.quantile(v[:, 2], 0.80)
    r_xy = np.hypot(c[:, 0] - np.median(v[:, 0]), c[:, 1] - np.median(v[:, 1]))
    gold = (c[:, 2] < z_dish) & (r_xy < 45.0) & (np.abs(c[:, 1]) < 60.0)
    tm = np.where(gold, 1, 0).astype(np.int64)
    return _nasa_target(
        "cassini",
        out,
        v,
        t,
        tm,
        (M["chrome"], M["gold"]),
        source="NASA 3D Resources, Cassini (NASA/JPL-Caltech VTAD) printable model at the "
        "printed size (meshes/cassini-mm.stl); landmarks chosen for fresh",
        description="Cassini, NASA's printable model as 3D-printed for the FRESH dataset",
    )


SOHO_GROUPS = {
    "solar": "solar_panel",
    "SolarFaces": "solar_panel",
    "darkblue": "solar_panel",
    "gold": "gold",
    "black": "black",
    "saBlack": "black",
    "darkGrey": "black",
}


def soho(data: Path, out: Path) -> targets.Target:
    path = data / "meshes" / "soho-mm.obj"
    v, t = read_mesh(path)
    groups = read_obj_groups(path)
    mats = (M["chrome"], M["solar_panel"], M["gold"], M["black"])
    names_m = [m.name for m in mats]
    tm = np.zeros(len(t), np.int64)
    for k, g in enumerate(groups):
        for key, mat in SOHO_GROUPS.items():
            if key in g:
                tm[k] = names_m.index(mat)
                break
    return _nasa_target(
        "soho",
        out,
        v,
        t,
        tm,
        mats,
        source="NASA 3D Resources, Solar and Heliospheric Observatory model at the printed "
        "size (meshes/soho-mm.obj, its material groups); landmarks chosen for fresh",
        description="SOHO, NASA's model as 3D-printed for the FRESH dataset",
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=REPO / "python" / "fresh" / "targets")
    ap.add_argument("--only", nargs="*", default=list(targets.BUILTIN))
    ap.add_argument("--check", action="store_true", help="compare with the shipped folders")
    args = ap.parse_args()
    builders = {
        "satty": lambda: satty(args.data),
        "cassini": lambda: cassini(args.data, args.out),
        "soho": lambda: soho(args.data, args.out),
    }
    bad = 0
    for name in args.only:
        tgt = builders[name]()
        if args.check:
            shipped = targets.load(args.out / name)
            same = (
                np.allclose(shipped.vertices_mm, tgt.vertices_mm, atol=1e-4)
                and np.array_equal(shipped.triangles, tgt.triangles)
                and np.array_equal(shipped.triangle_material, tgt.triangle_material)
                and np.array_equal(shipped.landmarks_mm, tgt.landmarks_mm)
            )
            print(f"{name}: {'same' if same else 'DIFFERS'}")
            bad += not same
            continue
        targets.save(tgt, args.out / name)
        ext = tgt.extent_mm()
        print(
            f"{name}: {len(tgt.vertices_mm)} vertices, {len(tgt.triangles)} triangles, "
            f"{tgt.num_landmarks} landmarks, extent {ext[0]:.1f} x {ext[1]:.1f} x {ext[2]:.1f} mm"
        )
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
