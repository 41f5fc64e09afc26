//! Backgrounds and distractors (`rig.render.background`), through `SimRig`.

mod common;

use common::blocks_config;
use nalgebra::{Point2, Point3, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use uvs_rigs::sim::background::{BackgroundConfig, BackgroundKind};
use uvs_rigs::sim::blocks::BlocksConfig;
use uvs_rigs::sim::camera::Camera;
use uvs_rigs::sim::render::{Face, Layer};
use uvs_rigs::sim::{BumpConfig, CameraSide};
use uvs_rigs::{ParamGuard, Rig, SimConfig, SimRig};

fn rig(config: SimConfig, seed: u64) -> SimRig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    SimRig::new(config.check(()).expect("a valid config"), &mut rng, seed)
        .expect("the scene sets up")
}

/// The default scene with `background`.
fn with(background: BackgroundConfig) -> SimConfig {
    let mut c = SimConfig::default();
    c.render.background = background;
    c
}

/// FNV-1a over the bytes of three stereo frames of `rig`.
fn checksum(rig: &mut SimRig) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for _ in 0..3 {
        let f = rig.capture().expect("sim capture");
        for b in f.left.as_raw().iter().chain(f.right.as_raw()) {
            h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

#[test]
fn plain_images_are_unchanged() {
    // Checksums of three stereo frames of trial seed 7, computed with the
    // renderer before backgrounds existed (commit 2f05c2d).
    let mut triangles = rig(SimConfig::default(), 7);
    assert!(triangles.backdrop().is_none(), "plain: the flat fast path");
    assert_eq!(checksum(&mut triangles), 0x411c_1d9d_f093_0619);
    assert_eq!(
        checksum(&mut rig(blocks_config(), 7)),
        0x3144_c0df_9acc_5769
    );
}

fn mean_sd(d: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = d.clone().count() as f64;
    let mean = d.clone().sum::<f64>() / n;
    let var = d.map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// Correlation of the layer with itself `lag` pixels to the right.
fn row_correlation(layer: &Layer, lag: usize) -> f64 {
    let w = layer.width();
    let h = layer.pixels().len() / w;
    let pairs = (0..h).flat_map(|y| (0..w - lag).map(move |x| (x, y)));
    let a = pairs.clone().map(|(x, y)| f64::from(layer.at(x, y)));
    let b = pairs.clone().map(|(x, y)| f64::from(layer.at(x + lag, y)));
    let ((ma, sa), (mb, sb)) = (mean_sd(a.clone()), mean_sd(b.clone()));
    let n = pairs.count() as f64;
    a.zip(b).map(|(a, b)| (a - ma) * (b - mb)).sum::<f64>() / ((n - 1.0) * sa * sb)
}

fn texture(contrast: f64, scale: f64) -> BackgroundConfig {
    BackgroundConfig {
        kind: BackgroundKind::Texture,
        texture_contrast: contrast,
        texture_scale_px: scale,
        ..BackgroundConfig::default()
    }
}

#[test]
fn texture_spans_its_contrast_at_its_scale_and_is_what_the_image_shows() {
    for (contrast, scale) in [(30.0, 24.0), (12.0, 8.0)] {
        let mut config = with(texture(contrast, scale));
        config.scene.background = 100.0;
        config.render.noise_sigma = 0.0;
        let mut r = rig(config, 3);
        let frame = r.capture().expect("sim capture");
        let backdrop = r.backdrop().expect("a texture has a backdrop");
        for (i, image) in [&frame.left, &frame.right].into_iter().enumerate() {
            let layer = backdrop.layer(i);
            let dev = layer.pixels().iter().map(|&v| f64::from(v) - 100.0);
            let lo = dev.clone().fold(f64::INFINITY, f64::min);
            let hi = dev.clone().fold(f64::NEG_INFINITY, f64::max);
            assert!(
                (lo + contrast).abs() < 1e-3 && (hi - contrast).abs() < 1e-3,
                "camera {i}: spans [{lo}, {hi}], asked +-{contrast}"
            );
            let (mean, sd) = mean_sd(dev);
            println!(
                "contrast {contrast} scale {scale} camera {i}: mean {mean:.2} sd {sd:.2}, r(1) {:.3} r(scale/4) {:.3} r(scale) {:.3} r(2 scale) {:.3}",
                row_correlation(layer, 1),
                row_correlation(layer, (scale / 4.0) as usize),
                row_correlation(layer, scale as usize),
                row_correlation(layer, 2 * scale as usize)
            );
            assert!(mean.abs() < 0.35 * contrast, "camera {i}: mean {mean}");
            assert!(
                (0.15 * contrast..0.6 * contrast).contains(&sd),
                "camera {i}: sd {sd}"
            );
            // Smooth at a quarter of the scale, nearly independent at twice it.
            let near = row_correlation(layer, (scale / 4.0) as usize);
            let far = row_correlation(layer, 2 * scale as usize);
            assert!(near > 0.7 && far < 0.3, "camera {i}: r {near} {far}");
            // Outside the plates the image is the blurred layer, rounded.
            let same = image
                .as_raw()
                .iter()
                .zip(layer.blurred())
                .filter(|(p, v)| f32::from(**p) == v.round())
                .count();
            assert!(
                same as f64 > 0.95 * layer.pixels().len() as f64,
                "camera {i}: {same} pixels are the layer's"
            );
        }
        assert_ne!(backdrop.layer(0), backdrop.layer(1), "each camera its own");
    }
}

/// Where the ray through pixel position `q` meets the table (z = 0); no lens distortion.
fn on_table(cam: &Camera, q: Point2<f64>) -> Point3<f64> {
    let d = Vector3::new(
        (q.x - cam.principal.x) / cam.focal_px,
        (q.y - cam.principal.y) / cam.focal_px,
        1.0,
    );
    let d = cam.rotation.inverse() * d;
    cam.centre + d * (-cam.centre.z / d.z)
}

/// Signed distance of `p` inside the convex polygon `face` (positive inside), table plane.
fn inside(face: &Face, p: Point3<f64>) -> f64 {
    let c = &face.corners;
    let k = c.len();
    let area: f64 = (0..k)
        .map(|i| c[i].x * c[(i + 1) % k].y - c[(i + 1) % k].x * c[i].y)
        .sum();
    (0..k)
        .map(|i| {
            let (s, e) = (c[i], c[(i + 1) % k]);
            let edge = Vector2::new(e.x - s.x, e.y - s.y);
            let to = Vector2::new(p.x - s.x, p.y - s.y);
            area.signum() * edge.perp(&to) / edge.norm()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Every distractor seen where the world puts it: at pixels inside its
/// image (well inside every distractor edge), the layer of camera `i` has
/// the grey of the last distractor lying there. Returns the pixels checked.
fn layer_shows_the_distractors(faces: &[Face], layer: &Layer, cam: &Camera, i: usize) -> usize {
    let mut checked = 0;
    for (k, face) in faces.iter().enumerate() {
        let n = face.corners.len() as f64;
        let centroid = face
            .corners
            .iter()
            .fold(Point3::origin(), |s, c| s + c.coords / n);
        let Some(q) = cam.project(&centroid) else {
            continue;
        };
        assert!(cam.sees(&q, 0.0), "distractor {k} is in camera {i}'s view");
        let (x, y) = (q.x.floor(), q.y.floor());
        let p = on_table(cam, Point2::new(x + 0.5, y + 0.5));
        // A pixel spans well under 2 mm on the table here.
        if faces.iter().any(|f| inside(f, p).abs() < 3.0) {
            continue;
        }
        let want = faces
            .iter()
            .rev()
            .find(|f| inside(f, p) > 0.0)
            .map(|f| f.grey);
        let got = f64::from(layer.at(x as usize, y as usize));
        assert!(
            want.is_some_and(|g| (g - got).abs() < 1e-3),
            "camera {i}, distractor {k}: layer {got}, expected {want:?}"
        );
        checked += 1;
    }
    checked
}

fn clutter(count: usize, bright_edge: bool) -> BackgroundConfig {
    BackgroundConfig {
        distractors: count,
        bright_edge,
        ..BackgroundConfig::default()
    }
}

#[test]
fn distractors_lie_on_the_table_in_both_views_never_in_the_target_region() {
    let mut checked = 0;
    for seed in 0..8 {
        let config = with(clutter(8, true));
        let s = config.scene.clone();
        let mut r = rig(config, seed);
        r.capture().expect("sim capture");
        let backdrop = r.backdrop().expect("distractors make a backdrop");
        let faces = backdrop.distractors();
        assert_eq!(faces.len(), 9, "seed {seed}: the band and 8 shapes placed");
        for f in faces {
            assert!(f.corners.iter().all(|c| c.z == 0.0), "flat on the table");
            assert!((90.0..=230.0).contains(&f.grey));
            let k = f.corners.len();
            assert!(k != 3, "never a triangle");
        }
        // No distractor reaches into the target region grown by the target's size.
        let half = s.region_size_mm / 2.0 + s.target_base_mm.max(s.target_height_mm);
        let [cx, cy] = s.region_centre_mm;
        for i in 0..=100 {
            for j in 0..=100 {
                let p = Point3::new(
                    cx - half + 2.0 * half * f64::from(i) / 100.0,
                    cy - half + 2.0 * half * f64::from(j) / 100.0,
                    0.0,
                );
                assert!(
                    faces.iter().all(|f| inside(f, p) <= 0.0),
                    "seed {seed}: a distractor at {p}"
                );
            }
        }
        for (i, cam) in r.cameras().iter().enumerate() {
            checked += layer_shows_the_distractors(faces, backdrop.layer(i), cam, i);
        }
    }
    assert!(checked > 80, "{checked} distractors checked in the images");
}

#[test]
fn a_knocked_camera_rebuilds_its_layer_and_its_background_moves_with_it() {
    let bump = BumpConfig {
        after_move: 0,
        camera: CameraSide::Left,
        offset_mm: [20.0, -15.0, 10.0],
        turn_deg: [1.0, 2.0, 0.5],
    };
    // Distractors: where the new pose puts them, exactly.
    let mut r = rig(with(clutter(6, true)), 4);
    r.capture().expect("sim capture");
    let before = [0, 1].map(|i| r.backdrop().expect("backdrop").layer(i).clone());
    r.bump_camera(&bump);
    r.capture().expect("sim capture");
    let backdrop = r.backdrop().expect("backdrop");
    assert_ne!(
        backdrop.layer(0),
        &before[0],
        "the knocked camera's layer moved"
    );
    assert_eq!(backdrop.layer(1), &before[1], "the other one did not");
    let cam = &r.cameras()[0];
    assert!(layer_shows_the_distractors(backdrop.distractors(), backdrop.layer(0), cam, 0) >= 4);
    // A texture: shifted by the image motion of the work region's centre on the table.
    let mut r = rig(with(texture(30.0, 24.0)), 4);
    r.capture().expect("sim capture");
    let old_cam = r.cameras()[0].clone();
    let old = r.backdrop().expect("backdrop").layer(0).clone();
    r.bump_camera(&bump);
    r.capture().expect("sim capture");
    let new = r.backdrop().expect("backdrop").layer(0);
    let anchor = Point3::new(380.0, 0.0, 0.0);
    let d =
        r.cameras()[0].project(&anchor).expect("seen") - old_cam.project(&anchor).expect("seen");
    assert!(d.norm() > 20.0, "the bump moves the image by {d}");
    let bilinear = |l: &Layer, u: f64, v: f64| {
        let (x, y) = (u.floor(), v.floor());
        let (fx, fy) = (u - x, v - y);
        let at = |dx: f64, dy: f64| f64::from(l.at((x + dx) as usize, (y + dy) as usize));
        (at(0.0, 0.0) * (1.0 - fx) + at(1.0, 0.0) * fx) * (1.0 - fy)
            + (at(0.0, 1.0) * (1.0 - fx) + at(1.0, 1.0) * fx) * fy
    };
    let (mut shifted, mut still, mut n) = (0.0, 0.0, 0.0);
    for y in 150..426 {
        for x in 200..568 {
            let v = f64::from(new.at(x, y));
            shifted += (v - bilinear(&old, x as f64 - d.x, y as f64 - d.y)).abs();
            still += (v - f64::from(old.at(x, y))).abs();
            n += 1.0;
        }
    }
    let (shifted, still) = (shifted / n, still / n);
    assert!(
        shifted < 1.0 && still > 5.0,
        "mean |diff| shifted {shifted}, unshifted {still}"
    );
}

/// A temporary folder of this test process.
fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-clutter-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    dir
}

fn photo(path: &std::path::Path) -> BackgroundConfig {
    BackgroundConfig {
        kind: BackgroundKind::Photo,
        photo: Some(path.to_path_buf()),
        ..BackgroundConfig::default()
    }
}

/// A 160 x 120 checkerboard of 8 px squares, grey 120 and 200 (mean 160).
fn write_checkerboard(path: &std::path::Path) {
    let img = image::GrayImage::from_fn(160, 120, |x, y| {
        image::Luma([if (x / 8 + y / 8) % 2 == 0 { 120 } else { 200 }])
    });
    img.save(path).expect("the PNG is written");
}

#[test]
fn a_missing_photo_is_an_error_naming_its_path() {
    let missing = std::path::Path::new("/nonexistent/uvs-clutter/bg.png");
    let err = with(photo(missing)).check(()).expect_err("no such file");
    assert_eq!(err.key(), "render.background.photo");
    assert!(
        err.to_string().contains("/nonexistent/uvs-clutter/bg.png"),
        "{err}"
    );
    let mut no_path = photo(missing);
    no_path.photo = None;
    let err = with(no_path)
        .check(())
        .expect_err("kind photo without a photo");
    assert_eq!(err.key(), "render.background.photo");
    // Gone between the check and the rig's build: a set-up error, naming it.
    let path = temp_dir("gone").join("bg.png");
    write_checkerboard(&path);
    let checked = with(photo(&path)).check(()).expect("the photo is there");
    std::fs::remove_file(&path).expect("removed");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let err = SimRig::new(checked, &mut rng, 1)
        .map(|_| ())
        .expect_err("the photo is gone");
    assert!(
        err.to_string().contains(&path.display().to_string()),
        "{err}"
    );
}

#[test]
fn a_photo_composites_behind_the_scene() {
    let path = temp_dir("photo").join("bg.png");
    write_checkerboard(&path);
    let mut config = with(photo(&path));
    config.render.noise_sigma = 0.0;
    let mut r = rig(config, 2);
    let frame = r.capture().expect("sim capture");
    let backdrop = r.backdrop().expect("a photo has a backdrop");
    for (i, image) in [&frame.left, &frame.right].into_iter().enumerate() {
        let (mean, _) = mean_sd(image.as_raw().iter().map(|&p| f64::from(p)));
        assert!((mean - 160.0).abs() < 6.0, "camera {i}: mean grey {mean}");
        let layer = backdrop.layer(i);
        assert!(layer.pixels().iter().all(|v| (119.5..=200.5).contains(v)));
    }
    assert_ne!(
        backdrop.layer(0),
        backdrop.layer(1),
        "each camera its own crop"
    );
    std::fs::remove_file(&path).expect("removed");
}

#[test]
fn clutter_is_deterministic_for_a_seed_and_keeps_clear_of_the_blocks() {
    let cluttered = |mut c: SimConfig| {
        c.render.background = BackgroundConfig {
            bright_edge: true,
            ..clutter(6, true)
        };
        c.render.background.kind = BackgroundKind::Texture;
        c
    };
    for config in [cluttered(SimConfig::default()), cluttered(blocks_config())] {
        let a = checksum(&mut rig(config.clone(), 11));
        assert_eq!(
            a,
            checksum(&mut rig(config.clone(), 11)),
            "same seed, same bytes"
        );
        assert_ne!(a, checksum(&mut rig(config, 12)), "another seed");
    }
    for seed in 0..4 {
        let r = rig(cluttered(blocks_config()), seed);
        let size = BlocksConfig::default().size_mm;
        let faces = r.backdrop().expect("backdrop").distractors();
        assert!(faces.len() >= 5, "seed {seed}: {} placed", faces.len());
        for b in r.blocks_state().expect("a blocks scene").blocks {
            for f in faces {
                // The block's footprint lies within its half-diagonal.
                let p = Point3::new(b.centre.x, b.centre.y, 0.0);
                assert!(
                    inside(f, p) < -size / 2f64.sqrt(),
                    "seed {seed}: by a block"
                );
            }
        }
    }
}
