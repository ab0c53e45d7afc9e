"""End-to-end tests of fresh.synth: layout, labels, lighting and motion conditions."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

_fresh = pytest.importorskip("fresh._fresh")
if not hasattr(_fresh, "SynthTarget"):  # bindings not wired into this build yet
    pytest.skip("fresh._fresh has no synth bindings", allow_module_level=True)

from fresh import dataset, synth  # noqa: E402
from fresh.exceptions import FreshValueError  # noqa: E402

FRAMES = 20


@pytest.fixture(scope="module")
def satty1() -> synth.SynthResult:
    spec = synth.plan_test("satty", 1, "far", frames=FRAMES, substeps=1, seed=3)
    return synth.run_sequence(spec, progress=False)


def test_sequence_round_trips_and_passes_the_checker(satty1, tmp_path):
    path = synth.write_result(satty1, tmp_path)
    assert path.name == "satty-1-far"
    report = dataset.check(path)
    assert report.ok, report.problems
    seq = dataset.open_sequence(path)
    assert len(seq) == FRAMES
    labels = seq.labels
    assert labels.num_landmarks == 18
    assert labels == satty1.labels
    np.testing.assert_allclose(labels.K, synth.K_FRESH)
    assert seq.rgb(0).shape == (720, 800, 3)
    assert seq.event(0).shape[:2] == (720, 800)
    names, t_us = dataset.read_timestamps(seq.timestamps_path)
    assert names[0] == "00000_rgb.png"
    np.testing.assert_array_equal(t_us, satty1.timestamps_us)
    assert np.all(np.diff(t_us) == synth.FRAME_PERIOD_US)
    periods = dataset.read_periods(path / "periods.json")
    assert periods == satty1.periods
    lines = (path / "events" / "events.txt").read_text().splitlines()
    assert len(lines) == len(satty1.events)
    t, x, y, p = (int(v) for v in lines[0].split(","))
    e = satty1.events[0]
    assert (t, x, y, p) == (e["t"], e["x"], e["y"], e["p"])


def test_streamed_writing_equals_the_in_memory_result(satty1, tmp_path, monkeypatch):
    # make_sequence writes each image as it is made and keeps none; event frames in
    # batches (3 here, so that batches split the windows). The files must be the same
    # bytes as writing the in-memory result.
    kept = synth.write_result(satty1, tmp_path / "kept")
    monkeypatch.setattr(synth, "EVENT_FRAME_BATCH", 3)
    res = synth.make_sequence(tmp_path / "streamed", satty1.spec, progress=False)
    assert res.rgb == [] and res.masks == [] and res.event_frames is None
    streamed = tmp_path / "streamed" / kept.name
    names = sorted(p.relative_to(kept) for p in kept.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(streamed) for p in streamed.rglob("*") if p.is_file())
    assert len(names) > 2 * FRAMES
    for name in names:
        assert (kept / name).read_bytes() == (streamed / name).read_bytes(), name
    with pytest.raises(FreshValueError, match="holds no images"):
        synth.write_result(res, tmp_path / "again")


def test_glare_frame_saturates_while_events_outline_the_body(satty1):
    sat = satty1.saturated_fraction
    n = int(np.argmax(sat))
    assert sat[n] > 0.2, sat
    assert satty1.periods.mask("harsh_lighting", FRAMES)[n]
    rgb, mask = satty1.rgb[n], satty1.masks[n]
    saturated = rgb.max(axis=-1) == 255
    # The saturated pixels are on the target or where its blooming charge spills over
    # its edge (the veil is dimmer than full well).
    import cv2

    near = cv2.dilate(mask.astype(np.uint8), np.ones((17, 17), np.uint8)) > 0
    assert saturated[near].sum() > 0.95 * saturated.sum()
    assert saturated[mask].sum() > 0.5 * saturated.sum()
    # The silhouette still shows in the events of that frame.
    ef = satty1.event_frames[n].astype(np.int16)
    active = ef != 127
    grown = active.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            grown |= np.roll(np.roll(active, dy, 0), dx, 1)
    inner = mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            inner &= np.roll(np.roll(mask, dy, 0), dx, 1)
    edge = mask & ~inner
    assert edge.sum() > 100
    assert grown[edge].mean() > 0.5, grown[edge].mean()


def test_with_events_see_lens_the_glare_reaches_the_event_sensor(satty1):
    """``events_see_lens``: the event camera's lens scatters the glare around the target
    as the RGB camera's does: in the harsh-lighting frames there are events off the
    target (the moving veil) that a sensor seeing the bare radiance (the default) does
    not make; the RGB frames and the labels are the same either way."""
    import cv2

    assert not satty1.spec.events_see_lens
    lens = synth.run_sequence(dataclasses.replace(satty1.spec, events_see_lens=True),
                              progress=False)  # fmt: skip
    assert synth.spec_fingerprint(lens.spec) != synth.spec_fingerprint(satty1.spec)
    assert all(np.array_equal(a, b) for a, b in zip(lens.rgb, satty1.rgb, strict=True))
    harsh = satty1.periods.mask("harsh_lighting", FRAMES)
    assert harsh.any()
    off_target = []
    for res in (lens, satty1):
        n = 0
        for i in np.flatnonzero(harsh):
            near = cv2.dilate(satty1.masks[i].astype(np.uint8), np.ones((25, 25), np.uint8))
            n += int(((res.event_frames[i] != 127) & (near == 0)).sum())
        off_target.append(n)
    assert off_target[0] > 2 * off_target[1] + 50, off_target
    # what the simulator was fed: the lens's luminance, unclipped, with the veil
    spec = satty1.spec
    j = spec.frame_step(int(np.argmax(satty1.saturated_fraction)))
    tgt = synth.get_target(spec.target)
    radiance, _ = tgt.render(spec.camera_from_model[j], K=synth.K_FRESH, width=synth.WIDTH,
                             height=synth.HEIGHT,
                             sun_direction_cam=[float(v) for v in spec.sun_direction_cam[j]],
                             sun_irradiance=spec.sun_irradiance,
                             ambient_irradiance=spec.ambient_irradiance)  # fmt: skip
    sun = [float(v) for v in spec.sun_direction_cam[j]]
    lens = _fresh.synth_lens_luminance(radiance, K=synth.K_FRESH, sun_direction_cam=sun,
                                       exposure=spec.exposure)  # fmt: skip
    plain = radiance @ np.array([0.2126, 0.7152, 0.0722], np.float32) * spec.exposure
    assert lens.shape == plain.shape and lens.max() > 1.0  # no full well
    assert (lens >= plain - 1e-5).all() and (lens > plain + 1e-3).sum() > 1000


def test_low_motion_frames_have_few_events(satty1):
    low = satty1.periods.mask("low_motion", FRAMES)
    assert low.any() and (~low).any()
    still = satty1.angular_speed_deg_s < 3.0
    assert still.any()
    per_frame = np.array([(f != 127).sum() for f in satty1.event_frames])
    moving = satty1.angular_speed_deg_s > 40
    # What remains in a pause is the background activity (≈ 0.1 Hz · 576k px · 33 ms).
    assert per_frame[still].mean() < 0.2 * per_frame[moving].mean(), per_frame


def test_seeded_runs_are_byte_identical():
    def digest(seed: int) -> str:
        spec = synth.plan_test("cassini", 2, "close", frames=5, substeps=1, seed=seed)
        res = synth.run_sequence(spec, progress=False)
        h = hashlib.sha256(res.events.tobytes())
        for im in res.rgb:
            h.update(im.tobytes())
        return h.hexdigest()

    assert digest(1) == digest(1)
    assert digest(1) != digest(2)


def test_training_routine_and_targets():
    spec = synth.plan_train("soho", "far", frames=8)
    assert spec.frames == 8 and spec.split == "train"
    r = spec.camera_from_model[:, :3, :3]
    # Consecutive frames (after the warm-up step) turn 1° about y.
    rel = r[2] @ r[1].T
    assert np.isclose(np.degrees(np.arccos((np.trace(rel) - 1) / 2)), 1.0)
    for name, count in synth.LANDMARK_COUNTS.items():
        t = _fresh.SynthTarget(name)
        assert t.landmarks_mm.shape == (count, 3)
        assert len(t.wireframe_faces) > 0
    with pytest.raises(ValueError):
        synth.plan_test("hubble", 1, "far")


def test_tumbling_training_set():
    """motion="tumble": seeded segments from uniform orientations about uniform axes at
    speeds in range, each after a warm-up step, the sun within its cone behind the
    camera, no camera effects; rendered, no frame is harsh or slow."""
    seg = synth.TUMBLE_SEGMENT_FRAMES
    spec = synth.plan_train("satty", "close", frames=seg + 3, seed=5, motion="tumble")
    again = synth.plan_train("satty", "close", frames=seg + 3, seed=5, motion="tumble")
    other = synth.plan_train("satty", "close", frames=seg + 3, seed=6, motion="tumble")
    np.testing.assert_array_equal(spec.camera_from_model, again.camera_from_model)
    assert not np.allclose(spec.camera_from_model, other.camera_from_model)
    assert spec.name == "satty-train-tumble-close" and spec.split == "train"
    assert spec.restart_steps == (0, seg + 1)
    assert len(spec.camera_from_model) == spec.frames + 2 and not spec.camera_effects
    r = spec.camera_from_model[:, :3, :3]
    np.testing.assert_allclose(
        r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
    )
    step_deg = [
        np.degrees(np.arccos(np.clip((np.trace(r[j + 1] @ r[j].T) - 1) / 2, -1, 1)))
        for j in range(len(r) - 1)
    ]
    lo, hi = synth.TUMBLE_SPEED_DEG_PER_FRAME
    within = [d for j, d in enumerate(step_deg) if j + 1 not in spec.restart_steps]
    assert all(lo - 1e-9 <= d <= hi + 1e-9 for d in within)
    # One constant speed and one axis per segment; a jump between segments.
    assert np.ptp(within[:seg]) < 1e-6 and step_deg[seg] > hi
    cone = np.cos(np.radians(synth.TUMBLE_SUN_CONE_DEG))
    assert np.all(-spec.sun_direction_cam[:, 2] >= cone - 1e-12)
    assert len({tuple(s) for s in spec.sun_direction_cam}) == 2
    speed = synth._angular_speed_deg_s(spec)
    np.testing.assert_allclose(speed[seg - 1], step_deg[seg - 1] * 30.0, rtol=1e-3)
    res = synth.run_sequence(spec, progress=False)
    assert res.periods.harsh_lighting == [] and res.periods.low_motion == []
    assert len(res.rgb) == spec.frames and res.event_frames is not None
    assert all((f != 127).sum() > 1000 for f in res.event_frames)  # every frame has events
    with pytest.raises(FreshValueError, match="motion: expected routine, tumble or random"):
        synth.plan_train("satty", "close", motion="spin")
    from fresh.cli import main
    from fresh.commands import synth as synth_command

    assert synth_command.MOTIONS == synth.MOTIONS
    assert main(["synth", "--out", "/nonexistent", "--motion", "tumble", "--no-progress"]) == 1


def test_routine_lighting_keeps_the_motion_without_harsh_lighting(satty1, tmp_path):
    """lighting="routine": the same trajectory under the training routine's light, no
    camera effects, so no glare frame and no harsh period (the low motion stays)."""
    spec = synth.plan_test("satty", 1, "far", frames=FRAMES, substeps=1, seed=3, lighting="routine")
    sun = synth.plan_test("satty", 1, "far", frames=FRAMES, substeps=1, seed=3)
    np.testing.assert_array_equal(spec.camera_from_model, sun.camera_from_model)
    res = synth.run_sequence(spec, progress=False)
    assert satty1.periods.harsh_lighting and not res.periods.harsh_lighting
    assert res.periods.low_motion == satty1.periods.low_motion
    glare = int(np.argmax(satty1.saturated_fraction))  # the sun's glare frame
    assert satty1.saturated_fraction[glare] > 0.05 > res.saturated_fraction[glare]
    with pytest.raises(FreshValueError, match="lighting: expected sun or routine"):
        synth.plan_test("satty", 1, "far", lighting="moon")
    from fresh.cli import main

    args = ["synth", "--out", str(tmp_path), "--kind", "train", "--frames", "2"]
    assert main([*args, "--lighting", "routine", "--no-progress"]) == 1


def test_ranges_from_mask():
    assert synth.ranges_from_mask([0, 1, 1, 0, 1]) == [(1, 2), (4, 4)]
    assert synth.ranges_from_mask([]) == []
    assert synth.ranges_from_mask([1, 1]) == [(0, 1)]


def test_randomised_training_set():
    """motion="random": seeded; the target's place in the image, its distance (over
    the class's range), the light, the exposure and the materials vary; the landmarks'
    sphere stays (nearly) in the image."""
    seg = synth.TUMBLE_SEGMENT_FRAMES
    spec = synth.plan_train("satty", "close", frames=4 * seg, seed=5, motion="random")
    again = synth.plan_train("satty", "close", frames=4 * seg, seed=5, motion="random")
    other = synth.plan_train("satty", "close", frames=4 * seg, seed=6, motion="random")
    np.testing.assert_array_equal(spec.camera_from_model, again.camera_from_model)
    assert not np.allclose(spec.camera_from_model, other.camera_from_model)
    assert spec.name == "satty-train-random-close" and not spec.camera_effects
    t = spec.camera_from_model[:, :3, 3]
    d = synth.distances_mm("satty")
    assert 0.75 * d["close"] <= t[:, 2].min() and t[:, 2].max() <= 0.5 * (d["close"] + d["far"])
    uv = synth.K_FRESH[0, 0] * t[:, :2] / t[:, 2:] + synth.K_FRESH[:2, 2]
    assert np.ptp(uv[:, 0]) > 50 and np.ptp(uv[:, 1]) > 20  # not always centred
    far = synth.plan_train("satty", "far", frames=seg, seed=5, motion="random")
    assert far.camera_from_model[:, 2, 3].min() >= 0.5 * (d["close"] + d["far"])
    real = np.asarray(synth.get_target("satty").materials)
    drawn = np.asarray(spec.target_object.materials)
    assert drawn.shape == real.shape and not np.allclose(drawn, real)
    assert spec.exposure != 1.0 and spec.sun_irradiance != synth.TUMBLE_SUN_IRRADIANCE


def test_randomised_training_sets_draw_an_event_sensor_per_segment(tmp_path):
    """motion="random": each segment's event sensor is drawn (thresholds, noise, v2e's
    bandwidth, leak and shot noise), seeded, part of the fingerprint, and used: the
    segments' event rates differ where one sensor would give similar ones."""
    seg = synth.TUMBLE_SEGMENT_FRAMES
    spec = synth.plan_train("proc-satty", "close", frames=3 * seg, seed=5, motion="random")
    again = synth.plan_train("proc-satty", "close", frames=3 * seg, seed=5, motion="random")
    assert len(spec.segment_sensors) == len(spec.restart_steps) == 3
    assert spec.segment_sensors == again.segment_sensors
    assert synth.spec_fingerprint(spec) == synth.spec_fingerprint(again)
    for s in spec.segment_sensors:
        assert 0.1 < s["threshold_pos_log"] < 0.4 and 0.1 < s["threshold_neg_log"] < 0.4
        assert 30 <= s["cutoff_hz"] <= 3000 and 0 <= s["leak_rate_hz"] <= 0.3
        assert 0.01 <= s["shot_noise_rate_hz"] <= 1.0
    assert len({s["threshold_pos_log"] for s in spec.segment_sensors}) == 3
    assert len(spec.segment_cameras) == 3
    for c in spec.segment_cameras:
        assert 2000 <= c["full_well_e"] <= 20000 and 1 <= c["read_noise_e"] <= 10
    # the plan's other draws are those of a plan without sensors (their own stream)
    plain = dataclasses.replace(spec, segment_sensors=())
    assert synth.spec_fingerprint(plain) != synth.spec_fingerprint(spec)
    np.testing.assert_array_equal(plain.camera_from_model, spec.camera_from_model)
    # the sensors reach the simulator: the same plan with every segment's sensor set to
    # the defaults gives other events
    short = synth.plan_train("proc-satty", "close", frames=seg, seed=5, motion="random")
    with_sensor = synth.run_sequence(short, progress=False)
    default = synth.run_sequence(
        dataclasses.replace(short, segment_sensors=(), segment_cameras=()), progress=False
    )
    assert len(with_sensor.events) != len(default.events)
    # the RGB sensor's noise: the frames differ from the noiseless ones, by a few codes
    pairs = zip(with_sensor.rgb, default.rgb, strict=True)
    diff = [np.abs(a.astype(int) - b.astype(int)) for a, b in pairs]
    assert 0 < np.mean([d.mean() for d in diff]) < 10
    bad = dataclasses.replace(short, segment_sensors=short.segment_sensors * 2)
    with pytest.raises(FreshValueError, match="segment sensors"):
        synth.run_sequence(bad, progress=False)


