//! Block extractor accuracy on synthetic scenes: shaded cubes, towers,
//! fingertip pads on dark fingers and a held block, rendered through a
//! pinhole camera like the simulator's (1.2 m away, 30 degrees down,
//! f = 1930 px, 768 x 576, blur 0.7 px, noise 2), compared with the exact
//! projections of the box centres, face centres and edges.

use super::*;
use crate::synth::{Cam, Cuboid, Rng, render_faces, scene_faces};
use nalgebra::{Point3, Vector2, Vector3};
use uvs_params::ParamGuard;

const SIZE: (u32, u32) = (768, 576);
const BLUR: f64 = 0.7;
const BG: f64 = 25.0;
/// Block edge (mm).
const CUBE: f64 = 40.0;

fn camera(azimuth_deg: f64, roll_deg: f64) -> Cam {
    camera_at(1.0, azimuth_deg, roll_deg)
}

/// The camera `scale` times farther away with a `scale` times longer lens
/// (the same image scale; large `scale` is nearly affine).
fn camera_at(scale: f64, azimuth_deg: f64, roll_deg: f64) -> Cam {
    Cam::looking_at(
        Point3::new(0.0, 0.0, 20.0),
        1200.0 * scale,
        30.0,
        azimuth_deg,
        roll_deg,
        1930.0 * scale,
        (384.0, 288.0),
    )
}

/// Truth for one box as seen by a camera.
#[derive(Debug, Clone)]
struct BoxTruth {
    centre: Point2<f64>,
    top: Point2<f64>,
    bottom: Point2<f64>,
    /// Image directions of the top face's edges on the silhouette: those
    /// over the side faces turned away from the camera (two, or three in a
    /// face-on view in perspective).
    edge_dirs: Vec<Vector2<f64>>,
}

fn box_truth(cam: &Cam, b: &Cuboid) -> BoxTruth {
    let c = b.centre();
    let up = Vector3::new(0.0, 0.0, b.height / 2.0);
    let top = c + up;
    let half = b.size / 2.0;
    let [a0, a1] = b.axes();
    let mut edge_dirs = Vec::new();
    for (normal, along) in [(a0, a1), (-a0, a1), (a1, a0), (-a1, a0)] {
        let face = c + normal * half;
        if normal.dot(&(face - cam.eye())) > 0.0 {
            let mid = top + normal * half;
            let d = cam.project(&(mid + along * half)) - cam.project(&(mid - along * half));
            edge_dirs.push(d / d.norm());
        }
    }
    BoxTruth {
        centre: cam.project(&c),
        top: cam.project(&top),
        bottom: cam.project(&(c - up)),
        edge_dirs,
    }
}

/// Angle between two undirected image directions, degrees in [0, 90].
fn line_angle_deg(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    let c = (a.dot(&b) / (a.norm() * b.norm())).abs().min(1.0);
    c.acos().to_degrees()
}

#[derive(Default)]
struct Errors {
    centroid: Vec<f64>,
    top: Vec<f64>,
    bottom: Vec<f64>,
    vertical: Vec<f64>,
    edge_deg: Vec<f64>,
    length: Vec<f64>,
    angle_deg: Vec<f64>,
    mid: Vec<(f64, f64)>,
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

impl Errors {
    fn add(&mut self, obs: &Observation, i: usize, t: &BoxTruth, prefix: Option<&str>) {
        let name = |part: &str| match prefix {
            Some(p) => format!("{p}_{part}"),
            None => block_point(i, part),
        };
        let pos = |part: &str| {
            obs.point(&name(part))
                .unwrap_or_else(|| panic!("no {}", name(part)))
                .position
        };
        self.centroid.push((pos("centroid") - t.centre).norm());
        self.top.push((pos("top") - t.top).norm());
        self.bottom.push((pos("bottom") - t.bottom).norm());
        let v = obs
            .line(&name("vertical"))
            .unwrap_or_else(|| panic!("no {}", name("vertical")));
        self.vertical
            .push(((v.end - v.start) - (t.top - t.bottom)).norm());
        let (dv, tv) = (v.end - v.start, t.top - t.bottom);
        self.length.push(dv.norm() - tv.norm());
        self.angle_deg
            .push(tv.perp(&dv).atan2(tv.dot(&dv)).to_degrees());
        let mid_found = Point2::from((pos("top").coords + pos("bottom").coords) / 2.0);
        let mid_true = Point2::from((t.top.coords + t.bottom.coords) / 2.0);
        self.mid.push((
            (mid_found - mid_true).dot(&tv.normalize()),
            (mid_found - mid_true).perp(&tv.normalize()),
        ));
        for k in 0..2 {
            if let Some(e) = obs.line(&name(&format!("edge_{k}"))) {
                let d = e.end - e.start;
                let err = (t.edge_dirs.iter())
                    .map(|&t| line_angle_deg(d, t))
                    .fold(f64::INFINITY, f64::min);
                self.edge_deg.push(err);
            }
        }
    }

