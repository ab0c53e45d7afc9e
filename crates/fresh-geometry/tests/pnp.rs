//! Property tests of the PnP solvers and RANSAC on seeded synthetic problems shaped like
//! FRESH (K for 800×720, an object of ≈0.45 m at 0.8–1.2 m, in millimetres).

use fresh_geometry::camera::rotation_from_vector;
use fresh_geometry::{
    Acceptance, CameraFromModel, FinalRefit, Iterations, MinimalSolver, PinholeCamera, PnpOptions,
    PointTags, PoseStatus, RansacOptions, ransac_pnp, solve_pnp,
};
use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(1e-12..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

struct Synth {
    camera: PinholeCamera,
    pose: CameraFromModel,
    p3: Vec<[f64; 3]>,
    p2: Vec<[f64; 2]>,
}

fn synth(seed: u64, n: usize, planar: bool, noise_px: f64) -> Synth {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let f = rng.random_range(1300.0..2400.0);
    let k = Matrix3::new(
        f,
        0.0,
        400.0,
        0.0,
        f * rng.random_range(0.98..1.02),
        360.0,
        0.0,
        0.0,
        1.0,
    );
    let camera = PinholeCamera::new(k).expect("valid K");
    let omega = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 1.5;
    let r = rotation_from_vector(&omega);
    let t = Vector3::new(
        rng.random_range(-60.0..60.0),
        rng.random_range(-60.0..60.0),
        rng.random_range(800.0..1200.0),
    );
    let pose = CameraFromModel::new(r, t);
    let p3: Vec<[f64; 3]> = (0..n)
        .map(|_| {
            let z = if planar {
                0.0
            } else {
                rng.random_range(-80.0..80.0)
            };
            [
                rng.random_range(-225.0..225.0),
                rng.random_range(-225.0..225.0),
                z,
            ]
        })
        .collect();
    let p2 = p3
        .iter()
        .map(|p| {
            let c = pose.transform(&Vector3::new(p[0], p[1], p[2]));
            let px = camera.project(c).expect("in front");
            [
                px.x + noise_px * gauss(&mut rng),
                px.y + noise_px * gauss(&mut rng),
            ]
        })
        .collect();
    Synth {
        camera,
        pose,
        p3,
        p2,
    }
}

fn rel_err(a: &CameraFromModel, b: &CameraFromModel) -> (f64, f64) {
    (
        (a.rotation - b.rotation).norm(),
        (a.translation - b.translation).norm() / b.translation.norm(),
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, .. ProptestConfig::default() })]

    #[test]
    fn epnp_recovers_noise_free_poses(seed in any::<u64>(), n in 4usize..40) {
        let s = synth(seed, n, false, 0.0);
        let r = solve_pnp(&s.p2, &s.p3, &s.camera, &PnpOptions::default()).expect("valid");
        prop_assert!(r.success());
        let (er, et) = rel_err(&r.camera_from_model.expect("pose"), &s.pose);
        prop_assert!(er < 1e-9 && et < 1e-9, "rotation {er:e}, translation {et:e}");
    }

    #[test]
    fn epnp_recovers_planar_poses(seed in any::<u64>(), n in 4usize..30) {
        let s = synth(seed, n, true, 0.0);
        let r = solve_pnp(&s.p2, &s.p3, &s.camera, &PnpOptions::default()).expect("valid");
        prop_assert!(r.success());
        let (er, et) = rel_err(&r.camera_from_model.expect("pose"), &s.pose);
        prop_assert!(er < 1e-9 && et < 1e-9, "rotation {er:e}, translation {et:e}");
    }

    #[test]
    fn ransac_noise_free_with_p3p(seed in any::<u64>(), n in 6usize..36) {
        let s = synth(seed, n, false, 0.0);
        let r = ransac_pnp(&s.p2, &s.p3, &s.camera, &PointTags::default(), &RansacOptions::fast()).expect("valid");
        prop_assert!(r.success());
        let (er, et) = rel_err(&r.camera_from_model.expect("pose"), &s.pose);
        prop_assert!(er < 1e-9 && et < 1e-9, "rotation {er:e}, translation {et:e}");
    }
}

