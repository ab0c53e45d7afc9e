"""User targets in fresh.synth: mesh readers, landmarks, label wireframes, rendering."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

_fresh = pytest.importorskip("fresh._fresh")
if not hasattr(_fresh.SynthTarget, "from_mesh"):  # bindings not rebuilt yet
    pytest.skip("fresh._fresh.SynthTarget has no from_mesh", allow_module_level=True)

from conftest import SHARED_DATA, needs_shared  # noqa: E402
from fresh import dataset, synth  # noqa: E402
from fresh.cli import main  # noqa: E402
from fresh.exceptions import FreshValueError  # noqa: E402

SATTY_LABELS = SHARED_DATA / "fresh-labels" / "satty-4-far" / "test.json"

HALF = 50.0
# Cube corners (index bits: x, y, z) and outward quads.
CORNERS = np.array(
    [[HALF * (1 if (k >> a) & 1 else -1) for a in range(3)] for k in range(8)], dtype=np.float64
)
QUADS = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
TRIS = np.array([[q[0], q[k], q[k + 1]] for q in QUADS for k in (1, 2)], dtype=np.int64)


def _normals() -> npt.NDArray[np.float64]:
    a, b, c = (CORNERS[TRIS[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def write_ascii_stl(path: Path) -> None:
    lines = ["solid cube"]
    for tri, n in zip(TRIS, _normals(), strict=True):
        lines.append(f"  facet normal {n[0]:e} {n[1]:e} {n[2]:e}")
        lines.append("    outer loop")
        lines += [f"      vertex {x:e} {y:e} {z:e}" for x, y, z in CORNERS[tri]]
        lines += ["    endloop", "  endfacet"]
    lines.append("endsolid cube")
    path.write_text("\n".join(lines) + "\n")


def write_binary_stl(path: Path) -> None:
    out = bytearray(b"binary cube".ljust(80, b" "))
    out += struct.pack("<I", len(TRIS))
    for tri, n in zip(TRIS, _normals(), strict=True):
        out += struct.pack("<3f", *n)
        for p in CORNERS[tri]:
            out += struct.pack("<3f", *p)
        out += struct.pack("<H", 0)
    path.write_bytes(bytes(out))


def write_obj(path: Path) -> None:
    lines = ["# cube", "o cube"]
    lines += [f"v {x} {y} {z}" for x, y, z in CORNERS]
    lines += ["vn 0 0 1"]
    lines += ["f " + " ".join(f"{i + 1}//1" for i in q) for q in QUADS]
    path.write_text("\n".join(lines) + "\n")


def _ply_header(fmt: str) -> str:
    return (
        f"ply\nformat {fmt} 1.0\ncomment cube\nelement vertex 8\n"
        "property float x\nproperty float y\nproperty float z\nproperty uchar red\n"
        "element face 6\nproperty list uchar int vertex_indices\nend_header\n"
    )


def write_ascii_ply(path: Path) -> None:
    body = [f"{x} {y} {z} 200" for x, y, z in CORNERS]
    body += ["4 " + " ".join(str(i) for i in q) for q in QUADS]
    path.write_text(_ply_header("ascii") + "\n".join(body) + "\n")


def write_binary_ply(path: Path) -> None:
    out = bytearray(_ply_header("binary_little_endian").encode())
    for p in CORNERS:
        out += struct.pack("<3fB", *p, 200)
    for q in QUADS:
        out += struct.pack("<B4i", 4, *q)
    path.write_bytes(bytes(out))


WRITERS = {
    "ascii.stl": write_ascii_stl,
    "binary.stl": write_binary_stl,
    "cube.obj": write_obj,
    "ascii.ply": write_ascii_ply,
    "binary.ply": write_binary_ply,
}

# Interior points (their projections fall inside the convex silhouette).
LANDMARKS = np.concatenate([0.8 * CORNERS, 0.8 * HALF * np.eye(3), -0.8 * HALF * np.eye(3)])


@pytest.fixture
def cube_obj(tmp_path: Path) -> Path:
    p = tmp_path / "cube.obj"
    write_obj(p)
    return p


@pytest.mark.parametrize("fname", sorted(WRITERS))
def test_every_format_gives_the_same_geometry(tmp_path: Path, fname: str) -> None:
    path = tmp_path / fname
    WRITERS[fname](path)
    t = synth.load_target(path, landmarks=LANDMARKS, name=f"cube-{fname}", register=False)
    v = np.asarray(t.vertices_mm, dtype=np.float64)
    tri = np.asarray(t.triangles, dtype=np.int64)
    assert tri.shape == (12, 3)
    np.testing.assert_array_equal(v[tri], CORNERS[TRIS])
    np.testing.assert_allclose(t.landmarks_mm, LANDMARKS)
    assert t.name == f"cube-{fname}"
    # Without a label file the wireframe is the bounding box.
    np.testing.assert_allclose(np.abs(t.wireframe_points_mm), HALF)
    assert len(t.wireframe_faces) == 6


@pytest.mark.parametrize("suffix", [".npy", ".json", ".csv"])
def test_landmark_files_and_scale(tmp_path: Path, cube_obj: Path, suffix: str) -> None:
    lm_m = LANDMARKS / 1000.0
    p = tmp_path / f"lm{suffix}"
    if suffix == ".npy":
        np.save(p, lm_m)
    elif suffix == ".json":
        p.write_text(json.dumps({"landmarks_3d": lm_m.tolist()}))
    else:
        p.write_text(
            "x,y,z\n" + "\n".join(",".join(repr(float(c)) for c in r) for r in lm_m) + "\n"
        )
    obj_m = tmp_path / "cube_m.obj"
    obj_m.write_text(
        "\n".join(f"v {x / 1000} {y / 1000} {z / 1000}" for x, y, z in CORNERS)
        + "\n"
        + "\n".join("f " + " ".join(str(i + 1) for i in q) for q in QUADS)
        + "\n"
    )
    t = synth.load_target(obj_m, landmarks=p, scale_to_mm=1000.0, register=False)
    assert t.name == "cube_m"
    np.testing.assert_allclose(t.landmarks_mm, LANDMARKS, atol=1e-9)
    np.testing.assert_allclose(np.abs(t.vertices_mm), HALF, rtol=1e-6)


def test_cube_sequence_passes_the_checker_and_landmarks_fall_on_the_mask(
    tmp_path: Path, cube_obj: Path
) -> None:
    target = synth.load_target(cube_obj, landmarks=LANDMARKS, name="usercube")
    d = synth.distances_mm("usercube")
    assert 0 < d["close"] < d["far"]
    spec = synth.plan_test("usercube", 1, "far", frames=4, substeps=1, seed=1)
    assert spec.name == "usercube-1-far" and spec.target_object is target
    res = synth.run_sequence(spec, progress=False)
    assert res.labels is not None
    np.testing.assert_allclose(res.labels.landmarks_3d, LANDMARKS)
    path = synth.write_result(res, tmp_path)
    report = dataset.check(path)
    assert report.ok, report.problems
    for n in range(spec.frames):
        mask = res.masks[n]
        assert mask.any()
        kp = np.rint(res.labels.keypoints[n]).astype(int)
        assert np.all(mask[kp[:, 1], kp[:, 0]]), n
    # The object itself works as well, and training plans too.
    spec2 = synth.plan_train(target, "close", frames=2)
    assert spec2.name == "usercube-train-close"
    assert spec2.camera_from_model[0, 2, 3] == pytest.approx(d["close"])


@needs_shared(SATTY_LABELS)
def test_label_file_wireframe_becomes_the_targets(cube_obj: Path) -> None:
    labels = dataset.read_labels(SATTY_LABELS)
    t = synth.load_target(cube_obj, labels=SATTY_LABELS, name="labelled", register=False)
    np.testing.assert_allclose(t.wireframe_points_mm, labels.wireframe_points)
    assert [list(f) for f in t.wireframe_faces] == [
        [int(i) for i in f] for f in labels.wireframe_faces
    ]
    np.testing.assert_allclose(t.landmarks_mm, labels.landmarks_3d)
    # Explicit landmarks win over the label file's; the wireframe still comes from it.
    t2 = synth.load_target(
        cube_obj, landmarks=LANDMARKS, labels=SATTY_LABELS, name="l2", register=False
    )
    np.testing.assert_allclose(t2.landmarks_mm, LANDMARKS)
    assert len(t2.wireframe_faces) == len(labels.wireframe_faces)
    spec = synth.plan_test(t, 2, "close", frames=4, substeps=1)
    res = synth.run_sequence(spec, progress=False)
    assert res.labels is not None
    np.testing.assert_allclose(res.labels.wireframe_points, labels.wireframe_points)


def test_bad_meshes_raise_clear_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 9\n")
    with pytest.raises(FreshValueError, match=r"bad\.obj.*out of range"):
        synth.load_target(bad, landmarks=LANDMARKS, register=False)
    empty = tmp_path / "empty.obj"
    empty.write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(FreshValueError, match="no triangles"):
        synth.load_target(empty, landmarks=LANDMARKS, register=False)
    stl = tmp_path / "empty.stl"
    stl.write_bytes(b"")
    with pytest.raises(FreshValueError, match="STL"):
        synth.load_target(stl, landmarks=LANDMARKS, register=False)
    with pytest.raises(FreshValueError, match="unknown mesh format"):
        synth.load_target(tmp_path / "x.fbx", landmarks=LANDMARKS)
    # The binding validates on its own too.
    with pytest.raises(FreshValueError, match=r"triangle 0: vertex index 8 out of range"):
        _fresh.SynthTarget.from_mesh("c", CORNERS, [[0, 1, 8]], LANDMARKS)
    with pytest.raises(FreshValueError, match="no triangles"):
        _fresh.SynthTarget.from_mesh("c", CORNERS, np.zeros((0, 3), np.int64), LANDMARKS)
    with pytest.raises(FreshValueError, match="at least 4 landmarks"):
        _fresh.SynthTarget.from_mesh("c", CORNERS, TRIS, LANDMARKS[:3])
    with pytest.raises(FreshValueError, match="negative"):
        _fresh.SynthTarget.from_mesh("c", CORNERS, -TRIS, LANDMARKS)
    with pytest.raises(FreshValueError, match="wireframe face 0"):
        _fresh.SynthTarget.from_mesh(
            "c", CORNERS, TRIS, LANDMARKS, wireframe_points_mm=CORNERS, wireframe_faces=[[0, 8]]
        )
    with pytest.raises(FreshValueError, match="unknown material"):
        _fresh.SynthTarget.from_mesh("c", CORNERS, TRIS, LANDMARKS, material="wood")
    ok = tmp_path / "ok.obj"
    write_obj(ok)
    with pytest.raises(FreshValueError, match="landmarks"):
        synth.load_target(ok)
    with pytest.raises(FreshValueError, match="taken by a shipped target"):
        synth.register_target(_fresh.SynthTarget.from_mesh("satty", CORNERS, TRIS, LANDMARKS))


def test_materials(cube_obj: Path) -> None:
    t = _fresh.SynthTarget.from_mesh(
        "m",
        CORNERS.astype(np.float32),
        TRIS.astype(np.uint32),
        LANDMARKS,
        materials=["chrome", (0.5, 0.4, 0.3, 0.2, 10.0)],
        triangle_material=[0] * 6 + [1] * 6,
    )
    mats = np.asarray(t.materials)
    assert mats.shape == (2, 5)
    np.testing.assert_allclose(mats[1], [0.5, 0.4, 0.3, 0.2, 10.0], rtol=1e-6)
    np.testing.assert_array_equal(t.triangle_material, [0] * 6 + [1] * 6)
    gold = synth.load_target(cube_obj, landmarks=LANDMARKS, material="gold", register=False)
    assert np.asarray(gold.materials).shape == (1, 5)


def test_cli_renders_a_user_mesh(tmp_path: Path, cube_obj: Path) -> None:
    lm = tmp_path / "lm.npy"
    np.save(lm, LANDMARKS)
    out = tmp_path / "out"
    args = ["synth", "--out", str(out), "--mesh", str(cube_obj), "--landmarks", str(lm)]
    args += ["--name", "clicube", "--frames", "4", "--substeps", "1", "--no-progress"]
    assert main(args) == 0
    assert dataset.check(out / "clicube-1-far").ok
    assert main(["synth", "--out", str(out), "--mesh", str(cube_obj)]) == 1