    /// Asserts RMS and max bounds: centroid, top and bottom, vertical vector, edge angle.
    #[allow(clippy::too_many_arguments)]
    fn check(
        &self,
        c_rms: f64,
        c_max: f64,
        tb_rms: f64,
        tb_max: f64,
        v_rms: f64,
        v_max: f64,
        e_rms: f64,
        e_max: f64,
    ) {
        let tb: Vec<f64> = self.top.iter().chain(&self.bottom).copied().collect();
        for (what, v, r, m) in [
            ("centroid", &self.centroid, c_rms, c_max),
            ("top and bottom", &tb, tb_rms, tb_max),
            ("vertical vector", &self.vertical, v_rms, v_max),
            ("edge angle", &self.edge_deg, e_rms, e_max),
        ] {
            assert!(rms(v) < r, "{what}: RMS {:.3} >= {r}", rms(v));
            assert!(max(v) < m, "{what}: max {:.3} >= {m}", max(v));
        }
        assert!(
            self.edge_deg.len() >= self.centroid.len(),
            "an edge for every box"
        );
    }

    fn print(&self, label: &str) {
        eprintln!(
            "{label}: {} boxes; centroid RMS {:.3} max {:.3} px; top RMS {:.3} max {:.3}; bottom RMS {:.3} max {:.3}; vertical vector RMS {:.3} max {:.3} px; {} edges RMS {:.3} max {:.3} deg",
            self.centroid.len(),
            rms(&self.centroid),
            max(&self.centroid),
            rms(&self.top),
            max(&self.top),
            rms(&self.bottom),
            max(&self.bottom),
            rms(&self.vertical),
            max(&self.vertical),
            self.edge_deg.len(),
            rms(&self.edge_deg),
            max(&self.edge_deg),
        );
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let along: Vec<f64> = self.mid.iter().map(|m| m.0).collect();
        let across: Vec<f64> = self.mid.iter().map(|m| m.1).collect();
        eprintln!(
            "   vertical length error mean {:.3} RMS {:.3} px; angle mean {:.3} RMS {:.3} deg; top-bottom midpoint along mean {:.3} RMS {:.3}, across mean {:.3} RMS {:.3}",
            mean(&self.length),
            rms(&self.length),
            mean(&self.angle_deg),
            rms(&self.angle_deg),
            mean(&along),
            rms(&along),
            mean(&across),
            rms(&across)
        );
    }
}

/// Three boxes in a line across the view with the given yaws and heights
/// (multiples of a cube), jittered positions.
fn row_of_boxes(rng: &mut Rng, yaws: [f64; 3], heights: [f64; 3]) -> Vec<Cuboid> {
    (0..3)
        .map(|k| {
            let x = -130.0 + 130.0 * k as f64 + rng.uniform(-15.0, 15.0);
            let y = rng.uniform(-30.0, 30.0);
            let mut b = Cuboid::cube(x, y, CUBE, yaws[k]);
            b.height = CUBE * heights[k];
            b
        })
        .collect()
}

fn extract(img: &GrayImage) -> (Result<Observation, VisionError>, BlockReport) {
    let mut ex = BlockExtractor::default();
    let r = ex.extract(img);
    let report = ex.last_report().cloned().expect("a report");
    (r, report)
}

/// Runs random free-block scenes; returns the errors.
fn free_block_errors(
    scale: f64,
    seeds: std::ops::Range<u64>,
    noise: f64,
    heights: [f64; 3],
    yaw: impl Fn(f64, &mut Rng) -> f64,
) -> Errors {
    let mut errs = Errors::default();
    for seed in seeds {
        let mut rng = Rng::new(seed);
        let az = rng.uniform(-45.0, 45.0);
        let cam = camera_at(scale, az, rng.uniform(-3.0, 3.0));
        let yaws = [yaw(az, &mut rng), yaw(az, &mut rng), yaw(az, &mut rng)];
        let boxes = row_of_boxes(&mut rng, yaws, heights);
        let groups: Vec<Vec<Cuboid>> = boxes.iter().map(|b| vec![b.clone()]).collect();
        let img = render_faces(SIZE, &scene_faces(&cam, &groups), BG, BLUR, noise, &mut rng);
        let (r, report) = extract(&img);
        let obs = r.unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert_eq!(
            block_count(&obs),
            3,
            "seed {seed} (yaws {yaws:?}): {:?}",
            report.rejected
        );
        let mut truths: Vec<BoxTruth> = boxes.iter().map(|b| box_truth(&cam, b)).collect();
        truths.sort_by(|a, b| a.centre.x.total_cmp(&b.centre.x));
        for (i, t) in truths.iter().enumerate() {
            errs.add(&obs, i, t, None);
        }
        assert!(obs.point(HAND).is_none() && report.held.is_none());
    }
    errs
}

#[test]
fn free_blocks_at_random_yaws() {
    let errs = free_block_errors(1.0, 0..60, 2.0, [1.0; 3], |_, r| r.uniform(0.0, 90.0));
    errs.print("free blocks, noise 2");
    errs.check(0.2, 1.0, 0.25, 1.5, 0.35, 1.5, 0.2, 2.0);
    // Nearly affine (the camera 100 times farther, same image scale): what
    // is left is the image processing alone.
    let errs = free_block_errors(100.0, 0..30, 2.0, [1.0; 3], |_, r| r.uniform(0.0, 90.0));
    errs.print("free blocks, noise 2, nearly affine");
    errs.check(0.15, 0.6, 0.25, 1.0, 0.35, 1.5, 0.2, 1.5);
}

#[test]
fn face_on_and_corner_on_views() {
    // Yaw relative to the camera's line of sight: 0 is face-on.
    for rel in [0.0, 1.0, 3.0, 8.0, 45.0, 87.0] {
        let errs = free_block_errors(1.0, 100..110, 2.0, [1.0; 3], |az, r| {
            -az + rel + r.uniform(-0.3, 0.3)
        });
        errs.print(&format!("yaw {rel} deg from face-on"));
        errs.check(0.3, 0.8, 0.45, 1.2, 0.6, 1.4, 0.6, 2.5);
    }
}

/// Face-on boxes low in the view, where the camera looks down on them most
/// steeply. In perspective the top face's depth edges then flank its far
/// edge on the outline, nearly in line with the front face's vertical edges
/// (three sides over the top, one under): such boxes used to be rejected.
#[test]
fn face_on_views_low_in_the_image() {
    let mut errs = Errors::default();
    let mut three_in_a_chain = 0;
    for seed in 300..320 {
        let mut rng = Rng::new(seed);
        let az = rng.uniform(-45.0, 45.0);
        let cam = camera_at(0.7, az, rng.uniform(-3.0, 3.0));
        let (s, c) = az.to_radians().sin_cos();
        // Toward the camera (down the image) and across the view.
        let (toward, across) = (Vector2::new(-s, -c), Vector2::new(c, -s));
        let boxes: Vec<Cuboid> = [-1.0, 0.0, 1.0]
            .iter()
            .map(|k| {
                let p = toward * rng.uniform(120.0, 160.0)
                    + across * (k * 110.0 + rng.uniform(-10.0, 10.0));
                Cuboid::cube(p.x, p.y, CUBE, -az + rng.uniform(-1.0, 1.0))
            })
            .collect();
        let groups: Vec<Vec<Cuboid>> = boxes.iter().map(|b| vec![b.clone()]).collect();
        let img = render_faces(SIZE, &scene_faces(&cam, &groups), BG, BLUR, 2.0, &mut rng);
        let (r, report) = extract(&img);
        let obs = r.unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert_eq!(block_count(&obs), 3, "seed {seed}: {:?}", report.rejected);
        let mut truths: Vec<BoxTruth> = boxes.iter().map(|b| box_truth(&cam, b)).collect();
        truths.sort_by(|a, b| a.centre.x.total_cmp(&b.centre.x));
        for (i, t) in truths.iter().enumerate() {
            errs.add(&obs, i, t, None);
            let sides = &report.blocks[i].shape.sides;
            let count = |kind| sides.iter().filter(|s| s.kind == kind).count();
            if count(SideKind::Upper) == 3 || count(SideKind::Lower) == 3 {
                three_in_a_chain += 1;
            }
        }
    }
    errs.print("face-on, low in the view");
    eprintln!("   {three_in_a_chain} of 60 with three sides over the top or under");
    assert!(three_in_a_chain >= 10, "the scenes must hold the case");
    // The camera is closer than in the other tests (0.84 m, a shorter
    // lens): the vertical's image is a little longer than the box's.
    errs.check(0.3, 0.8, 0.5, 1.3, 0.9, 1.4, 0.3, 2.0);
}

/// Face-on cubes of `size_mm` (seeds `seeds`), their top face `step`
/// grey levels brighter than the front face, under noise in `noise`: each
/// found alone, its height from the step into the top face; the errors.
fn face_on_cubes(
    seeds: std::ops::Range<u64>,
    size_mm: f64,
    step: (f64, f64),
    noise: (f64, f64),
) -> Errors {
    let mut errs = Errors::default();
    for seed in seeds {
        let mut rng = Rng::new(seed);
        let az = rng.uniform(-45.0, 45.0);
        let cam = Cam::looking_at(
            Point3::new(0.0, 0.0, 20.0),
            rng.uniform(1000.0, 1400.0),
            rng.uniform(25.0, 40.0),
            az,
            rng.uniform(-3.0, 3.0),
            1930.0,
            (384.0, 288.0),
        );
        let mut cube = Cuboid::cube(
            rng.uniform(-40.0, 40.0),
            rng.uniform(-20.0, 20.0),
            size_mm,
            -az + rng.uniform(-0.3, 0.3),
        );
        cube.side_grey = (cube.top_grey - rng.uniform(step.0, step.1), 0.0);
        let (blur, noise) = (rng.uniform(0.7, 1.3), rng.uniform(noise.0, noise.1));
        let groups = vec![vec![cube.clone()]];
        let img = render_faces(SIZE, &scene_faces(&cam, &groups), BG, blur, noise, &mut rng);
        let (r, report) = extract(&img);
        let obs = r.unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert_eq!(block_count(&obs), 1, "seed {seed}: {:?}", report.rejected);
        assert_eq!(
            report.blocks[0].shape.height_source,
            HeightSource::TopFace,
            "seed {seed}: the height from the outline"
        );
        errs.add(&obs, 0, &box_truth(&cam, &cube), None);
    }
    errs
}

/// A cube seen face-on from above: its outline is a rectangle, and only the
/// shading step from the front face up into the top face tells the front
/// face's height from the top face's depth. With the light on the front
/// face that step is faint (16-22 grey levels of a 200-level block), blurred
/// over a pixel or two and under noise up to 4: it is still found, and the
/// height is the front face's, never the whole outline's (which is half as
/// long again).
#[test]
fn a_face_on_cube_with_a_faint_step_into_its_top_face() {
    let errs = face_on_cubes(400..420, 50.0, (16.0, 22.0), (1.0, 4.0));
    errs.print("face-on, a faint step into the top face");
    // In perspective the front face's vertical edges, nearer the camera,
    // are a little longer than the vertical through the centre.
    errs.check(0.3, 0.8, 0.6, 1.5, 1.0, 2.0, 0.6, 2.0);
}

/// The same on a small cube (30 mm, some 45 px across) in a noisy image
/// (noise 3-4): fewer profiles cross its front face, and the step they
/// look for is as faint, so each profile averages a few lines across
/// itself to see it.
#[test]
fn a_small_face_on_cube_with_a_faint_step_in_a_noisy_image() {
    let errs = face_on_cubes(500..520, 30.0, (14.0, 18.0), (3.0, 4.0));
    errs.print("small, face-on, a faint step, noisy");
    errs.check(0.3, 0.8, 0.6, 1.5, 1.0, 2.0, 0.6, 2.0);
}

#[test]
fn towers_of_two_and_three() {
    let errs = free_block_errors(1.0, 200..220, 2.0, [1.0, 2.0, 3.0], |_, r| {
        r.uniform(0.0, 90.0)
    });
    errs.print("a block and towers of 2 and 3");
    errs.check(0.2, 0.8, 0.3, 1.6, 0.4, 2.5, 0.3, 2.5);
}

/// Towers of two cubes set down the way a hand does: the upper a millimetre
/// or two off and a degree or two turned, so each vertical side of the
/// tower has a small step where the cubes meet. The tower is still one box
/// from the lower cube's bottom to the upper cube's top.
#[test]
fn towers_of_cubes_slightly_off() {
    let mut errs = Errors::default();
    for seed in 300..340 {
        let mut rng = Rng::new(seed);
        let az = rng.uniform(-45.0, 45.0);
        let cam = camera_at(1.0, az, rng.uniform(-3.0, 3.0));
        let lower = Cuboid::cube(
            rng.uniform(-60.0, 60.0),
            rng.uniform(-30.0, 30.0),
            CUBE,
            rng.uniform(0.0, 90.0),
        );
        let mut upper = lower.clone();
        upper.base += Vector3::new(rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), CUBE);
        upper.yaw_deg += rng.uniform(-2.0, 2.0);
        let groups = vec![vec![lower.clone(), upper.clone()]];
        let img = render_faces(SIZE, &scene_faces(&cam, &groups), BG, BLUR, 2.0, &mut rng);
        let (r, report) = extract(&img);
        let obs = r.unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        // A step as long as a side can make a notch as big as a finger's:
        // the tower is then reported as the held block.
        let prefix = match (block_count(&obs), &report.held) {
            (1, None) => None,
            (0, Some(_)) => Some("held"),
            (n, _) => panic!("seed {seed}: {n} blocks; {:?}", report.rejected),
        };
        let half = Vector3::new(0.0, 0.0, CUBE / 2.0);
        let (bottom, top) = (lower.centre() - half, upper.centre() + half);
        let tower = BoxTruth {
            centre: cam.project(&Point3::from((bottom.coords + top.coords) / 2.0)),
            top: cam.project(&top),
            bottom: cam.project(&bottom),
            edge_dirs: box_truth(&cam, &upper).edge_dirs,
        };
        errs.add(&obs, 0, &tower, prefix);
    }
    errs.print("towers of two cubes slightly off");
    // Not one box: with the upper cube up to 2 mm (about 3 px) off the
    // lower, the tower's centre, ends and vertical are good to a few pixels;
    // its top edges, the upper cube's, are as good as a lone cube's. A
    // step read as a bend of the side made the bottom 17 px off, an edge
    // 21 degrees, and one tower no box at all.
    errs.check(1.5, 4.5, 1.5, 6.0, 2.2, 6.0, 0.3, 2.0);
}

