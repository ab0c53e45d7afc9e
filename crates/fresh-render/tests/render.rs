//! Rasteriser, camera model and targets.

use fresh_render::{
    Frame, Intrinsics, Light, Material, Mesh, Pose, RgbCamera, Target, TargetKind, render,
};

fn cube(half_mm: f32) -> Mesh {
    let h = half_mm;
    let v = vec![
        [-h, -h, -h],
        [h, -h, -h],
        [h, h, -h],
        [-h, h, -h],
        [-h, -h, h],
        [h, -h, h],
        [h, h, h],
        [-h, h, h],
    ];
    let faces = [
        [0, 1, 2, 3],
        [4, 5, 6, 7],
        [0, 1, 5, 4],
        [1, 2, 6, 5],
        [2, 3, 7, 6],
        [3, 0, 4, 7],
    ];
    let mut triangles = Vec::new();
    for f in faces {
        triangles.push([f[0], f[1], f[2]]);
        triangles.push([f[0], f[2], f[3]]);
    }
    Mesh {
        vertices_mm: v,
        triangle_material: vec![0; triangles.len()],
        triangles,
        materials: vec![Material::matte([0.5, 0.5, 0.5])],
    }
}

#[test]
fn cube_facing_the_camera_covers_the_expected_square() {
    let k = Intrinsics::FRESH;
    // 100 mm cube, front face at z = 950 mm: half side on screen = fx * 50 / 950.
    let pose = Pose::from_translation([0.0, 0.0, 1000.0]);
    let light = Light::default();
    let f = render(&cube(50.0), &k, &pose, &light).expect("render");
    let half_px = k.fx * 50.0 / 950.0;
    let mut wrong = 0;
    for y in 0..k.height {
        for x in 0..k.width {
            let (px, py) = (x as f64 + 0.5 - k.cx, y as f64 + 0.5 - k.cy);
            let inside = px.abs() < half_px && py.abs() < half_px;
            let on_edge = (px.abs() - half_px).abs() < 1.0 || (py.abs() - half_px).abs() < 1.0;
            let covered = f.triangle[y * k.width + x] != u32::MAX;
            if covered != inside && !on_edge {
                wrong += 1;
            }
        }
    }
    assert_eq!(wrong, 0);
    // Depth of the front face and radiance of a white-lit 0.5 albedo face (E = π, head-on).
    let c = 360 * 800 + 400;
    assert!(
        (f.depth_mm[c] - 950.0).abs() < 0.01,
        "depth {}",
        f.depth_mm[c]
    );
    assert!(
        (f.radiance[c][0] - 0.5).abs() < 1e-4,
        "radiance {}",
        f.radiance[c][0]
    );
    assert_eq!(f.radiance[0], [0.0; 3]);
    assert!(f.depth_mm[0].is_infinite());
}

#[test]
fn rotated_cube_nearer_faces_win() {
    let k = Intrinsics::FRESH;
    let pose = Pose::from_axis_angle([0.3, 1.0, 0.2], 0.7, [10.0, -5.0, 800.0]);
    let f = render(&cube(40.0), &k, &pose, &Light::default()).expect("render");
    // Every visible depth is within the cube's depth range and no nearer than its
    // nearest vertex.
    let vs = cube(40.0).vertices_mm;
    let zs: Vec<f64> = vs
        .iter()
        .map(|v| pose.apply([v[0] as f64, v[1] as f64, v[2] as f64])[2])
        .collect();
    let zmin = zs.iter().copied().fold(f64::INFINITY, f64::min);
    let zmax = zs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut n = 0;
    for &d in &f.depth_mm {
        if d.is_finite() {
            n += 1;
            assert!((d as f64) >= zmin - 0.05 && (d as f64) <= zmax + 0.05);
        }
    }
    assert!(n > 1000);
}

fn silhouette_contains(f: &Frame, p: [f64; 2], tol_px: i64) -> bool {
    let (x, y) = (p[0].floor() as i64, p[1].floor() as i64);
    for dy in -tol_px..=tol_px {
        for dx in -tol_px..=tol_px {
            let (xx, yy) = (x + dx, y + dy);
            if xx >= 0
                && yy >= 0
                && (xx as usize) < f.width
                && (yy as usize) < f.height
                && f.triangle[yy as usize * f.width + xx as usize] != u32::MAX
            {
                return true;
            }
        }
    }
    false
}