def test_the_event_simulator_takes_the_v2e_options():
    """Leak events on a static scene, from Python: the option reaches the core."""
    img = np.full((20, 30), 0.3, np.float32)
    counts = []
    for leak in (0.0, 2.0):
        sim = _fresh.EventSimulator(30, 20, leak_rate_hz=leak, background_rate_hz=0.0,
                                    hot_pixel_fraction=0.0, seed=1)  # fmt: skip
        n = sum(len(sim.step(img, k * 33_333)[0]) for k in range(31))
        counts.append(n)
    assert counts[0] == 0 and counts[1] > 0.5 * 2.0 * 600 * 1.0
    with pytest.raises(ValueError, match="cutoff_hz"):
        _fresh.EventSimulator(30, 20, cutoff_hz=-1.0)


def test_test_trajectories_move_the_target_and_trajectory_2_overlaps():
    """The target moves across the image, pausing with the rotation; trajectory 2's glare
    overlaps its pause (both channels degraded at once)."""
    spec = synth.plan_test("satty", 2, "far", frames=40, substeps=1, seed=4000)
    t = spec.camera_from_model[:, :3, 3]
    u = synth.K_FRESH[0, 0] * t[:, 0] / t[:, 2]
    assert np.ptp(u) > 40
    res = synth.run_sequence(spec, progress=False)
    harsh = res.periods.mask("harsh_lighting", spec.frames)
    low = res.periods.mask("low_motion", spec.frames)
    assert (harsh & low).sum() >= 3, res.periods
    # the path stops with the rotation: no translation inside the pause
    steps = [spec.frame_step(n) for n in np.flatnonzero(low)]
    assert np.ptp(u[steps]) < 0.5