#[test]
fn more_noise() {
    let errs = free_block_errors(1.0, 300..320, 5.0, [1.0; 3], |_, r| r.uniform(0.0, 90.0));
    errs.print("free blocks, noise 5");
    errs.check(0.2, 0.8, 0.35, 1.5, 0.5, 2.5, 0.25, 2.0);
}

#[test]
fn a_held_block_measured_along_its_axis_is_centred_wherever_the_pads_hold_it() {
    // The pads' midpoint is on the block's vertical axis, but a grasp can
    // hold the block up to a few millimetres above or below its centre: the
    // centre comes from the silhouette's ends on the profile, not the pads.
    let mut rng = Rng::new(77);
    let mut errs = Vec::new();
    for k in 0..12 {
        let az = rng.uniform(-45.0, 45.0);
        let cam = camera(az, rng.uniform(-3.0, 3.0));
        let mut cube = Cuboid::cube(rng.uniform(-60.0, 60.0), 0.0, CUBE, rng.uniform(0.0, 90.0));
        cube.base.z = rng.uniform(40.0, 100.0);
        let img = render_faces(
            SIZE,
            &scene_faces(&cam, &[vec![cube.clone()]]),
            BG,
            BLUR,
            2.0,
            &mut rng,
        );
        let (w, h) = img.dimensions();
        let lv = levels(&img, Rect::full(w, h), None).expect("levels");
        let params = BlockParams::default();
        let search = ShapeSearch {
            params: &params,
            threshold: lv.threshold,
            contrast: lv.contrast(),
            avoid: &|_| false,
            cut: &|_| false,
            occluded: true,
            background: lv.background,
        };
        let truth = box_truth(&cam, &cube);
        let vertical = truth.top - truth.bottom;
        let up = vertical / vertical.norm();
        for offset_px in [-8.0, 0.0, 8.0] {
            let on_axis = truth.centre + up * offset_px;
            let shape = silhouette::column_box(&Sampler::new(&img), on_axis, up, &search)
                .unwrap_or_else(|e| panic!("scene {k}, offset {offset_px}: {e}"));
            let err = (shape.centre - truth.centre).norm();
            assert!(
                err < 1.0,
                "scene {k}, offset {offset_px} px: centre {err:.2} px off"
            );
            let height_err = (shape.height_px - vertical.norm()).abs();
            assert!(
                height_err < 1.5,
                "scene {k}, offset {offset_px} px: height {height_err:.2} px off"
            );
            errs.push(err);
        }
    }
    eprintln!(
        "held block along its axis: centre RMS {:.3} max {:.3} px",
        rms(&errs),
        max(&errs)
    );
}