#[test]
fn near_planar_sets_are_recovered() {
    for seed in 0..100 {
        let mut s = synth(seed, 12, true, 0.0);
        // 0.05 mm of relief on a 450 mm plate
        let mut rng = ChaCha8Rng::seed_from_u64(seed + 1000);
        for p in &mut s.p3 {
            p[2] = rng.random_range(-0.05..0.05);
        }
        let p2: Vec<[f64; 2]> =
            s.p3.iter()
                .map(|p| {
                    let px = s
                        .camera
                        .project(s.pose.transform(&Vector3::new(p[0], p[1], p[2])))
                        .expect("front");
                    [px.x, px.y]
                })
                .collect();
        let r = solve_pnp(&p2, &s.p3, &s.camera, &PnpOptions::default()).expect("valid");
        let (er, et) = rel_err(&r.camera_from_model.expect("pose"), &s.pose);
        assert!(
            er < 1e-9 && et < 1e-9,
            "seed {seed}: rotation {er:e}, translation {et:e}"
        );
    }
}

/// Replaces a fraction of the correspondences with random points of the object's image
/// box; returns the true inlier mask.
fn add_outliers(s: &mut Synth, fraction: f64, seed: u64) -> Vec<bool> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for p in &s.p2 {
        for c in 0..2 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
        }
    }
    let n = s.p2.len();
    let n_out = (fraction * n as f64).round() as usize;
    let mut mask = vec![true; n];
    let mut idx: Vec<usize> = (0..n).collect();
    for i in 0..n_out {
        let j = rng.random_range(i..n);
        idx.swap(i, j);
        let k = idx[i];
        mask[k] = false;
        s.p2[k] = [
            rng.random_range(lo[0]..hi[0]),
            rng.random_range(lo[1]..hi[1]),
        ];
    }
    mask
}

#[test]
fn ransac_matches_the_inlier_oracle() {
    for (solver, opts) in [
        ("p3p", RansacOptions::fast()),
        ("epnp5", {
            let mut o = RansacOptions::fixed_10k();
            o.iterations = Iterations::Fixed(2000);
            o
        }),
    ] {
        let mut same = 0;
        let trials = 60;
        for seed in 0..trials {
            let mut s = synth(seed, 36, false, 2.0);
            let truth = add_outliers(&mut s, 0.5, seed + 7);
            let (p2i, p3i): (Vec<_>, Vec<_>) =
                s.p2.iter()
                    .zip(&s.p3)
                    .zip(&truth)
                    .filter(|(_, t)| **t)
                    .map(|((a, b), _)| (*a, *b))
                    .unzip();
            let oracle = solve_pnp(&p2i, &p3i, &s.camera, &PnpOptions::default()).expect("valid");
            let o = oracle.camera_from_model.expect("pose");
            let mut ro = opts.clone();
            ro.seed = seed;
            let r = ransac_pnp(&s.p2, &s.p3, &s.camera, &PointTags::default(), &ro).expect("valid");
            assert!(r.success(), "{solver} seed {seed}: {}", r.status);
            let p = r.camera_from_model.expect("pose");
            let (er, et) = rel_err(&p, &o);
            // An outlier that happens to land within 20 px may join; the pose stays at
            // the oracle's accuracy but is not bit-identical, so compare accuracies too.
            let err_r = (p.translation - s.pose.translation).norm();
            let err_o = (o.translation - s.pose.translation).norm();
            if (er < 1e-6 && et < 1e-6) || err_r <= err_o * 1.1 + 0.5 {
                same += 1;
            }
        }
        assert!(
            same >= trials * 95 / 100,
            "{solver}: {same}/{trials} at the oracle's accuracy"
        );
    }
}

#[test]
fn too_few_inliers_is_a_status_not_a_zero_pose() {
    let mut s = synth(3, 12, false, 0.0);
    add_outliers(&mut s, 1.0, 3);
    // Keep only 3 consistent points: the rest are random.
    let s2 = synth(3, 12, false, 0.0);
    s.p2[..3].copy_from_slice(&s2.p2[..3]);
    let mut opts = RansacOptions::default();
    opts.threshold_px = 2.0;
    opts.minimal_solver = MinimalSolver::P3p;
    let r = ransac_pnp(&s.p2, &s.p3, &s.camera, &PointTags::default(), &opts).expect("valid");
    assert!(
        matches!(r.status, PoseStatus::TooFewInliers { .. }),
        "{}",
        r.status
    );
    assert!(r.camera_from_model.is_none());
    assert!(r.rmse_px.is_none());
    let mut parity = opts;
    parity.zero_pose_on_failure = true;
    let r = ransac_pnp(&s.p2, &s.p3, &s.camera, &PointTags::default(), &parity).expect("valid");
    assert!(!r.success());
    assert_eq!(r.camera_from_model, Some(CameraFromModel::zero()));
}