def test_pose_between_follows_the_geodesic():
    """pose_between against OpenCV's Rodrigues (an independent oracle): the ends, the
    midpoint's half angle about the same axis, and a near half turn."""
    import cv2

    a = np.eye(4)
    a[:3, :3] = cv2.Rodrigues(np.array([0.3, -0.2, 0.5]))[0]
    a[:3, 3] = [10.0, -5.0, 600.0]
    rel = np.array([0.1, 0.7, -0.2])
    b = np.eye(4)
    b[:3, :3] = cv2.Rodrigues(rel)[0] @ a[:3, :3]
    b[:3, 3] = [30.0, 15.0, 640.0]
    np.testing.assert_allclose(synth.pose_between(a, b, 0.0), a, atol=1e-12)
    np.testing.assert_allclose(synth.pose_between(a, b, 1.0), b, atol=1e-9)
    mid = synth.pose_between(a, b, 0.25)
    want = cv2.Rodrigues(0.25 * rel)[0] @ a[:3, :3]
    np.testing.assert_allclose(mid[:3, :3], want, atol=1e-9)
    np.testing.assert_allclose(mid[:3, 3], [15.0, 0.0, 610.0])
    turn = np.array([0.0, np.pi - 1e-8, 0.0])
    c = np.eye(4)
    c[:3, :3] = cv2.Rodrigues(turn)[0]
    half = synth.pose_between(np.eye(4), c, 0.5)
    ang = np.degrees(np.linalg.norm(cv2.Rodrigues(half[:3, :3])[0]))
    assert abs(ang - 90.0) < 1e-4


