"""Synthetic FRESH-like sequences: harsh lighting and low motion, with labels and events.

The heavy lifting is native (``crates/fresh-render`` through ``fresh._fresh``): a CPU
z-buffer rasteriser producing linear HDR radiance, an RGB camera model (exposure,
saturation, blooming, glare veil, lens flare) and an ESIM/v2e-style event simulator,
which sees the bare radiance or, with ``events_see_lens``, what the RGB camera's lens
does to the light (the glare veil and the flare: ``synth_lens_luminance``; not the
frame sensor's blooming or clipping). This module plans trajectories and lighting, runs
them and writes the FRESH layout::

    <out>/<target>-<trajectory>-<distance>/
        frames/NNNNN_rgb.png, NNNNN_event.png
        test.json            (fresh.dataset.write_labels)
        events/events.txt    ("t,x,y,p" lines, t in µs, p = 1 ON / 0 OFF)
        timestamps.txt       ("name, t_us" per RGB frame)
        periods.json         (fresh.dataset.write_periods, from the simulated conditions)

Training sets (``kind="train"``) go to ``<out>/<target>-train-<distance>/`` with
``train.json`` and ``test.json`` (every fifth frame): the paper's routine (x in 20°
steps, a full 360° turn about y at 1°/frame per step) under diffuse light without
camera effects; ``motion="tumble"`` (``<target>-train-tumble-<distance>/``) adds
2-second segments of random orientations, axes and speeds lit by the sun from behind
the camera, also without camera effects.

Conditions, per frame: *harsh lighting* when at least ``harsh_fraction`` of the
target's pixels are saturated in the RGB frame, or the sun is within the flare angle of
the line of sight; *low motion* when the angular speed is below ``low_motion_deg_s``.

User targets: :func:`load_target` reads a mesh (STL, OBJ, PLY) with landmarks (a file
or an array) and optionally a FRESH label file whose ``landmarks_3d`` and CAD wireframe
become the target's; it registers the target under its name, so the planners take the
name (or the :class:`fresh._fresh.SynthTarget` itself). Their distances come from the
mesh's size (:func:`distances_mm`).

Everything is seeded: the same arguments give byte-identical files.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import numpy as np
import numpy.typing as npt

from fresh import _fresh
from fresh import events as fresh_events
from fresh import targets as targets_data
from fresh.dataset import (
    Labels,
    Periods,
    bbox_from_keypoints,
    project,
    rotation_to_quaternion,
    write_labels,
    write_periods,
)
from fresh.exceptions import FreshValueError

__all__ = [
    "DISTANCES_MM",
    "FRAME_PERIOD_US",
    "K_FRESH",
    "LANDMARK_COUNTS",
    "MOTIONS",
    "TARGETS",
    "FrameSink",
    "SequenceSpec",
    "SynthResult",
    "TargetLike",
    "distances_mm",
    "get_target",
    "is_made",
    "load_target",
    "make_sequence",
    "mark_made",
    "plan_test",
    "plan_train",
    "ranges_from_mask",
    "register_target",
    "rotation_matrix",
    "run_sequence",
    "spec_fingerprint",
    "unmark_made",
]

TargetLike = Union[str, "_fresh.SynthTarget", "targets_data.Target"]
"""A shipped target's name, a procedural fixture's, a registered user target's name,
a target folder, or a target object."""

TARGETS = targets_data.BUILTIN
"""The shipped targets, the FRESH dataset's objects (:mod:`fresh.targets`)."""
PROCEDURAL = {"proc-satty": "satty", "proc-cassini": "cassini", "proc-soho": "soho"}
"""fresh-render's procedural stand-ins (boxes, cylinders, a dish), kept as small test
fixtures; they are not the real objects and their landmarks are other points."""
LANDMARK_COUNTS = {"satty": 18, "cassini": 18, "soho": 26}
WIDTH, HEIGHT = 800, 720
K_FRESH = np.array([[1289.07, 0.0, 400.0], [0.0, 1289.07, 360.0], [0.0, 0.0, 1.0]])
"""The FRESH aligned intrinsics (pixels)."""
FRAME_PERIOD_US = 33_333
"""RGB frame period (30 fps) and event-frame window, microseconds."""
EVENT_FRAME_BATCH = 256
"""Event frames made (and handed to a sink) at a time by :func:`run_sequence`."""
DISTANCES_MM = {
    "proc-satty": {"close": 450.0, "far": 700.0},
    "proc-cassini": {"close": 1000.0, "far": 1300.0},
    "proc-soho": {"close": 1000.0, "far": 1300.0},
}
"""Camera-target distance of the procedural fixtures per distance class, millimetres
(the shipped targets carry theirs: the paper's 0.3/0.7 m for Satty, 0.8/1.2 m for
Cassini and SOHO)."""

EVENT_DTYPE = np.dtype(
    {
        "names": ["t", "x", "y", "p"],
        "formats": ["<i8", "<u2", "<u2", "u1"],
        "offsets": [0, 8, 10, 12],
        "itemsize": 16,
    }
)
"""Layout of fresh.events.EVENT_DTYPE (t int64 µs, x, y uint16, p uint8)."""


def rotation_matrix(axis: npt.ArrayLike, angle_rad: float) -> npt.NDArray[np.float64]:
    """Rotation about ``axis`` (normalised here) by ``angle_rad`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    x, y, z = a
    s, c = math.sin(angle_rad), math.cos(angle_rad)
    v = 1.0 - c
    return np.array(
        [
            [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
            [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
            [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
        ]
    )


@dataclass
class SequenceSpec:
    """A planned sequence: one pose and sun direction per *render step*.

    Render steps are ``substeps`` per RGB frame; step ``j`` is at ``j * period_us /
    substeps`` µs, RGB frame ``n`` is step ``(n + 1) * substeps`` (so every frame has a
    full event window before it). The event simulator starts at step 0.
    """

    name: str
    target: str
    split: str
    camera_from_model: npt.NDArray[np.float64]  # (S, 4, 4), S = frames * substeps + 1
    sun_direction_cam: npt.NDArray[np.float64]  # (S, 3), unit, toward the sun
    frames: int
    substeps: int = 2
    period_us: int = FRAME_PERIOD_US
    sun_irradiance: float = math.pi
    ambient_irradiance: float = 0.0
    exposure: float = 1.0
    camera_effects: bool = True
    events_see_lens: bool = False
    """With camera effects: the event camera receives the lens's glare veil and flare
    (:func:`fresh._fresh.synth_lens_luminance`) instead of the bare radiance. Off by
    default: the shipped models were trained and measured on sets without it, and their
    event detector boxes the veil's events with a confident score (docs/synth.md)."""
    exposure_time_us: int = 0
    """The RGB camera's exposure time, µs: a frame averages renders over the
    ``exposure_time_us`` centred on its time (motion blur; as many renders as keep the
    target's points within :data:`BLUR_STEP_PX` of each other, at most
    :data:`MAX_BLUR_RENDERS`). 0 (default): an instant, one render. A training segment's
    ``segment_cameras`` entry may set its own (``--motion random`` draws one)."""
    event_step_px: float = 0.0
    """Adaptive renders for the event simulator, as ESIM samples: between two planned
    steps whose projected target points move more than this many pixels, renders at
    interpolated poses are inserted (at most :data:`MAX_EVENT_RENDERS` - 1), so fast
    edges do not jump across pixels between the simulator's samples. 0 (default): the
    planned steps only."""
    restart_steps: tuple[int, ...] = ()
    """Steps at which the event simulator restarts (training sweeps); the step is a
    warm-up render, so its frame still has events."""
    segment_sensors: tuple[dict[str, Any], ...] = ()
    """The event sensor of each segment (one per restart step, in order): options of
    :class:`fresh._fresh.EventSimulator` over its defaults (``motion="random"`` draws
    them, :func:`random_sensor`); empty: the defaults everywhere."""
    segment_cameras: tuple[dict[str, Any], ...] = ()
    """The RGB sensor in each segment (one per restart step): its noise, ``full_well_e``,
    ``read_noise_e``, ``dark_current_e`` of :func:`fresh._fresh.synth_expose`, and its
    ``exposure_time_us`` (motion blur, as :attr:`exposure_time_us`); ``motion="random"``
    draws them (:func:`random_camera_noise`); empty: no noise, no blur."""
    seed: int = 0
    target_object: Any = field(default=None, repr=False, compare=False)
    """The :class:`fresh._fresh.SynthTarget` to render (a user target); ``None``:
    look ``target`` up (procedural or registered)."""

    def step_t_us(self, j: int) -> int:
        return (j * self.period_us) // self.substeps

    def frame_step(self, n: int) -> int:
        return (n + 1) * self.substeps