#[test]
fn images_without_blocks_are_errors() {
    let mut ex = BlockExtractor::default();
    let flat = GrayImage::from_pixel(100, 80, image::Luma([25]));
    assert!(matches!(
        ex.extract(&flat),
        Err(VisionError::NotFound {
            feature: BLOCKS,
            ..
        })
    ));
    let tiny = GrayImage::from_pixel(10, 10, image::Luma([25]));
    assert!(matches!(
        ex.extract(&tiny),
        Err(VisionError::InvalidImage { .. })
    ));
    // A bright square touching the border and a speck: no features.
    let mut img = GrayImage::from_pixel(200, 150, image::Luma([25]));
    for y in 0..60 {
        for x in 0..60 {
            img.put_pixel(x, y, image::Luma([220]));
        }
    }
    img.put_pixel(150, 100, image::Luma([220]));
    let err = ex.extract(&img).expect_err("nothing usable");
    assert!(err.to_string().contains("border"), "{err}");
    let bad = BlockParams {
        min_scans: 0,
        ..Default::default()
    }
    .check(());
    assert_eq!(
        bad.map(|_| ()).map_err(|e| e.key().to_string()),
        Err("min_scans".into())
    );
}

#[test]
fn name_helpers() {
    assert_eq!(block_point(2, "top"), "block_2_top");
    assert_eq!(block_line(0, "edge_1"), "block_0_edge_1");
    let mut obs = Observation::default();
    assert_eq!(block_count(&obs), 0);
    for i in [0, 1, 3] {
        obs.points.push(PointFeature {
            name: block_point(i, "centroid"),
            position: Point2::origin(),
            residual_px: 0.0,
            sigma_px: None,
        });
    }
    assert_eq!(block_count(&obs), 2, "counts the blocks 0..n without a gap");
}