#[test]
fn bad_inputs_are_errors_that_name_the_argument() {
    let s = synth(1, 8, false, 0.0);
    let e =
        solve_pnp(&s.p2[..3], &s.p3[..3], &s.camera, &PnpOptions::default()).expect_err("too few");
    assert!(e.to_string().contains("points_2d"), "{e}");
    let e = solve_pnp(&s.p2, &s.p3[..7], &s.camera, &PnpOptions::default()).expect_err("mismatch");
    assert!(e.to_string().contains("points_3d has 7"), "{e}");
    let mut p = s.p2.clone();
    p[2][1] = f64::NAN;
    let e = solve_pnp(&p, &s.p3, &s.camera, &PnpOptions::default()).expect_err("nan");
    assert!(e.to_string().contains("points_2d: element 5"), "{e}");
}

#[test]
fn distinct_landmarks_in_two_channels() {
    // Two identical channels: the sampler must not draw the same landmark twice, and the
    // per-channel inlier counts must add up.
    let s = synth(11, 18, false, 1.0);
    let p2: Vec<[f64; 2]> = s.p2.iter().chain(&s.p2).copied().collect();
    let p3: Vec<[f64; 3]> = s.p3.iter().chain(&s.p3).copied().collect();
    let ch: Vec<u32> = (0..36).map(|i| u32::from(i >= 18)).collect();
    let tags = PointTags {
        channels: Some(&ch),
        ..PointTags::default()
    };
    let r = ransac_pnp(&p2, &p3, &s.camera, &tags, &RansacOptions::fast()).expect("valid");
    assert!(r.success());
    assert_eq!(r.inliers_per_channel, vec![18, 18]);
}

fn normalised(s: &Synth) -> (Vec<Vector3<f64>>, Vec<nalgebra::Vector2<f64>>) {
    let p3 =
        s.p3.iter()
            .map(|p| Vector3::new(p[0], p[1], p[2]))
            .collect();
    let p2 =
        s.p2.iter()
            .map(|p| s.camera.normalise(nalgebra::Vector2::new(p[0], p[1])))
            .collect();
    (p3, p2)
}

#[test]
fn epnp_on_four_points_is_exact() {
    // EPnP's β cases alone were wrong on 457 of these 1,000 problems.
    for seed in 0..1000 {
        let s = synth(seed, 4, false, 0.0);
        let (p3, p2) = normalised(&s);
        let pose = fresh_geometry::epnp::epnp(&p3, &p2).expect("a pose");
        let (er, et) = rel_err(&pose, &s.pose);
        assert!(er < 1e-6 && et < 1e-6, "seed {seed}: {er:e} {et:e}");
        // RANSAC on EPnP samples of 4, one sample, EPnP refit: the same.
        let mut o = RansacOptions::paper();
        o.minimal_solver = MinimalSolver::Epnp { sample_size: 4 };
        o.iterations = Iterations::Fixed(1);
        let r = ransac_pnp(&s.p2, &s.p3, &s.camera, &PointTags::default(), &o).expect("valid");
        assert!(r.success(), "seed {seed}: {}", r.status);
        let (er, et) = rel_err(&r.camera_from_model.expect("pose"), &s.pose);
        assert!(er < 1e-6 && et < 1e-6, "seed {seed}: {er:e} {et:e}");
    }
}

/// MSAC cost (squared pixel errors capped at 20²) of a result's pose.
fn msac(s: &Synth, r: &fresh_geometry::PnpResult) -> f64 {
    let pose = r.camera_from_model.expect("pose");
    s.p3.iter()
        .zip(&s.p2)
        .map(|(p, m)| {
            let c = pose.transform(&Vector3::new(p[0], p[1], p[2]));
            s.camera.project(c).map_or(400.0, |px| {
                ((px.x - m[0]).powi(2) + (px.y - m[1]).powi(2)).min(400.0)
            })
        })
        .sum()
}

#[test]
fn epnp_refit_never_worsens_the_best_hypothesis() {
    // Four-point samples and an EPnP refit on the inliers: the refit is scored like a
    // hypothesis, so the final model is at least as good as the best sample's.
    for seed in 0..200 {
        let mut s = synth(seed, 12, false, 1.0);
        add_outliers(&mut s, 0.25, seed + 5);
        let mut o = RansacOptions::paper();
        o.seed = seed;
        let mut no_refit = o.clone();
        no_refit.final_refit = FinalRefit::None;
        let tags = PointTags::default();
        let a = ransac_pnp(&s.p2, &s.p3, &s.camera, &tags, &o).expect("valid");
        let b = ransac_pnp(&s.p2, &s.p3, &s.camera, &tags, &no_refit).expect("valid");
        let (ca, cb) = (msac(&s, &a), msac(&s, &b));
        assert!(
            ca <= cb + 1e-9,
            "seed {seed}: MSAC cost of the refit {ca} > the best hypothesis' {cb}"
        );
    }
}