def _angle_profile(
    frames: int, substeps: int, speed_deg_per_frame: Callable[[float], float]
) -> npt.NDArray[np.float64]:
    """Cumulative angle (deg) per render step from a speed profile over frame time."""
    steps = frames * substeps + 1
    u = np.arange(steps) / substeps  # frame time
    speed = np.array([speed_deg_per_frame(x) for x in u])
    ang = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) / substeps)])
    return ang


def _smooth(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _speed_profile(
    frames: int, pause_start: float, pause_len: float, ramp: float, speed: float
) -> Callable[[float], float]:
    """Constant ``speed`` (deg/frame), a smooth deceleration over ``ramp`` frames into a
    pause of ``pause_len`` frames starting at ``pause_start``, then a smooth restart."""

    def f(u: float) -> float:
        if u < pause_start - ramp:
            return speed
        if u < pause_start:
            return speed * (1.0 - _smooth((u - pause_start + ramp) / ramp))
        if u < pause_start + pause_len:
            return 0.0
        return speed * _smooth((u - pause_start - pause_len) / ramp)

    return f


def _mirror_sun(normal_cam: npt.NDArray[np.float64], view: npt.NDArray[np.float64]):
    """Sun direction whose mirror reflection off a surface of normal ``normal_cam``
    goes to the camera along ``view`` (surface → camera, unit)."""
    n = normal_cam / np.linalg.norm(normal_cam)
    if n @ view < 0:
        n = -n
    sun = 2.0 * (n @ view) * n - view
    return sun / np.linalg.norm(sun)


def _glossy_faces(target: Any) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Outward unit normals (model frame) and areas (mm²) of the target's glossy
    triangles, those with a specular weight of at least 80 % of its largest (solar
    panels under film as well as chrome; outward: away from the model's centre, right
    for its convex parts)."""
    v = np.asarray(target.vertices_mm, dtype=np.float64)
    t = np.asarray(target.triangles, dtype=np.int64)
    mat = np.asarray(target.materials)
    tm = np.asarray(target.triangle_material, dtype=np.int64)
    spec = mat[tm, 3]
    glossy = np.flatnonzero(spec >= 0.8 * spec.max() - 1e-6)
    a, b, c = v[t[glossy, 0]], v[t[glossy, 1]], v[t[glossy, 2]]
    cr = np.cross(b - a, c - a)
    area = np.linalg.norm(cr, axis=1)
    normals = cr / np.maximum(area[:, None], 1e-12)
    centroid = (a + b + c) / 3.0
    flip = np.einsum("ij,ij->i", normals, centroid) < 0
    normals[flip] *= -1.0
    return normals, 0.5 * area


_REGISTRY: dict[str, _fresh.SynthTarget] = {}


def register_target(target: _fresh.SynthTarget) -> str:
    """Registers a user target under ``target.name`` (replacing one of that name) so
    that the planners and ``run_sequence`` find it by name; returns the name."""
    if target.name.lower() in TARGETS or target.name.lower() in PROCEDURAL:
        raise FreshValueError(
            f"target name {target.name!r} is taken by a shipped target; pick another"
        )
    _REGISTRY[target.name] = target
    return target.name


_BUILTIN_CACHE: dict[str, _fresh.SynthTarget] = {}


def get_target(target: TargetLike) -> _fresh.SynthTarget:
    """The target object for a name (shipped, procedural fixture or registered), a
    target folder (:mod:`fresh.targets`, registered under its name) or the object
    itself."""
    if isinstance(target, targets_data.Target):
        return target.synth_target()
    if not isinstance(target, str):
        if not isinstance(target, _fresh.SynthTarget):
            raise FreshValueError(
                f"target: expected a name or a SynthTarget, got {type(target).__name__}"
            )
        return target
    if target in _REGISTRY:
        return _REGISTRY[target]
    if target in TARGETS or target in PROCEDURAL:
        if target not in _BUILTIN_CACHE:
            if target in TARGETS:
                _BUILTIN_CACHE[target] = targets_data.load(target).synth_target()
            else:
                base = _fresh.SynthTarget(PROCEDURAL[target])
                palette = [tuple(float(c) for c in m) for m in base.materials]
                _BUILTIN_CACHE[target] = _with_materials(base, palette, name=target)
        return _BUILTIN_CACHE[target]
    if Path(target).is_dir() or Path(target).name == "target.json":
        data = targets_data.load(target)
        obj = data.synth_target()
        _REGISTRY[data.name] = obj
        _USER_DISTANCES[data.name] = dict(data.distances_mm)
        return obj
    known = list(TARGETS) + sorted(PROCEDURAL) + sorted(_REGISTRY)
    raise FreshValueError(
        f"target: expected one of {known}, a target folder (fresh.targets), or a "
        f"SynthTarget from load_target, got {target!r}"
    )


_USER_DISTANCES: dict[str, dict[str, float]] = {}


def _procedural(target: TargetLike) -> bool:
    """Whether ``target`` names a shipped target or a procedural fixture (looked up by
    name again when rendering; objects count as user targets)."""
    return (
        isinstance(target, str)
        and (target in TARGETS or target in PROCEDURAL)
        and target not in _REGISTRY
    )


def _target_index(name: str) -> int:
    """Stream index of the planners' RNG (shipped targets and fixtures keep theirs)."""
    if name in TARGETS:
        return TARGETS.index(name)
    if name in PROCEDURAL:
        return 10 + list(PROCEDURAL).index(name)
    return 1000 + zlib.crc32(name.encode())


def distances_mm(target: TargetLike) -> dict[str, float]:
    """Camera-target distance (mm) per distance class: a shipped target's own (the
    paper's 0.3 / 0.7 m for Satty, 0.8 / 1.2 m for Cassini and SOHO), a target folder's
    ``distances_mm``, :data:`DISTANCES_MM` for the procedural fixtures; for any other
    user target, the distance at which the mesh's bounding sphere about the model
    origin (the planners rotate about it) spans 80 % of the image height ("close", at
    least 2.5 radii), and 1.5 × that ("far"). Target objects count as user targets:
    pass shipped ones by name."""
    if isinstance(target, targets_data.Target):
        return dict(target.distances_mm)
    if _procedural(target):
        assert isinstance(target, str)
        if target in TARGETS:
            return dict(targets_data.load(target).distances_mm)
        return dict(DISTANCES_MM[target])
    tgt = get_target(target)
    if _BUILTIN_CACHE.get(tgt.name) is tgt:
        return distances_mm(tgt.name)
    if tgt.name in _USER_DISTANCES and _REGISTRY.get(tgt.name) is tgt:
        return dict(_USER_DISTANCES[tgt.name])
    return targets_data.default_distances_mm(np.asarray(tgt.vertices_mm, dtype=np.float64))


def load_target(
    mesh_path: os.PathLike[str] | str,
    *,
    landmarks: os.PathLike[str] | str | npt.ArrayLike | None = None,
    name: str | None = None,
    scale_to_mm: float = 1.0,
    labels: os.PathLike[str] | str | Labels | None = None,
    material: str | tuple[float, float, float, float, float] | None = None,
    register: bool = True,
) -> _fresh.SynthTarget:
    """A user target from a mesh file (STL ASCII/binary, OBJ, PLY ASCII/binary).

    Parameters
    ----------
    mesh_path : path
        The mesh, in the model frame (not re-centred: the planners rotate the target
        about its origin), in units of ``scale_to_mm`` millimetres.
    landmarks : path or (N, 3) array-like, optional
        At least 4 landmarks, same units as the mesh (``.npy``, ``.json``, ``.csv``).
        Optional when ``labels`` is given.
    name : str, optional
        The target's name (sequence folder prefix); default the mesh file's stem.
    scale_to_mm : float
        Millimetres per mesh unit (1000 for metres); also applied to ``landmarks``.
    labels : path or Labels, optional
        A FRESH label file: its CAD wireframe becomes the target's, and its
        ``landmarks_3d`` (millimetres, not scaled) the landmarks unless ``landmarks``
        is given. Without it the wireframe is the mesh's bounding box.
    material : str or (r, g, b, specular, shininess), optional
        plastic (default), chrome, solar_panel or gold, or explicit values.
    register : bool
        Register under ``name`` (see :func:`register_target`).

    Raises
    ------
    FreshValueError
        An unreadable or invalid mesh, landmarks or label file.
    """
    from fresh._mesh_io import read_landmarks, read_mesh
    from fresh.dataset import read_labels

    if not (math.isfinite(scale_to_mm) and scale_to_mm > 0):
        raise FreshValueError(f"scale_to_mm: expected a positive number, got {scale_to_mm}")
    path = Path(mesh_path)
    verts, tris = read_mesh(path)
    verts = verts * scale_to_mm
    lab: Labels | None = None
    if labels is not None:
        lab = labels if isinstance(labels, Labels) else read_labels(labels)
    if landmarks is not None:
        lm = read_landmarks(landmarks) * scale_to_mm
    elif lab is not None:
        lm = np.asarray(lab.landmarks_3d, dtype=np.float64)
    else:
        raise FreshValueError("landmarks: give a landmark file or array, or a label file (labels=)")
    if lab is not None:
        wire_pts = np.asarray(lab.wireframe_points, dtype=np.float64).reshape(-1, 3)
        wire_faces = [[int(i) for i in f] for f in lab.wireframe_faces]
    else:
        wire_pts, boxes = targets_data.box_wireframe(verts)
        wire_faces = [list(f) for f in boxes]
    target = _fresh.SynthTarget.from_mesh(
        name if name is not None else path.stem,
        verts,
        tris,
        lm,
        wireframe_points_mm=wire_pts,
        wireframe_faces=wire_faces,
        material=material,
    )
    if register:
        register_target(target)
    return target


# The training routine's light (the paper's "diffused lighting ensuring a mostly uniform
# illumination"): strong ambient, a weak sun from behind the camera, no camera effects.
ROUTINE_SUN_DIRECTION_CAM = np.array([0.3, -0.4, -0.866]) / np.linalg.norm([0.3, -0.4, -0.866])
ROUTINE_SUN_IRRADIANCE = 0.6
ROUTINE_AMBIENT_IRRADIANCE = 2.2
LIGHTINGS = ("sun", "routine")


TEST_PATH_PX = (40.0, 14.0)
"""Amplitudes (x, y; pixels) of the test trajectories' path of the target across the
image."""


def plan_test(
    target: TargetLike,
    trajectory: int,
    distance: str,
    *,
    frames: int = 60,
    substeps: int = 2,
    seed: int = 0,
    lighting: str = "sun",
    events_see_lens: bool = False,
    exposure_time_us: int = 0,
    event_step_px: float = 0.0,
) -> SequenceSpec:
    """Plans test trajectory 1–4 of ``target`` at ``distance`` ("close"/"far").
    ``events_see_lens``: the event camera sees the lens's glare and flare too
    (:attr:`SequenceSpec.events_see_lens`); ``exposure_time_us``: motion blur
    (:attr:`SequenceSpec.exposure_time_us`); ``event_step_px``: adaptive event renders
    (:attr:`SequenceSpec.event_step_px`).

    ``lighting="sun"`` (the test sequences): the sun alone, with its glare, flare and
    bloom. ``"routine"``: the same motion under the training routine's diffuse light and
    without camera effects, so without harsh lighting (its periods hold only the low
    motion): held-out trajectories that measure a model apart from the lighting it was
    not trained on.

    1: steady rotation, glare as a glossy surface passes the sun's mirror direction at
    30 % of the sequence, then a deceleration and pause after the glare subsides (60 %);
    2: as 1 with the glare at the pause (harsh lighting and low motion overlap);
    3: a different axis, the sun drifting to near the line of sight behind the target
    (flare and veiling glare) mid-sequence, pause at 70 %; 4: a tumbling axis, glare at
    50 %, pause at 20 %.
    """
    tgt = get_target(target)
    name = tgt.name
    if trajectory not in (1, 2, 3, 4):
        raise FreshValueError(f"trajectory: expected 1..4, got {trajectory}")
    if distance not in ("close", "far"):
        raise FreshValueError(f"distance: expected close or far, got {distance!r}")
    if frames < 4:
        raise FreshValueError(f"frames: expected at least 4, got {frames}")
    if lighting not in LIGHTINGS:
        raise FreshValueError(f"lighting: expected sun or routine, got {lighting!r}")
    rng = np.random.default_rng([seed, _target_index(name), trajectory])
    z_mm = distances_mm(tgt)[distance]
    axis = {
        1: [0.15, 1.0, 0.1],
        2: [0.15, 1.0, 0.1],
        3: [1.0, 0.3, 0.0],
        4: [0.5, 0.7, 0.5],
    }[trajectory] + rng.normal(0.0, 0.02, 3)
    # Start with the model's +z side (panels, chrome plate, dish, payload) turned
    # toward the camera, tilted 25° and turned randomly about the model's z.
    tilt = rotation_matrix([1.0, 0.0, 0.0], math.radians(180.0 - 25.0)) @ rotation_matrix(
        [0.0, 0.0, 1.0], math.radians(rng.uniform(-20, 20))
    )
    speed = 1.5  # deg/frame = 45 deg/s
    glare_at, pause_at = {1: (0.3, 0.6), 2: (0.55, 0.5), 3: (0.45, 0.7), 4: (0.5, 0.2)}[trajectory]
    pause_len, ramp = 0.15 * frames, 0.1 * frames
    prof = _speed_profile(frames, pause_at * frames, pause_len, ramp, speed)
    ang = _angle_profile(frames, substeps, prof)
    steps = len(ang)
    poses = np.zeros((steps, 4, 4))
    # The target also moves in the image (the real satty-4-far box moves by about
    # 27 x 80 px), along a path driven by the rotation angle, so it pauses with it.
    phase = rng.uniform(0.0, 2.0 * math.pi, 2)
    total = max(float(ang[-1] - ang[0]), 1e-9)
    f_px = float(K_FRESH[0, 0])
    for j in range(steps):
        u = float(ang[j] - ang[0]) / total
        du = TEST_PATH_PX[0] * math.sin(2.0 * math.pi * 0.75 * u + phase[0])
        dv = TEST_PATH_PX[1] * math.sin(2.0 * math.pi * 0.5 * u + phase[1])
        poses[j, :3, :3] = rotation_matrix(axis, math.radians(ang[j])) @ tilt
        poses[j, :3, 3] = [du * z_mm / f_px, dv * z_mm / f_px, z_mm]
        poses[j, 3, 3] = 1.0
    sun = np.zeros((steps, 3))
    if trajectory == 3:
        # Sun behind the target, drifting from 60° to 15° off the axis and back.
        for j in range(steps):
            u = j / (steps - 1)
            off = math.radians(60.0 - 45.0 * math.sin(math.pi * u))
            sun[j] = [math.sin(off) * 0.8, -math.sin(off) * 0.6, math.cos(off)]
    else:
        # Mirror direction of the glossy surface that best faces the camera at the
        # glare frame, so the highlight sweeps through the camera there.
        g = min(round(glare_at * frames) * substeps, steps - 1)
        view = np.array([0.0, 0.0, -1.0])
        normals, area = _glossy_faces(tgt)
        normals = normals @ poses[g, :3, :3].T
        facing = normals @ view
        # A large glossy face turned toward the camera, whose mirror sun lies on the
        # camera's side of the target (front or side lighting, as in the lab; a face
        # turned 40-50 degrees away, as at trajectory 2's pause, needs a grazing sun).
        score = area * np.clip(facing, 0.0, None) ** 4
        s = view.copy()
        for i in np.argsort(-score, kind="stable")[:64]:
            cand = _mirror_sun(normals[i], view)
            if facing[i] > 0 and cand[2] < 0.0:
                s = cand
                break
        sun[:] = s
    light: dict[str, Any] = {}
    if lighting == "routine":
        sun[:] = ROUTINE_SUN_DIRECTION_CAM
        light = {
            "sun_irradiance": ROUTINE_SUN_IRRADIANCE,
            "ambient_irradiance": ROUTINE_AMBIENT_IRRADIANCE,
            "camera_effects": False,
        }
    return SequenceSpec(
        name=f"{name}-{trajectory}-{distance}",
        target=name,
        split="test",
        camera_from_model=poses,
        sun_direction_cam=sun,
        frames=frames,
        substeps=substeps,
        seed=seed,
        target_object=None if _procedural(target) else tgt,
        events_see_lens=events_see_lens,
        exposure_time_us=_non_negative("exposure_time_us", exposure_time_us, int),
        event_step_px=_non_negative("event_step_px", event_step_px, float),
        **light,
    )


def _non_negative(name: str, v: Any, kind: type) -> Any:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise FreshValueError(f"{name}: expected a number >= 0, got {v!r}")
    return kind(v)


MOTIONS = ("routine", "tumble", "random")
TUMBLE_SEGMENT_FRAMES = 60
"""Frames per segment of the tumbling training set (2 s at 30 fps)."""
TUMBLE_FRAMES = 60 * TUMBLE_SEGMENT_FRAMES
TUMBLE_SPEED_DEG_PER_FRAME = (0.5, 1.5)
"""Angular speed range of a tumbling segment (15-45 deg/s: above the low-motion
threshold, up to the test trajectories' 45 deg/s)."""
TUMBLE_SUN_CONE_DEG = 70.0
"""The sun of a tumbling segment lies within this angle of the direction behind the
camera, so it lights the side the camera sees and never enters the flare cone."""
TUMBLE_SUN_IRRADIANCE = math.pi
TUMBLE_AMBIENT_IRRADIANCE = 0.3
RANDOM_FRAMES = 30 * TUMBLE_SEGMENT_FRAMES
"""Frames of a domain-randomised training set (``motion="random"``)."""
RANDOM_SUN_CONE_DEG = 100.0
"""The sun of a randomised segment: within this angle of the direction behind the
camera (side and grazing light included)."""
RANDOM_CENTRE_FRACTION = 0.5
"""A randomised segment puts the target's origin anywhere in the central half of the
image (width and height), drifting by up to :data:`RANDOM_DRIFT_PX` over the segment."""
RANDOM_DRIFT_PX = 60.0


def _with_materials(
    tgt: _fresh.SynthTarget, materials: Sequence[tuple[float, ...]], name: str | None = None
) -> _fresh.SynthTarget:
    """The same target with another palette (and another name, if given)."""
    return _fresh.SynthTarget.from_mesh(
        tgt.name if name is None else name,
        tgt.vertices_mm,
        tgt.triangles,
        tgt.landmarks_mm,
        wireframe_points_mm=tgt.wireframe_points_mm,
        wireframe_faces=tgt.wireframe_faces,
        triangle_material=tgt.triangle_material,
        materials=materials,
    )


def random_materials(
    tgt: _fresh.SynthTarget, rng: np.random.Generator, strength: float = 1.0
) -> _fresh.SynthTarget:
    """A copy of ``tgt`` whose materials are drawn about its own
    (:func:`fresh.targets.randomize_material`)."""
    out = []
    for i, m in enumerate(np.asarray(tgt.materials, dtype=np.float64)):
        base = targets_data.Material(f"m{i}", (m[0], m[1], m[2]), m[3], m[4])
        out.append(targets_data.randomize_material(base, rng, strength).values())
    return _with_materials(tgt, out)


def random_sensor(rng: np.random.Generator) -> dict[str, Any]:
    """An event sensor drawn for one training segment, around fresh's default sensor and
    beyond it, so that models do not learn one simulator's look: contrast thresholds
    (mean 0.15–0.35 log units, ON/OFF ratio 0.8–1.25, per-pixel mismatch σ 0.01–0.06,
    per-event noise σ 0–0.04), refractory period 0–1 ms, background activity 0.02–2 Hz
    and hot pixels 0–5e-4 (log-uniform / uniform), the photoreceptor's bandwidth
    30–3,000 Hz at full intensity (log-uniform), leak events 0–0.3 Hz and shot noise
    0.01–1 Hz in the dark (v2e's effects, :class:`fresh._fresh.EventSimulator`)."""

    def log_uniform(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    c = float(rng.uniform(0.15, 0.35))
    ratio = log_uniform(0.8, 1.25)
    return {
        "threshold_pos_log": c * math.sqrt(ratio),
        "threshold_neg_log": c / math.sqrt(ratio),
        "threshold_sigma_log": float(rng.uniform(0.01, 0.06)),
        "threshold_noise_log": float(rng.uniform(0.0, 0.04)),
        "refractory_us": int(rng.uniform(0, 1000)),
        "background_rate_hz": log_uniform(0.02, 2.0),
        "hot_pixel_fraction": float(rng.uniform(0.0, 5e-4)),
        "cutoff_hz": log_uniform(30.0, 3000.0),
        "leak_rate_hz": float(rng.uniform(0.0, 0.3)),
        "shot_noise_rate_hz": log_uniform(0.01, 1.0),
    }


def random_camera_noise(rng: np.random.Generator) -> dict[str, Any]:
    """The RGB sensor drawn for one training segment: full well 2,000–20,000 electrons
    (log-uniform: the shot noise of a small and of a large pixel), read noise 1–10
    electrons, dark current 0–50 electrons per exposure, and an exposure time of 0 to
    one frame period (uniform: motion blur from none to a frame's motion)."""
    return {
        "full_well_e": float(np.exp(rng.uniform(np.log(2000.0), np.log(20000.0)))),
        "read_noise_e": float(rng.uniform(1.0, 10.0)),
        "dark_current_e": float(rng.uniform(0.0, 50.0)),
        "exposure_time_us": int(rng.uniform(0.0, FRAME_PERIOD_US)),
    }


def _random_rotation(rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """A rotation drawn uniformly from SO(3) (a normalised 4-D Gaussian quaternion)."""
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _unit_in_cone(
    rng: np.random.Generator, axis: npt.ArrayLike, cone_deg: float
) -> npt.NDArray[np.float64]:
    """A unit vector drawn uniformly from the spherical cap of ``cone_deg`` about ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    cos_t = rng.uniform(math.cos(math.radians(cone_deg)), 1.0)
    phi = rng.uniform(0.0, 2.0 * math.pi)
    # Any two unit vectors orthogonal to the axis.
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    return cos_t * a + sin_t * (math.cos(phi) * u + math.sin(phi) * v)


def plan_train(
    target: TargetLike,
    distance: str,
    *,
    frames: int | None = None,
    seed: int = 0,
    motion: str = "routine",
    event_step_px: float = 0.0,
) -> SequenceSpec:
    """A training set of ``target`` at ``distance`` ("close"/"far"), without camera
    effects (no glare, flare or bloom: the recipe keeps harsh lighting out of training).

    ``motion="routine"``: the paper's training routine, x in 20° steps and a full 360°
    turn about y at 1°/frame for each, under diffuse light (strong ambient, weak sun);
    ``frames`` truncates its 18 × 360 = 6480 frames. Each view turns about one model
    axis, so it is seen with one motion only.

    ``motion="tumble"``: segments of :data:`TUMBLE_SEGMENT_FRAMES` frames, each from an
    orientation drawn uniformly from SO(3), turning about an axis drawn uniformly from
    the sphere at a constant speed drawn from :data:`TUMBLE_SPEED_DEG_PER_FRAME`, lit by
    the sun from a direction drawn within :data:`TUMBLE_SUN_CONE_DEG` of the direction
    behind the camera (weak ambient fill). The views, motions and shading that the test
    trajectories have and the routine lacks; ``frames`` defaults to
    :data:`TUMBLE_FRAMES`. Seeded by ``seed``, the target and the distance.

    Each sweep or segment starts with a warm-up render at which the event simulator
    restarts, so its first frame still has a full event window.
    """
    tgt = get_target(target)
    name = tgt.name
    if distance not in ("close", "far"):
        raise FreshValueError(f"distance: expected close or far, got {distance!r}")
    if motion not in MOTIONS:
        raise FreshValueError(f"motion: expected routine, tumble or random, got {motion!r}")
    default = {"routine": 18 * 360, "tumble": TUMBLE_FRAMES, "random": RANDOM_FRAMES}[motion]
    exposure = 1.0
    offsets: list[npt.NDArray[np.float64]] = []
    total = default if frames is None else frames
    if total < 1:
        raise FreshValueError(f"frames: expected at least 1, got {total}")
    z_mm = distances_mm(tgt)[distance]
    rots: list[npt.NDArray[np.float64]] = []
    suns: list[npt.NDArray[np.float64]] = []
    restarts: list[int] = []
    sensors: tuple[dict[str, Any], ...] = ()
    cameras: tuple[dict[str, Any], ...] = ()
    if motion == "routine":
        # One render step per frame, plus a warm-up step (y = -1°) before each sweep.
        for n in range(total):
            xi, yi = divmod(n, 360)
            rx = rotation_matrix([1, 0, 0], math.radians(xi * 20.0))
            if yi == 0:
                restarts.append(len(rots))
                rots.append(rotation_matrix([0, 1, 0], math.radians(-1.0)) @ rx)
            rots.append(rotation_matrix([0, 1, 0], math.radians(float(yi))) @ rx)
        suns = [ROUTINE_SUN_DIRECTION_CAM] * len(rots)
        light = (ROUTINE_SUN_IRRADIANCE, ROUTINE_AMBIENT_IRRADIANCE)
        label = "train"
    elif motion == "tumble":
        rng = np.random.default_rng([seed, _target_index(name), ("close", "far").index(distance)])
        behind_camera = np.array([0.0, 0.0, -1.0])
        for n0 in range(0, total, TUMBLE_SEGMENT_FRAMES):
            start = _random_rotation(rng)
            axis = _unit_in_cone(rng, [0.0, 0.0, 1.0], 180.0)
            speed = rng.uniform(*TUMBLE_SPEED_DEG_PER_FRAME)
            sun = _unit_in_cone(rng, behind_camera, TUMBLE_SUN_CONE_DEG)
            count = min(TUMBLE_SEGMENT_FRAMES, total - n0)
            restarts.append(len(rots))
            for k in range(-1, count):
                rots.append(rotation_matrix(axis, math.radians(speed * k)) @ start)
                suns.append(sun)
        light = (TUMBLE_SUN_IRRADIANCE, TUMBLE_AMBIENT_IRRADIANCE)
        label = "train-tumble"
    else:
        # Domain randomisation: per sequence the materials, light levels and exposure;
        # per segment the view, the spin, the sun, the distance over the class's range
        # and the target's place in the image (drifting across it).
        rng = np.random.default_rng(
            [seed, _target_index(name), ("close", "far").index(distance), 2]
        )
        d = distances_mm(target)
        mid = 0.5 * (d["close"] + d["far"])
        z_range = (0.75 * d["close"], mid) if distance == "close" else (mid, 1.25 * d["far"])
        behind_camera = np.array([0.0, 0.0, -1.0])
        f_px = float(K_FRESH[0, 0])
        c_px = np.array([K_FRESH[0, 2], K_FRESH[1, 2]])
        half = 0.5 * RANDOM_CENTRE_FRACTION * np.array([WIDTH, HEIGHT])
        radius_mm = float(np.linalg.norm(np.asarray(tgt.landmarks_mm), axis=1).max())
        for n0 in range(0, total, TUMBLE_SEGMENT_FRAMES):
            start = _random_rotation(rng)
            axis = _unit_in_cone(rng, [0.0, 0.0, 1.0], 180.0)
            speed = rng.uniform(*TUMBLE_SPEED_DEG_PER_FRAME)
            sun = _unit_in_cone(rng, behind_camera, RANDOM_SUN_CONE_DEG)
            z = float(np.exp(rng.uniform(np.log(z_range[0]), np.log(z_range[1]))))
            # the landmarks' sphere stays (nearly) in the image: the centre moves by at
            # most what the image leaves around it
            r_px = f_px * radius_mm / z
            room = np.maximum(0.0, 0.5 * np.array([WIDTH, HEIGHT]) - 0.9 * r_px - RANDOM_DRIFT_PX)
            lim = np.minimum(half, room)
            uv0 = c_px + rng.uniform(-lim, lim)
            drift = np.clip(
                rng.normal(0, RANDOM_DRIFT_PX / 2, 2), -RANDOM_DRIFT_PX, RANDOM_DRIFT_PX
            )
            count = min(TUMBLE_SEGMENT_FRAMES, total - n0)
            restarts.append(len(rots))
            for k in range(-1, count):
                rots.append(rotation_matrix(axis, math.radians(speed * k)) @ start)
                suns.append(sun)
                uv = uv0 + drift * (k / TUMBLE_SEGMENT_FRAMES)
                offsets.append(
                    np.array([(uv[0] - c_px[0]) * z / f_px, (uv[1] - c_px[1]) * z / f_px, z])
                )
        light = (
            float(rng.uniform(0.5, 1.5)) * math.pi,
            float(rng.uniform(0.05, 0.6)),
        )
        exposure = float(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
        tgt = random_materials(tgt, rng)
        # the event sensor per segment, from a stream of its own (the draws above stay)
        sensor_rng = np.random.default_rng(
            [seed, _target_index(name), ("close", "far").index(distance), 3]
        )
        sensors = tuple(random_sensor(sensor_rng) for _ in restarts)
        cameras = tuple(random_camera_noise(sensor_rng) for _ in restarts)
        label = "train-random"
    mats = np.zeros((len(rots), 4, 4))
    mats[:, :3, :3] = rots
    mats[:, :3, 3] = np.asarray(offsets) if offsets else [0.0, 0.0, z_mm]
    mats[:, 3, 3] = 1.0
    return SequenceSpec(
        name=f"{name}-{label}-{distance}",
        target=name,
        split="train",
        camera_from_model=mats,
        sun_direction_cam=np.array(suns, dtype=np.float64),
        frames=total,
        substeps=1,
        sun_irradiance=light[0],
        ambient_irradiance=light[1],
        exposure=exposure,
        camera_effects=False,
        restart_steps=tuple(restarts),
        segment_sensors=sensors,
        segment_cameras=cameras,
        event_step_px=_non_negative("event_step_px", event_step_px, float),
        seed=seed,
        target_object=tgt if motion == "random" or not _procedural(target) else None,
    )


def ranges_from_mask(mask: npt.ArrayLike) -> list[tuple[int, int]]:
    """Inclusive ``(first, last)`` index ranges of the True runs of ``mask``."""
    m = np.asarray(mask, dtype=bool)
    if m.size == 0:
        return []
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


def _event_frames(
    t: npt.NDArray[np.int64],
    x: npt.NDArray[np.uint16],
    y: npt.NDArray[np.uint16],
    p: npt.NDArray[np.uint8],
    timestamps_us: npt.NDArray[np.int64],
) -> npt.NDArray[np.uint8]:
    """FRESH event frames over the windows ``[tau_n - window, tau_n)`` of the RGB frames."""
    from fresh import events as fe

    fr = fe.frames(
        t=t,
        x=x,
        y=y,
        p=p,
        width=WIDTH,
        height=HEIGHT,
        mode="fresh",
        timestamps_us=timestamps_us,
        window_us=FRAME_PERIOD_US,
    )
    return np.asarray(fr.frames, dtype=np.uint8)


#: Where :func:`run_sequence` hands each image when it keeps none:
#: ``sink(kind, n, image)``, kind ``"rgb"`` (H×W×3) or ``"event"`` (H×W), n the frame.
FrameSink = Callable[[str, int, npt.NDArray[np.uint8]], None]


@dataclass
class SynthResult:
    """What :func:`run_sequence` produced, in memory (also what was written). With a
    sink, ``rgb``, ``masks`` and ``event_frames`` stay empty."""

    spec: SequenceSpec
    rgb: list[npt.NDArray[np.uint8]] = field(default_factory=list)
    masks: list[npt.NDArray[np.bool_]] = field(default_factory=list)
    events: npt.NDArray[Any] = field(default_factory=lambda: np.zeros(0, EVENT_DTYPE))
    event_frames: npt.NDArray[np.uint8] | None = None
    timestamps_us: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    saturated_fraction: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    sun_angle_deg: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    angular_speed_deg_s: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    periods: Periods = field(default_factory=Periods)
    labels: Labels | None = None


GENERATOR_VERSION = 2
"""Bumped when the renderer, camera model or event simulator make other images from the
same plan (cached sets made before are then made again)."""


def spec_fingerprint(spec: SequenceSpec) -> str:
    """A digest of everything that decides a sequence's images: the plan (poses, sun,
    light, exposure, steps, seed), the target (mesh, materials, landmarks) and
    :data:`GENERATOR_VERSION`."""
    import hashlib

    h = hashlib.sha256(f"v{GENERATOR_VERSION} {spec.name} {spec.split} {spec.frames} ".encode())
    h.update(
        f"{spec.substeps} {spec.period_us} {spec.sun_irradiance} {spec.ambient_irradiance} "
        f"{spec.exposure} {spec.camera_effects} {spec.restart_steps} {spec.seed}".encode()
    )
    if spec.events_see_lens and spec.camera_effects:
        h.update(b" events see the lens")
    if spec.exposure_time_us or spec.event_step_px:
        h.update(
            f" exposure {spec.exposure_time_us} us, event step {spec.event_step_px} px".encode()
        )
    if spec.segment_sensors or spec.segment_cameras:
        h.update(json.dumps([spec.segment_sensors, spec.segment_cameras], sort_keys=True).encode())
    h.update(np.ascontiguousarray(spec.camera_from_model, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(spec.sun_direction_cam, dtype=np.float64).tobytes())
    tgt = spec.target_object if spec.target_object is not None else get_target(spec.target)
    for a in (
        tgt.vertices_mm,
        tgt.triangles,
        tgt.triangle_material,
        tgt.materials,
        tgt.landmarks_mm,
    ):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _frame_steps(spec: SequenceSpec) -> list[int]:
    """The render step of each RGB frame: ``frame_step`` for test sequences, the steps
    that are not warm-ups for training sets."""
    if spec.split == "test":
        return [spec.frame_step(n) for n in range(spec.frames)]
    restarts = set(spec.restart_steps)
    return [j for j in range(len(spec.camera_from_model)) if j not in restarts][: spec.frames]


def _angular_speed_deg_s(spec: SequenceSpec) -> npt.NDArray[np.float64]:
    """Angular speed at each RGB frame (central difference over render steps, one-sided
    where the next step starts a new sweep), deg/s."""
    r = spec.camera_from_model[:, :3, :3]
    out = np.zeros(spec.frames)
    dt_s = spec.period_us / spec.substeps * 1e-6
    restarts = set(spec.restart_steps)
    for n, j in enumerate(_frame_steps(spec)):
        j = min(j, len(r) - 1)
        a, b = max(j - 1, 0), min(j + 1, len(r) - 1)
        if b in restarts:
            b = j
        rel = r[b] @ r[a].T
        c = np.clip((np.trace(rel) - 1.0) / 2.0, -1.0, 1.0)
        out[n] = math.degrees(math.acos(c)) / ((b - a) * dt_s) if b > a else 0.0
    return out


BLUR_STEP_PX = 1.0
"""Motion blur: the most a target point may move between two of a frame's renders, px."""
MAX_BLUR_RENDERS = 32
"""Motion blur: the most renders averaged into one frame."""
MAX_EVENT_RENDERS = 16
"""Adaptive event renders: the most renders per planned step (the step's own included)."""


def pose_between(
    a: npt.NDArray[np.float64], b: npt.NDArray[np.float64], f: float
) -> npt.NDArray[np.float64]:
    """The pose a fraction ``f`` of the way from ``a`` to ``b`` (4×4 ``camera_from_model``):
    the rotation along the geodesic (the relative rotation's quaternion, scalar part
    ≥ 0, so the shorter way), the translation on the straight line."""
    out = np.eye(4)
    w, *v = rotation_to_quaternion(b[:3, :3] @ a[:3, :3].T)
    sin_half = float(np.linalg.norm(v))
    angle = 2.0 * math.atan2(sin_half, float(w))
    out[:3, :3] = rotation_matrix(v, f * angle) @ a[:3, :3] if sin_half > 0 else a[:3, :3]
    out[:3, 3] = (1.0 - f) * a[:3, 3] + f * b[:3, 3]
    return out


def _segment_of(spec: SequenceSpec, j: int) -> tuple[int, int]:
    """The first and last step of the stretch of continuous motion holding step ``j``
    (a training segment, from its warm-up step; a test sequence is one stretch)."""
    n = len(spec.camera_from_model)
    lo, hi = 0, n - 1
    for r in spec.restart_steps:
        if r <= j:
            lo = max(lo, r)
        else:
            hi = min(hi, r - 1)
    return lo, hi


def _pose_at(spec: SequenceSpec, x: float, lo: int, hi: int) -> npt.NDArray[np.float64]:
    """The pose at fractional step ``x``, clamped to the steps ``lo``..``hi``."""
    x = min(max(x, float(lo)), float(hi))
    i = min(math.floor(x), hi)
    f = x - i
    if f <= 0.0 or i >= hi:
        return np.asarray(spec.camera_from_model[i], dtype=np.float64)
    return pose_between(spec.camera_from_model[i], spec.camera_from_model[i + 1], f)


def _motion_px(points_mm: npt.NDArray[np.float64], a: Any, b: Any) -> float:
    """The largest image motion of ``points_mm`` between poses ``a`` and ``b``, px (0 for
    points behind the camera in either)."""
    pa = project(points_mm, np.asarray(a)[None], K_FRESH)[0]
    pb = project(points_mm, np.asarray(b)[None], K_FRESH)[0]
    d = np.linalg.norm(pa - pb, axis=1)
    d = d[np.isfinite(d)]
    return float(d.max()) if len(d) else 0.0


def _probe_points(tgt: Any) -> npt.NDArray[np.float64]:
    """Up to 256 of the target's vertices and its landmarks: the points whose image
    motion decides how many renders a blur or an event step needs."""
    v = np.asarray(tgt.vertices_mm, dtype=np.float64)
    if len(v) > 256:
        v = v[np.linspace(0, len(v) - 1, 256).astype(np.int64)]
    return np.concatenate([v, np.asarray(tgt.landmarks_mm, dtype=np.float64)])


def run_sequence(
    spec: SequenceSpec,
    *,
    harsh_fraction: float = 0.05,
    flare_max_angle_deg: float = 35.0,
    low_motion_deg_s: float = 8.0,
    progress: bool = True,
    sim_options: dict[str, Any] | None = None,
    sink: FrameSink | None = None,
) -> SynthResult:
    """Renders, exposes and simulates events for ``spec``; nothing is written.

    Without ``sink`` every image is kept in the result (``rgb``, ``masks``,
    ``event_frames``). With one, each image goes to ``sink(kind, n, image)`` (kind
    ``"rgb"`` as soon as frame n is exposed, ``"event"`` after the run, in batches of
    windows) and the result keeps none, so that memory stays bounded by the event
    stream: the paper's 6,480-frame training routine held 18.6 GB of images otherwise.
    """
    tgt = spec.target_object if spec.target_object is not None else get_target(spec.target)
    opts = {"seed": spec.seed}
    opts.update(sim_options or {})
    sim = _fresh.EventSimulator(WIDTH, HEIGHT, **opts)
    res = SynthResult(spec=spec)
    cols: list[tuple[Any, Any, Any, Any]] = []
    frame_of_step = {j: n for n, j in enumerate(_frame_steps(spec))}
    if spec.split == "test":
        n_steps = spec.frame_step(spec.frames - 1) + 1
        step_t = [spec.step_t_us(j) for j in range(n_steps)]
    else:
        # One step per frame, warm-up steps share the time grid (frames 1 period apart).
        n_steps = len(spec.camera_from_model)
        step_t = [(j + 1) * spec.period_us for j in range(n_steps)]
    ts = np.zeros(spec.frames, dtype=np.int64)
    sat = np.zeros(spec.frames)
    sun_ang = np.zeros(spec.frames)
    it: Iterable[int] = range(n_steps)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"making {spec.name}", unit="step", leave=False)
    restart_set = set(spec.restart_steps)
    for what, per_segment in (("sensors", spec.segment_sensors), ("cameras", spec.segment_cameras)):
        if per_segment and len(per_segment) != len(spec.restart_steps):
            raise FreshValueError(
                f"{spec.name}: {len(per_segment)} segment {what} for "
                f"{len(spec.restart_steps)} restart steps"
            )
    segment_sensor = dict(zip(spec.restart_steps, spec.segment_sensors, strict=False))
    segment_camera = dict(zip(spec.restart_steps, spec.segment_cameras, strict=False))
    camera_noise: dict[str, Any] = {}
    exposure_time_us = spec.exposure_time_us
    probe = (
        _probe_points(tgt)
        if spec.exposure_time_us
        or spec.event_step_px
        or any(c.get("exposure_time_us") for c in spec.segment_cameras)
        else None
    )
    # µs per planned step (test: substeps per frame; training: one step per frame)
    step_us = spec.period_us / spec.substeps if spec.split == "test" else float(spec.period_us)

    def render(pose: Any, sun: list[float]) -> tuple[Any, Any]:
        return tgt.render(  # type: ignore[no-any-return]
            pose,
            K=K_FRESH,
            width=WIDTH,
            height=HEIGHT,
            sun_direction_cam=sun,
            sun_irradiance=spec.sun_irradiance,
            ambient_irradiance=spec.ambient_irradiance,
        )

    def luminance(radiance: Any, optics: dict[str, Any]) -> Any:
        if spec.camera_effects and spec.events_see_lens:
            # the event camera's lens scatters and flares as the RGB camera's does
            return _fresh.synth_lens_luminance(radiance, **optics)
        return np.ascontiguousarray(
            radiance @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32), dtype=np.float32
        ) * np.float32(spec.exposure)

    for j in it:
        pose = spec.camera_from_model[j]
        sun = [float(v) for v in spec.sun_direction_cam[j]]
        radiance, depth = render(pose, sun)
        # the optics of both cameras (the lens's flare cone with camera effects)
        optics: dict[str, Any] = {"K": K_FRESH, "sun_direction_cam": sun, "exposure": spec.exposure}
        if spec.camera_effects:
            optics["flare_max_angle_deg"] = flare_max_angle_deg
        lum = luminance(radiance, optics)
        if j in restart_set:
            # the segment's sensor (its options over the defaults), then the caller's
            segment = segment_sensor.get(j, {})
            camera_noise = dict(segment_camera.get(j, {}))
            exposure_time_us = int(camera_noise.pop("exposure_time_us", spec.exposure_time_us))
            sim = _fresh.EventSimulator(WIDTH, HEIGHT, **{**segment, **opts, "seed": spec.seed + j})
        elif spec.event_step_px > 0 and j > 0 and probe is not None:
            # adaptive renders between the last step and this one (ESIM's sampling)
            prev = spec.camera_from_model[j - 1]
            moved = _motion_px(probe, prev, pose)
            n_sub = min(MAX_EVENT_RENDERS, max(1, math.ceil(moved / spec.event_step_px)))
            for k in range(1, n_sub):
                f = k / n_sub
                mid, _ = render(pose_between(prev, pose, f), sun)
                t_mid = step_t[j - 1] + round(f * (step_t[j] - step_t[j - 1]))
                cols.append(sim.step(luminance(mid, optics), int(t_mid)))
        cols.append(sim.step(lum, step_t[j]))
        frame_n = frame_of_step.get(j)
        if frame_n is None:
            continue
        if exposure_time_us > 0 and probe is not None:
            # motion blur: the mean radiance over the exposure, centred on the frame
            lo, hi = _segment_of(spec, j)
            half = 0.5 * exposure_time_us / step_us
            start, end = _pose_at(spec, j - half, lo, hi), _pose_at(spec, j + half, lo, hi)
            n_blur = min(
                MAX_BLUR_RENDERS, max(1, math.ceil(_motion_px(probe, start, end) / BLUR_STEP_PX))
            )
            if n_blur > 1:
                acc = np.zeros_like(radiance)
                for k in range(n_blur):
                    x = j - half + (k + 0.5) / n_blur * 2.0 * half
                    acc += render(_pose_at(spec, x, lo, hi), sun)[0]
                radiance = np.ascontiguousarray(acc / np.float32(n_blur), dtype=np.float32)
        if spec.camera_effects:
            rgb = _fresh.synth_expose(radiance, **optics)
        else:
            noise = (
                {**camera_noise, "noise_seed": spec.seed * 1_000_003 + frame_n}
                if camera_noise
                else {}
            )
            rgb = _fresh.synth_expose(
                radiance, **optics, bloom_strength=0.0, glare_strength=0.0, flare_strength=0.0,
                **noise,
            )  # fmt: skip
        mask = np.isfinite(depth)
        if sink is None:
            res.rgb.append(rgb)
            res.masks.append(mask)
        else:
            sink("rgb", frame_n, rgb)
        ts[frame_n] = step_t[j]
        covered = int(mask.sum())
        sat[frame_n] = float((rgb[mask].max(axis=-1) == 255).sum()) / covered if covered else 0.0
        s = np.asarray(sun)
        sun_ang[frame_n] = math.degrees(math.acos(float(np.clip(s[2] / np.linalg.norm(s), -1, 1))))
    t = np.concatenate([c[0] for c in cols]) if cols else np.zeros(0, np.int64)
    ev = np.zeros(len(t), dtype=EVENT_DTYPE)
    if len(t):
        ev["t"] = t
        ev["x"] = np.concatenate([c[1] for c in cols])
        ev["y"] = np.concatenate([c[2] for c in cols])
        ev["p"] = np.concatenate([c[3] for c in cols])
    res.events = ev
    res.timestamps_us = ts
    res.saturated_fraction = sat
    res.sun_angle_deg = sun_ang
    res.angular_speed_deg_s = _angular_speed_deg_s(spec)
    if sink is None:
        res.event_frames = _event_frames(ev["t"], ev["x"], ev["y"], ev["p"], ts)
    else:
        for a in range(0, spec.frames, EVENT_FRAME_BATCH):
            b = min(a + EVENT_FRAME_BATCH, spec.frames)
            # The events of windows [ts[a] - period, ts[b - 1]): the stream is in time order.
            lo, hi = np.searchsorted(ev["t"], [ts[a] - FRAME_PERIOD_US, ts[b - 1]])
            part = ev[lo:hi]
            frames = _event_frames(part["t"], part["x"], part["y"], part["p"], ts[a:b])
            for n, img in enumerate(frames, start=a):
                sink("event", n, img)
    if spec.camera_effects:
        harsh = (sat >= harsh_fraction) | (sun_ang < flare_max_angle_deg)
    else:
        harsh = np.zeros(spec.frames, dtype=bool)
    low = res.angular_speed_deg_s < low_motion_deg_s
    res.periods = Periods(harsh_lighting=ranges_from_mask(harsh), low_motion=ranges_from_mask(low))
    # Labels.
    landmarks = np.asarray(tgt.landmarks_mm, dtype=np.float64)
    frame_steps = sorted(frame_of_step, key=lambda j: frame_of_step[j])
    poses = spec.camera_from_model[frame_steps]
    kp = project(landmarks, poses, K_FRESH)
    res.labels = Labels(
        landmarks_3d=landmarks,
        wireframe_points=np.asarray(tgt.wireframe_points_mm, dtype=np.float64),
        wireframe_faces=[np.asarray(f, dtype=np.int64) for f in tgt.wireframe_faces],
        K=K_FRESH.copy(),
        filenames_rgb=[f"{frame_n:05d}_rgb.png" for frame_n in range(spec.frames)],
        filenames_event=[f"{frame_n:05d}_event.png" for frame_n in range(spec.frames)],
        camera_from_model=poses,
        keypoints=kp,
        bbox=bbox_from_keypoints(kp),
    )
    return res