/// Two cubes a gap apart on the table, the second behind the first along
/// the camera's line of sight and `across` cube widths to the side, so that
/// in the image the first hides part of the second (or, farther to the
/// side, they touch at a corner): their silhouettes are one blob.
fn overlapping_pair(rng: &mut Rng, across: f64) -> (Cam, Vec<Cuboid>) {
    let cam = camera(rng.uniform(-40.0, 40.0), rng.uniform(-3.0, 3.0));
    let cubes = pair_behind(rng, &cam, CUBE, across);
    (cam, cubes)
}

/// Two cubes of edge `size` (mm), the second behind the first from `cam`
/// and `across` widths to the side.
fn pair_behind(rng: &mut Rng, cam: &Cam, size: f64, across: f64) -> Vec<Cuboid> {
    let eye = cam.eye();
    let away = Vector2::new(-eye.x, -eye.y).normalize();
    let side = Vector2::new(-away.y, away.x);
    let behind = away * size * rng.uniform(1.4, 1.8) + side * size * across;
    vec![
        Cuboid::cube(0.0, 0.0, size, rng.uniform(0.0, 90.0)),
        Cuboid::cube(behind.x, behind.y, size, rng.uniform(0.0, 90.0)),
    ]
}

/// Readings of two cubes rendered as one blob: how many pairs merged into
/// one blob, how many of those were read as two boxes, and their errors.
#[derive(Default)]
struct PairReadings {
    errs: Errors,
    read: usize,
    merged: usize,
}