/// The problem seen by two identical channels (rows `[s; s]`).
fn two_channels(s: &Synth) -> Synth {
    Synth {
        camera: s.camera,
        pose: s.pose,
        p3: s.p3.iter().chain(&s.p3).copied().collect(),
        p2: s.p2.iter().chain(&s.p2).copied().collect(),
    }
}

/// Channel tags and landmark ids of 18 landmarks in two channels.
fn two_channel_tags() -> (Vec<u32>, Vec<u32>) {
    (
        (0..36).map(|i| u32::from(i >= 18)).collect(),
        (0..36).map(|i| i % 18).collect(),
    )
}

/// 18 landmarks seen by two channels, with no true match: every 2D point uniform in the
/// object's image box.
fn garbage(seed: u64) -> Synth {
    let mut two = two_channels(&synth(seed, 18, false, 0.0));
    add_outliers(&mut two, 1.0, seed + 1);
    two
}

#[test]
fn all_outlier_input_fails() {
    let mut ok_default = 0;
    let mut ok_opencv_rule = 0;
    let trials = 1000;
    for seed in 0..trials {
        let g = garbage(seed);
        let (cam, p2, p3) = (g.camera, g.p2, g.p3);
        let (ch, ids) = two_channel_tags();
        let tags = PointTags {
            channels: Some(&ch),
            landmarks: Some(&ids),
            confidence: None,
        };
        let mut o = RansacOptions::fast();
        o.seed = seed;
        let r = ransac_pnp(&p2, &p3, &cam, &tags, &o).expect("valid");
        if r.success() {
            ok_default += 1;
        } else {
            assert!(r.camera_from_model.is_none());
        }
        o.acceptance = Acceptance::MinInliers;
        ok_opencv_rule += ransac_pnp(&p2, &p3, &cam, &tags, &o)
            .expect("valid")
            .success() as usize;
    }
    eprintln!(
        "all-outlier input: {ok_default} of {trials} succeed (a-contrario), {ok_opencv_rule} with OpenCV's rule"
    );
    // ≥ 99 % fail with the default acceptance; OpenCV's rule, kept for the paper's
    // counting, takes the chance inliers for a pose nearly always.
    assert!(
        ok_default <= 10,
        "{ok_default} of {trials} garbage problems succeeded"
    );
    assert!(
        ok_opencv_rule >= 900,
        "OpenCV's rule: {ok_opencv_rule} of {trials}"
    );
}

#[test]
fn acceptance_keeps_every_accurate_pose_of_the_mixed_benchmark() {
    // The 300 problems of benches/compare_pnp.py's shape: 36 correspondences (two
    // channels), 1–3 px noise, 0 / 30 / 50 / 70 % random outliers.
    let mut accurate = [0usize; 2];
    for seed in 0..300u64 {
        let noise = 1.0 + 2.0 * ((seed * 7919) % 100) as f64 / 100.0;
        let s = synth(seed + 50_000, 18, false, noise);
        let mut two = two_channels(&s);
        add_outliers(&mut two, [0.0, 0.3, 0.5, 0.7][seed as usize % 4], seed + 9);
        let (ch, ids) = two_channel_tags();
        let tags = PointTags {
            channels: Some(&ch),
            landmarks: Some(&ids),
            confidence: None,
        };
        for (k, acceptance) in [
            Acceptance::AContrario { max_nfa: 1.0 },
            Acceptance::MinInliers,
        ]
        .into_iter()
        .enumerate()
        {
            let mut o = RansacOptions::fast();
            o.seed = seed;
            o.acceptance = acceptance;
            let r = ransac_pnp(&two.p2, &two.p3, &two.camera, &tags, &o).expect("valid");
            if r.success() {
                let p = r.camera_from_model.expect("pose");
                let dt = (p.translation - s.pose.translation).norm();
                let dr = (p.rotation.transpose() * s.pose.rotation).trace();
                let deg = ((dr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
                accurate[k] += usize::from(dt < 10.0 && deg < 10.0);
            }
        }
    }
    assert_eq!(
        accurate[0], accurate[1],
        "accurate poses: a-contrario {} against OpenCV's rule {}",
        accurate[0], accurate[1]
    );
    assert!(accurate[0] >= 290, "{} of 300 accurate", accurate[0]);
}