def _write_png(path: Path, img: npt.NDArray[np.uint8]) -> None:
    import cv2

    bgr = img[..., ::-1] if img.ndim == 3 else img
    if not cv2.imwrite(os.fspath(path), np.ascontiguousarray(bgr)):
        raise OSError(f"could not write {path}")


def _subset(labels: Labels, idx: Sequence[int]) -> Labels:
    i = list(idx)
    return Labels(
        landmarks_3d=labels.landmarks_3d,
        wireframe_points=labels.wireframe_points,
        wireframe_faces=labels.wireframe_faces,
        K=labels.K,
        filenames_rgb=[labels.filenames_rgb[k] for k in i],
        filenames_event=[labels.filenames_event[k] for k in i],
        camera_from_model=labels.camera_from_model[i],
        keypoints=labels.keypoints[i],
        bbox=np.asarray(labels.bbox, dtype=np.int64)[i],
    )


def write_result(res: SynthResult, out: os.PathLike[str] | str) -> Path:
    """Writes ``res`` in the FRESH layout under ``out / res.spec.name``; returns it."""
    if res.labels is None or res.event_frames is None or len(res.rgb) != res.spec.frames:
        raise FreshValueError(
            "write_result: the result holds no images (run_sequence ran with a sink); "
            "use make_sequence to write while rendering"
        )
    seq = _sequence_dir(res.spec, out)
    for n in range(res.spec.frames):
        _write_png(seq / "frames" / f"{n:05d}_rgb.png", res.rgb[n])
        _write_png(seq / "frames" / f"{n:05d}_event.png", res.event_frames[n])
    _write_meta(res, seq)
    return seq