#[test]
fn landmarks_reproject_inside_the_rendered_silhouette() {
    let k = Intrinsics::FRESH;
    for kind in TargetKind::ALL {
        let t = Target::new(kind);
        t.mesh.validate().expect("valid mesh");
        let expected = match kind {
            TargetKind::Satty | TargetKind::Cassini => 18,
            TargetKind::Soho => 26,
        };
        assert_eq!(t.landmarks_mm.len(), expected, "{kind:?}");
        for (i, angle) in [0.0f64, 0.8, 2.0, 3.5].iter().enumerate() {
            let axis = [0.4 + i as f64 * 0.1, 1.0, 0.3];
            let pose = Pose::from_axis_angle(axis, *angle, [0.0, 0.0, 1300.0]);
            let f = render(&t.mesh, &k, &pose, &Light::default()).expect("render");
            for (j, l) in t.landmarks_mm.iter().enumerate() {
                let p = k.project(pose.apply(*l)).expect("in front");
                assert!(
                    silhouette_contains(&f, p, 1),
                    "{kind:?} landmark {j} at {p:?}"
                );
            }
        }
        for face in &t.wireframe_faces {
            assert!(
                face.iter()
                    .all(|&i| (i as usize) < t.wireframe_points_mm.len())
            );
        }
    }
}

#[test]
fn target_sizes_are_close_to_the_mock_ups() {
    let s = Target::new(TargetKind::Satty).extent_mm();
    assert!(
        (150.0..200.0).contains(&s[0]) && (140.0..180.0).contains(&s[1]),
        "{s:?}"
    );
    let c = Target::new(TargetKind::Cassini).extent_mm();
    assert!((400.0..480.0).contains(&c[0].max(c[1]).max(c[2])), "{c:?}");
    let h = Target::new(TargetKind::Soho).extent_mm();
    assert!((420.0..460.0).contains(&h[0]), "{h:?}");
}

#[test]
fn specular_highlight_saturates_and_blooms() {
    let k = Intrinsics::FRESH;
    // A chrome square facing the camera, sun behind the camera: the mirror highlight
    // is far above full well.
    let mut m = cube(60.0);
    m.materials = vec![Material {
        albedo: [0.1, 0.1, 0.1],
        specular: 1.0,
        shininess: 200.0,
    }];
    let pose = Pose::from_translation([0.0, 0.0, 600.0]);
    let light = Light {
        sun_direction_cam: [0.0, 0.0, -1.0],
        ..Light::default()
    };
    let f = render(&m, &k, &pose, &light).expect("render");
    let c = 360 * 800 + 400;
    assert!(f.radiance[c][0] > 10.0, "highlight {}", f.radiance[c][0]);
    let cam = RgbCamera::with_exposure(1.0);
    let rgb = cam
        .expose(&f.radiance, &k, light.sun_direction_cam)
        .expect("expose");
    assert_eq!(rgb[c * 3], 255);
    // Blooming/glare brighten the black background next to the saturated face.
    let half_px = (k.fx * 60.0 / 540.0) as usize;
    let outside = 360 * 800 + 400 + half_px + 4;
    let clean = RgbCamera::clean(1.0)
        .expose(&f.radiance, &k, light.sun_direction_cam)
        .expect("clean");
    assert_eq!(clean[outside * 3], 0);
    assert!(rgb[outside * 3] > 0);
}

#[test]
fn sun_near_the_line_of_sight_adds_flare() {
    let k = Intrinsics::FRESH;
    let black = vec![[0.0f32; 3]; k.width * k.height];
    let cam = RgbCamera::default();
    let off = cam.expose(&black, &k, [0.0, 0.0, -1.0]).expect("off");
    assert!(off.iter().all(|&v| v == 0));
    let on = cam.expose(&black, &k, [0.1, 0.05, 1.0]).expect("on");
    let lit = on.iter().filter(|&&v| v > 10).count();
    assert!(lit > 1000, "{lit} flare pixels");
    assert!(cam.expose(&black[1..], &k, [0.0, 0.0, 1.0]).is_err());
}