def test_motion_blur_averages_the_exposure_and_is_none_without_motion():
    """exposure_time_us: a moving target's frames lose edge contrast (renders averaged
    over the exposure), the labels stay the frame's pose; a still target's frames are
    the instant's, byte for byte; training segments take their own exposure time."""
    spec = synth.plan_test("proc-satty", 1, "close", frames=4, substeps=1, seed=1)
    sharp = synth.run_sequence(spec, progress=False)
    blurred = synth.run_sequence(
        dataclasses.replace(spec, exposure_time_us=synth.FRAME_PERIOD_US), progress=False
    )

    def edges(img: np.ndarray) -> float:
        g = img.astype(np.float64).mean(axis=2)
        return float(np.abs(np.diff(g, axis=0)).sum() + np.abs(np.diff(g, axis=1)).sum())

    ratios = [edges(b) / edges(a) for a, b in zip(sharp.rgb, blurred.rgb, strict=True)]
    assert max(ratios) < 0.99, ratios
    np.testing.assert_array_equal(blurred.labels.keypoints, sharp.labels.keypoints)
    assert synth.spec_fingerprint(spec) != synth.spec_fingerprint(
        dataclasses.replace(spec, exposure_time_us=1000)
    )
    still = dataclasses.replace(
        spec,
        camera_from_model=np.repeat(spec.camera_from_model[:1], len(spec.camera_from_model), 0),
    )
    a = synth.run_sequence(still, progress=False)
    b = synth.run_sequence(dataclasses.replace(still, exposure_time_us=20_000), progress=False)
    for x, y in zip(a.rgb, b.rgb, strict=True):
        np.testing.assert_array_equal(x, y)
    # --motion random draws an exposure time per segment, up to a frame period
    seg = synth.TUMBLE_SEGMENT_FRAMES
    train = synth.plan_train("proc-satty", "close", frames=2 * seg, seed=5, motion="random")
    times = [c["exposure_time_us"] for c in train.segment_cameras]
    assert len(set(times)) == 2 and all(0 <= t <= synth.FRAME_PERIOD_US for t in times)
    with pytest.raises(FreshValueError, match="exposure_time_us"):
        synth.plan_test("proc-satty", 1, "close", frames=4, exposure_time_us=-1)
    with pytest.raises(FreshValueError, match="event_step_px"):
        synth.plan_train("proc-satty", "close", frames=seg, event_step_px=float("nan"))