impl PairReadings {
    /// Renders and reads `cubes` from `cam`; never one box for two.
    fn read(&mut self, cam: &Cam, cubes: &[Cuboid], rng: &mut Rng, what: &str) {
        let groups: Vec<Vec<Cuboid>> = cubes.iter().map(|b| vec![b.clone()]).collect();
        let img = render_faces(SIZE, &scene_faces(cam, &groups), BG, BLUR, 2.0, rng);
        let (r, report) = extract(&img);
        let count = r.as_ref().map_or(0, block_count);
        assert_ne!(count, 1, "{what}: two cubes read as one box");
        if report.blobs != 1 {
            return; // the silhouettes do not touch in this view
        }
        self.merged += 1;
        if let (Ok(obs), 2) = (&r, count) {
            self.read += 1;
            let mut truths: Vec<BoxTruth> = cubes.iter().map(|b| box_truth(cam, b)).collect();
            truths.sort_by(|a, b| a.centre.x.total_cmp(&b.centre.x));
            for (i, t) in truths.iter().enumerate() {
                self.errs.add(obs, i, t, None);
            }
        }
    }
}

#[test]
fn large_cubes_seen_steeply_one_partly_behind_the_other_are_read_as_two() {
    // Cubes about 100 px across from a camera looking down 40 degrees, lit
    // from anywhere: the front cube's corner on the cut can lie some pixels
    // inside the silhouette of the one behind, where no edge is seen; its
    // sides still give it. Never one box for two; the centres within 6 px
    // (6 % of the cube's width).
    let mut pairs = PairReadings::default();
    for seed in 0..120 {
        let mut rng = Rng::new(7100 + seed);
        let cam = Cam::looking_at(
            Point3::new(0.0, 0.0, 25.0),
            1000.0,
            40.0,
            rng.uniform(-40.0, 40.0),
            rng.uniform(-3.0, 3.0),
            1930.0,
            (384.0, 288.0),
        );
        let across = rng.uniform(0.6, 1.1);
        let light = rng.uniform(0.0, 360.0);
        let mut cubes = pair_behind(&mut rng, &cam, 50.0, across);
        for c in &mut cubes {
            c.light_deg = light;
        }
        pairs.read(&cam, &cubes, &mut rng, &format!("seed {seed}"));
    }
    let PairReadings { errs, read, merged } = pairs;
    eprintln!("{read} of {merged} merged pairs read as two");
    errs.print("large, steep, partly behind");
    assert!(merged >= 90, "{merged} of 120 merged");
    assert!(
        read * 3 >= merged * 2,
        "{read} of {merged} read as two boxes"
    );
    assert!(
        max(&errs.centroid) < 6.0,
        "centroid max {:.2}",
        max(&errs.centroid)
    );
    assert!(
        rms(&errs.centroid) < 2.0,
        "centroid RMS {:.2}",
        rms(&errs.centroid)
    );
}

