"""Targets as data (fresh.targets): the file format, polygon triangulation, the shipped
targets against the real source files, symmetry-aware errors and the pipeline's
landmark agreement check."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import SHARED_DATA, needs_shared
from fresh import synth, targets
from fresh.exceptions import FreshValueError
from fresh.models import ModelInfo
from fresh.pipeline import check_landmark_agreement

REPO = Path(__file__).resolve().parents[1]
DATA = SHARED_DATA
SATTY_LABELS = DATA / "fresh-labels" / "satty-4-far" / "test.json"
needs_data = needs_shared(SATTY_LABELS)


def polygon_area(points: np.ndarray) -> float:
    """Area of a planar polygon in 3-D by the vector area (an oracle independent of
    the triangulation)."""
    q = np.roll(points, -1, axis=0)
    return float(np.linalg.norm(np.cross(points, q).sum(axis=0)) / 2)


def triangle_areas(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    a, b, c = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    return np.linalg.norm(np.cross(b - a, c - a), axis=1) / 2


def test_triangulation_of_non_convex_polygons_keeps_the_area() -> None:
    rng = np.random.default_rng(0)
    # an L, a star and a comb, each rotated into a random plane in 3-D
    shapes = [
        [(0, 0), (4, 0), (4, 1), (1, 1), (1, 3), (0, 3)],
        [
            (np.cos(a) * r, np.sin(a) * r)
            for k, a in enumerate(np.linspace(0, 2 * np.pi, 16, endpoint=False))
            for r in [(2.0 if k % 2 else 0.7)]
        ],
        [
            (0, 0),
            (5, 0),
            (5, 3),
            (4, 3),
            (4, 1),
            (3, 1),
            (3, 3),
            (2, 3),
            (2, 1),
            (1, 1),
            (1, 3),
            (0, 3),
        ],
    ]
    for shape in shapes:
        xy = np.asarray(shape, dtype=np.float64)
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        pts = np.c_[xy, np.zeros(len(xy))] @ q.T + rng.normal(size=3)
        for order in (1, -1):  # either winding
            face = list(range(len(pts)))[::order]
            tris, owner = targets.triangulate_polygons(pts, [face])
            assert len(tris) == len(pts) - 2 and (owner == 0).all()
            assert triangle_areas(pts, tris).sum() == pytest.approx(polygon_area(pts), rel=1e-9)
            # no triangle sticks out: every centroid is inside the 2-D outline
            import cv2

            cen = pts[tris].mean(axis=1) - pts[0]
            loc = np.c_[cen @ q[:, 0], cen @ q[:, 1]] + xy[0]
            contour = xy.astype(np.float32).reshape(-1, 1, 2)
            for c in loc:
                assert cv2.pointPolygonTest(contour, (float(c[0]), float(c[1])), False) > 0


def test_triangulation_skips_degenerate_polygons_and_checks_indices() -> None:
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], dtype=np.float64)
    tris, owner = targets.triangulate_polygons(pts, [[0, 1, 2], [0, 1, 1, 3]])
    assert owner.tolist() == [1] and sorted(tris[0].tolist()) == [0, 1, 3]
    with pytest.raises(FreshValueError, match="out of range"):
        targets.triangulate_polygons(pts, [[0, 1, 9]])
    with pytest.raises(FreshValueError, match="no area"):
        targets.triangulate_polygons(pts, [[0, 1, 2]])


@needs_data
def test_satty_is_the_real_label_files_object() -> None:
    lab = json.loads(SATTY_LABELS.read_text())
    t = targets.load("satty")
    # exactly the landmarks the real test.json projects, in its frame
    np.testing.assert_array_equal(t.landmarks_mm, np.asarray(lab["landmarks_3d"]))
    wp = np.asarray(lab["wireframe_points"])
    np.testing.assert_allclose(t.vertices_mm, wp, atol=1e-5)
    assert [list(f) for f in t.wireframe_faces] == lab["wireframe_faces"]
    # every polygon of the label file's mesh is covered by its triangles, area for area
    faces = lab["wireframe_faces"]
    tris, owner = targets.triangulate_polygons(wp, faces)
    np.testing.assert_array_equal(tris, t.triangles)
    areas = np.bincount(owner, triangle_areas(wp, tris), minlength=len(faces))
    for f, face in enumerate(faces):
        assert areas[f] == pytest.approx(polygon_area(wp[face]), rel=1e-6, abs=1e-6)
    ext = np.ptp(t.landmarks_mm, axis=0)
    np.testing.assert_allclose(ext, [98.0, 101.8, 32.8], atol=0.1)
    assert t.distances_mm == {"close": 300.0, "far": 700.0}
    assert {m.name for m in t.materials} == {"plastic", "solar_panel", "chrome"}


@needs_data
@pytest.mark.parametrize(
    ("name", "mesh", "count", "extent"),
    [
        ("cassini", "cassini-mm.stl", 18, (148.2, 450.0, 224.3)),
        ("soho", "soho-mm.obj", 26, (432.7, 144.3, 173.4)),
    ],
)
def test_cassini_and_soho_are_the_meshes_as_given(
    name: str, mesh: str, count: int, extent: tuple[float, float, float]
) -> None:
    from fresh._mesh_io import read_mesh

    v, tri = read_mesh(DATA / "meshes" / mesh)
    t = targets.load(name)
    np.testing.assert_allclose(t.vertices_mm, v, atol=1e-4)  # not re-centred or re-oriented
    np.testing.assert_array_equal(t.triangles, tri)
    np.testing.assert_allclose(t.extent_mm(), extent, atol=0.05)
    assert t.num_landmarks == count and len(set(t.landmark_names)) == count
    # every landmark is a vertex of the mesh
    d = np.linalg.norm(t.landmarks_mm[:, None] - v[None], axis=2).min(axis=1)
    assert d.max() < 1e-3
    # spread over the object: no two closer than 2 mm, spanning most of it
    pair = np.linalg.norm(t.landmarks_mm[:, None] - t.landmarks_mm[None], axis=2)
    assert (pair + np.eye(count) * 1e9).min() > 2.0
    assert (np.ptp(t.landmarks_mm, axis=0) > 0.6 * np.asarray(extent)).all()


@needs_data
def test_shipped_targets_are_what_the_script_makes() -> None:
    out = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "make_targets.py"), "--check", "--data", str(DATA)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.count("same") == 3


def test_soho_symmetry_is_a_half_turn_of_its_landmarks() -> None:
    t = targets.load("soho")
    (perm,) = t.symmetries
    turned = t.landmarks_mm * np.array([-1.0, 1.0, -1.0])
    d = np.linalg.norm(turned - t.landmarks_mm[list(perm)], axis=1)
    assert np.median(d) < 1.0 and d.max() < 10.0
    assert sorted(perm) == list(range(26)) and all(perm[perm[i]] == i for i in range(26))


def test_symmetric_errors_pick_the_best_relabelling() -> None:
    rng = np.random.default_rng(1)
    truth = rng.uniform(0, 500, (6, 2))
    perm = [1, 0, 3, 2, 5, 4]
    pred = truth[perm] + rng.normal(0, 0.5, (6, 2))
    plain = np.linalg.norm(pred - truth, axis=1)
    err, which = targets.symmetric_errors(pred, truth, [perm])
    assert which == 1 and np.median(err) < 1.5 < np.median(plain)
    err, which = targets.symmetric_errors(truth, truth, [perm])
    assert which == 0 and err.max() == 0


def test_a_user_target_folder_round_trips_and_renders(tmp_path: Path) -> None:
    # an OBJ with two groups, mapped to materials
    obj = tmp_path / "box.obj"
    v = [(x, y, z) for x in (-20, 20) for y in (-10, 10) for z in (-5, 5)]
    faces = [(1, 2, 4, 3), (5, 6, 8, 7), (1, 2, 6, 5), (3, 4, 8, 7), (1, 3, 7, 5), (2, 4, 8, 6)]
    lines = [f"v {x} {y} {z}" for x, y, z in v] + ["g panel"]
    lines += ["f " + " ".join(map(str, f)) for f in faces[:2]] + ["g body"]
    lines += ["f " + " ".join(map(str, f)) for f in faces[2:]]
    obj.write_text("\n".join(lines) + "\n")
    spec = {
        "name": "box",
        "units": "mm",
        "mesh": "box.obj",
        "materials": [
            "plastic",
            {"name": "panel", "albedo": [0.1, 0.1, 0.3], "specular": 0.8, "shininess": 300},
        ],
        "material_groups": {"panel": "panel"},
        "landmarks": [{"name": f"c{i}", "xyz_mm": list(p)} for i, p in enumerate(v)],
        "distances_mm": {"close": 300, "far": 500},
    }
    (tmp_path / "target.json").write_text(json.dumps(spec))
    t = targets.load(tmp_path)
    assert t.triangle_material.tolist() == [1] * 4 + [0] * 8
    assert t.landmark_names[3] == "c3" and len(t.wireframe_faces) == 6  # bounding box
    again = targets.load(targets.save(t, tmp_path / "copy"))
    np.testing.assert_array_equal(again.triangles, t.triangles)
    np.testing.assert_array_equal(again.landmarks_mm, t.landmarks_mm)
    assert again.materials == t.materials and again.distances_mm == t.distances_mm
    # fresh synth renders it by folder, at its own distances
    spec_seq = synth.plan_test(str(tmp_path), 1, "close", frames=4, substeps=1, seed=0)
    assert spec_seq.name == "box-1-close"
    assert synth.distances_mm(str(tmp_path)) == {"close": 300.0, "far": 500.0}


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"units": "inch"}, "units"),
        ({"materials": ["velvet"]}, "unknown material"),
        ({"landmarks": [[0, 0, 0]] * 3}, "Z >= 4"),
        ({"symmetries": [[0, 0, 1, 2]]}, "not a permutation"),
        ({"distances_mm": {"close": 100}}, "far"),
        ({"mesh": "missing.obj"}, "cannot read"),
    ],
)
def test_bad_target_files_are_refused_with_the_field(
    tmp_path: Path, edit: dict, match: str
) -> None:
    obj = tmp_path / "t.obj"
    obj.write_text("v 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    spec = {
        "name": "t",
        "mesh": "t.obj",
        "landmarks": [[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]],
        "distances_mm": {"close": 100, "far": 200},
    }
    spec.update(edit)
    (tmp_path / "target.json").write_text(json.dumps(spec))
    with pytest.raises(FreshValueError, match=match):
        targets.load(tmp_path)
    with pytest.raises(FreshValueError, match="neither a shipped target"):
        targets.load(tmp_path / "nothing")


def test_procedural_fixtures_are_not_the_real_targets() -> None:
    real = targets.load("satty")
    proc = synth.get_target("proc-satty")
    assert proc.name == "proc-satty"
    assert np.abs(np.asarray(proc.landmarks_mm) - real.landmarks_mm).max() > 10
    np.testing.assert_array_equal(
        np.asarray(synth.get_target("satty").landmarks_mm), real.landmarks_mm
    )
    with pytest.raises(FreshValueError, match="taken"):
        synth.register_target(proc)


def _info(landmarks: np.ndarray, names: tuple[str, ...] = ()) -> ModelInfo:
    return ModelInfo(
        kind="landmarks",
        channel="rgb",
        target="satty",
        input_size=(256, 256),
        num_landmarks=len(landmarks),
        landmark_names=names,
        extra={"landmarks_3d": json.dumps(np.asarray(landmarks).tolist())},
    )


def test_landmark_agreement_names_the_worst_landmark() -> None:
    real = targets.load("satty")
    proc = np.asarray(synth.get_target("proc-satty").landmarks_mm)
    assert check_landmark_agreement(_info(real.landmarks_mm), real.landmarks_mm) == 0.0
    assert check_landmark_agreement(_info(np.zeros((0, 3))), real.landmarks_mm) is None
    worst = int(np.argmax(np.linalg.norm(proc - real.landmarks_mm, axis=1)))
    with pytest.raises(FreshValueError, match=rf"target 'satty'.*landmark {worst} .*differs by"):
        check_landmark_agreement(_info(proc, real.landmark_names), real.landmarks_mm)
    nudged = real.landmarks_mm.copy()
    nudged[4, 0] += 0.5
    assert check_landmark_agreement(_info(nudged), real.landmarks_mm) == pytest.approx(0.5)
    nudged[4, 0] += 1.0
    with pytest.raises(FreshValueError, match=r"landmark 4 .*1\.5 mm"):
        check_landmark_agreement(_info(nudged), real.landmarks_mm)


@needs_data
def test_the_real_label_file_refuses_a_model_of_other_landmarks(tmp_path: Path) -> None:
    """The shipped models are trained for the procedural fixture: on the real Satty's
    labels the pipeline refuses them, naming the landmark, unless told otherwise."""
    from fresh.dataset import read_labels
    from fresh.pipeline import Pipeline, PipelineModels

    labels = read_labels(SATTY_LABELS)
    models = PipelineModels.default("proc-satty", threads=1)
    proc = np.asarray(synth.get_target("proc-satty").landmarks_mm)
    Pipeline(models, proc, labels.K)  # their own landmarks: accepted
    with pytest.raises(FreshValueError, match=r"landmarks_rgb .*target 'proc-satty'.*differs by"):
        Pipeline(models, labels.landmarks_3d, labels.K)
    Pipeline(models, labels.landmarks_3d, labels.K, check_landmarks=False)  # explicit override
    with pytest.raises(FreshValueError, match="no shipped"):
        PipelineModels.default("satty", threads=1)