def test_adaptive_event_renders_approach_dense_sampling():
    """event_step_px: renders inserted where the target moves fast bring the events of
    a coarsely planned sequence closer to those of a densely planned one (a noiseless
    sensor, so the difference is the sampling's)."""
    quiet = {
        "background_rate_hz": 0.0,
        "hot_pixel_fraction": 0.0,
        "threshold_sigma_log": 0.0,
        "refractory_us": 0,
    }

    def frames(substeps: int, step_px: float) -> np.ndarray:
        spec = synth.plan_test("proc-satty", 4, "close", frames=4, substeps=substeps, seed=2)
        spec = dataclasses.replace(spec, event_step_px=step_px)
        res = synth.run_sequence(spec, progress=False, sim_options=quiet)
        return np.stack(res.event_frames).astype(np.float64)

    dense = frames(16, 0.0)
    coarse = frames(1, 0.0)
    adaptive = frames(1, 1.0)
    err_coarse = np.abs(coarse - dense).mean()
    err_adaptive = np.abs(adaptive - dense).mean()
    assert err_adaptive < 0.8 * err_coarse, (err_adaptive, err_coarse)


def test_ensure_made_keeps_a_made_sequence_and_remakes_it_for_other_options(tmp_path):
    """ensure_made: made once and stamped; kept when asked again with the same plan and
    options; made again when the sensor options differ (they change the images but are
    not in the plan's fingerprint)."""
    spec = synth.plan_test("proc-satty", 1, "far", frames=4, substeps=1, seed=8)
    seq = synth.ensure_made(tmp_path, spec)
    assert seq == tmp_path / spec.name and synth.is_made(tmp_path, spec)
    stamp = seq / ".complete"
    first = stamp.stat().st_mtime_ns
    assert synth.ensure_made(tmp_path, spec) == seq and stamp.stat().st_mtime_ns == first
    quiet = {"background_rate_hz": 0.0}
    assert not synth.is_made(tmp_path, spec, sim_options=quiet)
    synth.ensure_made(tmp_path, spec, sim_options=quiet)
    assert synth.is_made(tmp_path, spec, sim_options=quiet)
    assert not synth.is_made(tmp_path, spec)