#[test]
fn the_event_sensor_sees_the_lens_glare_and_flare_but_not_blooming() {
    let k = Intrinsics::FRESH;
    let n = k.width * k.height;
    // a small over-exposed patch (20× full well) on black, sun behind the camera
    let mut radiance = vec![[0.0f32; 3]; n];
    for y in 350..370 {
        for x in 390..410 {
            radiance[y * k.width + x] = [20.0, 20.0, 20.0];
        }
    }
    let cam = RgbCamera::default();
    let lum = |r: &[f32; 3]| 0.2126 * r[0] + 0.7152 * r[1] + 0.0722 * r[2];
    let behind = [0.0, 0.0, -1.0];
    let lens = cam.lens_luminance(&radiance, &k, behind).expect("lens");
    assert_eq!(lens.len(), n);
    // unclipped inside the patch, and the glare veil around it (60 px away: beyond the
    // blooming's reach, within the veil's)
    let c = 360 * k.width + 400;
    assert!(lens[c] >= lum(&radiance[c]), "{} inside", lens[c]);
    assert!(lens[360 * k.width + 460] > 0.0);
    // without glare and flare it is the exposed radiance, blooming left out
    let plain = RgbCamera {
        glare_strength: 0.0,
        flare_strength: 0.0,
        ..cam
    };
    let bare = plain.lens_luminance(&radiance, &k, behind).expect("bare");
    for (i, r) in radiance.iter().enumerate() {
        assert!(
            (bare[i] - lum(r)).abs() <= 1e-5 * lum(r).max(1.0),
            "pixel {i}"
        );
    }
    // the flare of a sun near the axis reaches the event sensor over a black scene
    let black = vec![[0.0f32; 3]; n];
    let flare = cam
        .lens_luminance(&black, &k, [0.1, 0.05, 1.0])
        .expect("flare");
    assert!(flare.iter().filter(|&&v| v > 0.05).count() > 1000);
    assert!(cam.lens_luminance(&black[1..], &k, behind).is_err());
}

#[test]
fn sensor_noise_follows_the_electron_counts_and_is_seeded() {
    let k = Intrinsics::FRESH;
    let n = k.width * k.height;
    // a flat grey at a quarter of full well, linear encoding to read the signal back
    let grey = vec![[0.25f32; 3]; n];
    let cam = RgbCamera {
        gamma: 1.0,
        full_well_e: 4000.0,
        read_noise_e: 5.0,
        noise_seed: 7,
        ..RgbCamera::clean(1.0)
    };
    let img = cam.expose(&grey, &k, [0.0, 0.0, -1.0]).expect("expose");
    let v: Vec<f64> = img.iter().map(|&c| c as f64 / 255.0).collect();
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
    // 1,000 electrons: shot σ 31.6 e, read 5 e, 8-bit rounding (1/255)² / 12
    let want = (1000.0 + 25.0) / 4000.0f64.powi(2) + (1.0 / 255.0f64).powi(2) / 12.0;
    assert!((mean - 0.25).abs() < 0.002, "mean {mean}");
    assert!((var / want - 1.0).abs() < 0.1, "variance {var} vs {want}");
    assert_eq!(img, cam.expose(&grey, &k, [0.0, 0.0, -1.0]).expect("again"));
    let other = RgbCamera {
        noise_seed: 8,
        ..cam
    };
    assert_ne!(
        img,
        other.expose(&grey, &k, [0.0, 0.0, -1.0]).expect("other")
    );
    // off by default: a noiseless camera gives one value everywhere
    let clean = RgbCamera {
        gamma: 1.0,
        ..RgbCamera::clean(1.0)
    };
    let flat = clean.expose(&grey, &k, [0.0, 0.0, -1.0]).expect("clean");
    assert!(flat.iter().all(|&c| c == flat[0]));
    let bad = RgbCamera {
        read_noise_e: -1.0,
        ..cam
    };
    assert!(bad.expose(&grey, &k, [0.0, 0.0, -1.0]).is_err());
}