def _sequence_dir(spec: SequenceSpec, out: os.PathLike[str] | str) -> Path:
    seq = Path(out) / spec.name
    (seq / "frames").mkdir(parents=True, exist_ok=True)
    (seq / "events").mkdir(exist_ok=True)
    return seq


def _write_meta(res: SynthResult, seq: Path) -> None:
    """Everything of a sequence but its images: labels, periods, timestamps, events."""
    assert res.labels is not None
    if res.spec.split == "test":
        write_labels(res.labels, seq / "test.json")
    else:
        test_idx = list(range(0, res.spec.frames, 5))
        train_idx = [n for n in range(res.spec.frames) if n % 5]
        write_labels(_subset(res.labels, train_idx), seq / "train.json")
        write_labels(_subset(res.labels, test_idx), seq / "test.json")
    write_periods(res.periods, seq / "periods.json")
    with open(seq / "timestamps.txt", "w", encoding="utf-8", newline="\n") as fh:
        for n, t in enumerate(res.timestamps_us):
            fh.write(f"{n:05d}_rgb.png, {int(t)}\n")
    # "t,x,y,p" lines without a header, by the native text encoder: np.savetxt wrote
    # 0.3 M events/s, so a tumbling training set (180 M events) spent most of its
    # 18 minutes formatting text; the same set now takes under 5
    fresh_events.write(seq / "events" / "events.txt", res.events, format="csv", header=False)