#[test]
fn cubes_overlapping_in_the_image_are_read_as_two_boxes_or_not_at_all() {
    // The second cube partly behind the first (0.7-0.9 of a width to the
    // side) or touching it at a corner (1.0-1.2): one blob, two boxes. Where
    // a part cannot be measured (a face-on cube whose corner the cut takes),
    // the blob is not read as boxes at all: never one box for two.
    for (label, across) in [("partly behind", 0.8), ("touching at a corner", 1.1)] {
        let mut pairs = PairReadings::default();
        let trials = 40;
        for seed in 0..trials as u64 {
            let mut rng = Rng::new(7000 + seed);
            let across = across + rng.uniform(-0.1, 0.1);
            let (cam, cubes) = overlapping_pair(&mut rng, across);
            pairs.read(&cam, &cubes, &mut rng, &format!("{label}, seed {seed}"));
        }
        let PairReadings { errs, read, merged } = pairs;
        errs.print(label);
        assert!(
            merged * 4 >= trials * 3,
            "{label}: {merged} of {trials} merged"
        );
        assert!(
            read * 2 >= merged,
            "{label}: {read} of {merged} read as two boxes"
        );
        assert!(
            max(&errs.centroid) < 3.0,
            "{label}: centroid max {:.2}",
            max(&errs.centroid)
        );
        assert!(
            rms(&errs.centroid) < 1.2,
            "{label}: centroid RMS {:.2}",
            rms(&errs.centroid)
        );
    }
}

