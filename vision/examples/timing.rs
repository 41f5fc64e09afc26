//! Times the triangle-tip extractor and the imageproc alternatives on a
//! synthetic 768 x 576 frame. Run with
//! `cargo run --release -p uvs-vision --example timing`.

use image::{GrayImage, Luma};
use imageproc::contours::find_contours;
use imageproc::contrast::{ThresholdType, otsu_level, threshold};
use imageproc::region_labelling::{Connectivity, connected_components};
use std::hint::black_box;
use std::time::Instant;
use uvs_vision::blobs::{Rect, find_blobs};
use uvs_vision::contour::outer_boundary;
use uvs_vision::threshold::{histogram, otsu_level as our_otsu};
use uvs_vision::{
    FeatureExtractor, HAND_TIP, ParamGuard, TARGET_TIP, TriangleTipExtractor, TriangleTipParams,
};

type Tri = [(f64, f64); 3];

fn inside(t: &Tri, x: f64, y: f64) -> bool {
    let s = |a: (f64, f64), b: (f64, f64)| (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
    let (d0, d1, d2) = (s(t[0], t[1]), s(t[1], t[2]), s(t[2], t[0]));
    (d0 >= 0.0 && d1 >= 0.0 && d2 >= 0.0) || (d0 <= 0.0 && d1 <= 0.0 && d2 <= 0.0)
}

/// 8 x 8 supersampled triangles, 3 x 3 binomial blur, noise sigma about 2.
fn frame(tris: &[Tri]) -> GrayImage {
    let (w, h) = (768u32, 576u32);
    let cov = GrayImage::from_fn(w, h, |x, y| {
        let mut n = 0;
        for sy in 0..8 {
            for sx in 0..8 {
                let (px, py) = (
                    f64::from(x) + (f64::from(sx) + 0.5) / 8.0,
                    f64::from(y) + (f64::from(sy) + 0.5) / 8.0,
                );
                n += u32::from(tris.iter().any(|t| inside(t, px, py)));
            }
        }
        Luma([(25.0 + 205.0 * f64::from(n) / 64.0) as u8])
    });
    let blurred = imageproc::filter::gaussian_blur_f32(&cov, 0.7);
    let mut state = 12345u32;
    GrayImage::from_fn(w, h, |x, y| {
        // Sum of 4 uniforms: roughly Gaussian, sigma about 2.
        let mut s = 0.0;
        for _ in 0..4 {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            s += f64::from(state >> 8) / f64::from(1u32 << 24) - 0.5;
        }
        let v = f64::from(blurred.get_pixel(x, y).0[0]) + 3.46 * s;
        Luma([v.round().clamp(0.0, 255.0) as u8])
    })
}

/// Mean and minimum time of `f` over `n` runs, in ms.
fn time<T>(n: usize, mut f: impl FnMut() -> T) -> (f64, f64) {
    let mut total = 0.0;
    let mut best = f64::INFINITY;
    for _ in 0..n {
        let t = Instant::now();
        black_box(f());
        let dt = t.elapsed().as_secs_f64() * 1e3;
        total += dt;
        best = best.min(dt);
    }
    (total / n as f64, best)
}

fn report(name: &str, (mean, min): (f64, f64)) {
    println!("{name:<58} mean {mean:7.3} ms   min {min:7.3} ms");
}

fn main() {
    let hand: Tri = [(350.3, 300.6), (322.0, 246.0), (371.0, 249.0)];
    let target: Tri = [(380.7, 380.2), (350.0, 446.0), (412.0, 444.0)];
    let merged_hand: Tri = [(380.9, 381.4), (352.0, 326.0), (401.0, 329.0)];
    // The separate scene with the camera rolled 40 deg about the image centre.
    let roll = |t: Tri| -> Tri {
        let (c, s) = (40f64.to_radians().cos(), 40f64.to_radians().sin());
        t.map(|(x, y)| {
            let (dx, dy) = (x - 384.0, y - 288.0);
            (384.0 + c * dx - s * dy, 288.0 + s * dx + c * dy)
        })
    };
    let (rolled_hand, rolled_target) = (roll(hand), roll(target));
    let img = frame(&[hand, target]);
    let img_merged = frame(&[merged_hand, target]);
    let img_rolled = frame(&[rolled_hand, rolled_target]);
    let n = 200;

    let no_roi = TriangleTipParams {
        roi_margin_px: 0.0,
        track_window_px: 0.0,
        ..Default::default()
    };
    for (label, image, h, t) in [
        ("separate", &img, hand, target),
        ("merged", &img_merged, merged_hand, target),
        ("rolled 40 deg", &img_rolled, rolled_hand, rolled_target),
    ] {
        let mut ex = TriangleTipExtractor::new(no_roi.clone().check(()).expect("valid parameters"));
        match ex.extract(image) {
            Ok(obs) => {
                for (name, truth) in [(HAND_TIP, h[0]), (TARGET_TIP, t[0])] {
                    if let Some(p) = obs.point(name) {
                        let e = ((p.position.x - truth.0).powi(2)
                            + (p.position.y - truth.1).powi(2))
                        .sqrt();
                        println!(
                            "{label}: {name} at ({:.3}, {:.3}), error {e:.3} px, residual {:.3} px",
                            p.position.x, p.position.y, p.residual_px
                        );
                    }
                }
                let merged = ex
                    .last_report()
                    .and_then(|r| r.hand.as_ref())
                    .is_some_and(|t| t.merged);
                println!("{label}: hand triangle from a merged blob: {merged}");
            }
            Err(e) => println!("{label}: {e}"),
        }
        report(
            &format!("extract, full frame, {label}"),
            time(n, || ex.extract(image)),
        );
    }
    let mut searcher = TriangleTipExtractor::new(
        TriangleTipParams {
            track_window_px: 0.0,
            ..Default::default()
        }
        .check(())
        .expect("valid parameters"),
    );
    report(
        "extract, region of interest (later frames, tracking off)",
        time(n, || searcher.extract(&img)),
    );
    let mut tracker = TriangleTipExtractor::default();
    report(
        "extract, tracked by the edges (later frames, default)",
        time(n, || tracker.extract(&img)),
    );
    let mut dense = TriangleTipExtractor::new(
        TriangleTipParams {
            track_spacing_px: 1.0,
            ..Default::default()
        }
        .check(())
        .expect("valid parameters"),
    );
    report(
        "extract, tracked, every pixel of the sides (spacing 1)",
        time(n, || dense.extract(&img)),
    );

    report(
        "ours: histogram + Otsu",
        time(n, || our_otsu(&histogram(&img))),
    );
    report(
        "imageproc: contrast::otsu_level",
        time(n, || otsu_level(&img)),
    );
    let level = otsu_level(&img);
    report(
        "ours: find_blobs (runs, union-find)",
        time(n, || {
            find_blobs(&img, level, Rect::full(768, 576), 200, 60_000)
        }),
    );
    report(
        "imageproc: threshold + connected_components + areas",
        time(n, || {
            let bin = threshold(&img, level, ThresholdType::Binary);
            let labels = connected_components(&bin, Connectivity::Eight, Luma([0u8]));
            let mut areas = vec![0usize; 16];
            for p in labels.pixels() {
                let l = p.0[0] as usize;
                if l < areas.len() {
                    areas[l] += 1;
                }
            }
            areas
        }),
    );
    let blobs = find_blobs(&img, level, Rect::full(768, 576), 200, 60_000);
    report(
        "ours: find_triangles (boundaries, polygons, corners)",
        time(n, || {
            uvs_vision::triangles::find_triangles(&blobs, Rect::full(768, 576), &no_roi)
        }),
    );
    let level_m = otsu_level(&img_merged);
    let merged_blobs = find_blobs(&img_merged, level_m, Rect::full(768, 576), 200, 60_000);
    if let Some(hourglass) = merged_blobs.first() {
        report(
            "ours: split_at_waist of the merged blob",
            time(n, || {
                uvs_vision::triangles::split_at_waist(hourglass, no_roi.waist_ratio)
            }),
        );
    }
    let shapes = uvs_vision::triangles::find_triangles(&blobs, Rect::full(768, 576), &no_roi).0;
    report(
        "ours: orient (apex readings of both triangles)",
        time(n, || {
            uvs_vision::orientation::orient(&shapes, &no_roi, &Default::default())
        }),
    );
    let sampler = uvs_vision::edges::Sampler::new(&img);
    report(
        "ours: 10000 bilinear samples",
        time(n, || {
            let mut acc = 0.0;
            for i in 0..10_000 {
                let f = f64::from(i);
                acc += sampler
                    .at(nalgebra::Point2::new(300.0 + f * 0.013, 250.0 + f * 0.007))
                    .unwrap_or(0.0);
            }
            acc
        }),
    );
    let bin = threshold(&img, level, ThresholdType::Binary);
    report(
        "imageproc: find_contours on the full binary frame",
        time(n, || find_contours::<i32>(&bin)),
    );
    let crop = image::imageops::crop_imm(&bin, 315, 240, 65, 70).to_image();
    report(
        "imageproc: find_contours on a 65 x 70 crop",
        time(n, || find_contours::<i32>(&crop)),
    );
    let window = Rect {
        x0: 315,
        y0: 240,
        x1: 380,
        y1: 310,
    };
    if let Some(blob) = find_blobs(&img, level, window, 1, usize::MAX)
        .into_iter()
        .max_by_key(|b| b.area)
    {
        report(
            "ours: outer_boundary of the blob in that crop",
            time(n, || outer_boundary(&blob.runs)),
        );
    }
}