def make_sequence(
    out: os.PathLike[str] | str,
    spec: SequenceSpec,
    *,
    progress: bool = True,
    **options: Any,
) -> SynthResult:
    """Plans nothing: runs ``spec`` (see :func:`run_sequence`) and writes it in the FRESH
    layout under ``out / spec.name``, each image as soon as it is made (the result keeps
    no images)."""
    seq = _sequence_dir(spec, out)

    def sink(kind: str, n: int, image: npt.NDArray[np.uint8]) -> None:
        _write_png(seq / "frames" / f"{n:05d}_{kind}.png", image)

    res = run_sequence(spec, progress=progress, sink=sink, **options)
    _write_meta(res, seq)
    return res


def _made_stamp(out: os.PathLike[str] | str, spec: SequenceSpec) -> Path:
    return Path(out) / spec.name / ".complete"


def _stamp_text(spec: SequenceSpec, options: dict[str, Any]) -> str:
    """What :func:`mark_made` writes: the spec's fingerprint and the options of
    :func:`run_sequence` that change the images (a sensor's ``sim_options``, ...)."""
    text = f"spec={spec_fingerprint(spec)}\n"
    if options:
        text += f"options={json.dumps(options, sort_keys=True)}\n"
    return text


def is_made(out: os.PathLike[str] | str, spec: SequenceSpec, **options: Any) -> bool:
    """Whether ``out / spec.name`` holds this very sequence, complete: it was stamped by
    :func:`mark_made` with the same :func:`spec_fingerprint` and the same ``options`` of
    :func:`run_sequence` (another plan, target, generator version or sensor, or a
    sequence cut off while it was written, is not made)."""
    stamp = _made_stamp(out, spec)
    return stamp.is_file() and stamp.read_text() == _stamp_text(spec, options)


def mark_made(out: os.PathLike[str] | str, spec: SequenceSpec, **options: Any) -> None:
    """Stamps ``out / spec.name`` as a complete rendering of ``spec`` with ``options``
    (after :func:`make_sequence`)."""
    _made_stamp(out, spec).write_text(_stamp_text(spec, options))


def unmark_made(out: os.PathLike[str] | str, spec: SequenceSpec) -> None:
    """Removes the stamp of :func:`mark_made` (the sequence is made again)."""
    _made_stamp(out, spec).unlink(missing_ok=True)


def ensure_made(
    out: os.PathLike[str] | str, spec: SequenceSpec, *, progress: bool = False, **options: Any
) -> Path:
    """``out / spec.name``, made (:func:`make_sequence` with ``options``) and stamped
    unless it holds this very sequence already (:func:`is_made`)."""
    if not is_made(out, spec, **options):
        make_sequence(out, spec, progress=progress, **options)
        mark_made(out, spec, **options)
    return Path(out) / spec.name