#[test]
fn a_small_held_block_that_a_finger_in_front_cuts_into_thin_strips_is_still_the_held_block() {
    // A 25 mm cube (about 40 px) held in the air with a dark finger 12 mm
    // wide standing in front of it down to near its bottom, its pad pressed
    // on the front face: what is left of the cube beside and below the
    // finger is thinner than the pads' opening disc anywhere.
    let mut rng = Rng::new(5);
    for az in [-20.0, 0.0, 25.0] {
        let cam = camera(az, 0.0);
        let mut cube = Cuboid::cube(0.0, 0.0, 25.0, az);
        cube.base.z = 60.0;
        let c = cube.centre();
        let to_eye = Vector3::new(cam.eye().x - c.x, cam.eye().y - c.y, 0.0).normalize();
        let across = to_eye.y.atan2(to_eye.x).to_degrees() + 90.0;
        let dark = |at: Point3<f64>, size: f64, depth: f64, height: f64, grey: f64| Cuboid {
            base: at,
            yaw_deg: across,
            size,
            depth,
            height,
            top_grey: grey,
            side_grey: (grey, 0.0),
            light_deg: 0.0,
        };
        let front = Point3::new(c.x, c.y, 0.0) + to_eye * 16.5;
        let finger = dark(front + Vector3::new(0.0, 0.0, 76.0), 12.0, 8.0, 100.0, 45.0);
        let pad = dark(front + Vector3::new(0.0, 0.0, 73.0), 8.0, 8.0, 6.0, 235.0);
        let img = render_faces(
            SIZE,
            &scene_faces(&cam, &[vec![cube.clone()], vec![finger, pad]]),
            BG,
            BLUR,
            2.0,
            &mut rng,
        );
        let (obs, report) = extract(&img);
        let obs = obs.unwrap_or_else(|e| panic!("azimuth {az}: {e}"));
        let truth = box_truth(&cam, &cube);
        let held = obs
            .point(HELD_CENTROID)
            .unwrap_or_else(|| panic!("azimuth {az}: no held block: {report:?}"));
        // 0.05-0.55 px measured; a tenth of the block leaves room for a
        // centre from the silhouette's hull where no box fits.
        let height = (truth.top - truth.bottom).norm();
        let err = (held.position - truth.centre).norm();
        eprintln!("azimuth {az}: held centre {err:.2} px off (block {height:.0} px high)");
        assert!(
            err < 0.1 * height,
            "azimuth {az}: held centre {err:.1} px off (block {height:.0} px high)"
        );
        assert_eq!(
            block_count(&obs),
            0,
            "azimuth {az}: not a block on the table"
        );
    }
}
