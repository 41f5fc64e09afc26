//! Renders plates into 8-bit grey images the way a CCD camera would: exact
//! area coverage at the edges (anti-aliasing), a Gaussian blur for the lens,
//! additive Gaussian sensor noise, rounding to whole grey levels.

use super::camera::Camera;
use super::scene::Plate;
use image::GrayImage;
use nalgebra::Point2;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// How images are degraded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Gaussian blur of the optics, pixels (0 = none).
    pub blur_sigma_px: f64,
    /// Additive sensor noise, grey levels (0 = none).
    pub noise_sigma: f64,
    /// Supersamples per pixel side on edge pixels.
    pub supersample: u32,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            blur_sigma_px: 0.7,
            noise_sigma: 2.0,
            supersample: 8,
        }
    }
}

/// A triangle projected into one camera's ideal (undistorted) pixel plane.
struct Projected {
    corners: [Point2<f64>; 3],
    grey: f64,
}

impl Projected {
    /// Signed distances (pixels, positive inside) of `q` to the three edges; the smallest.
    fn inside_distance(&self, q: &Point2<f64>) -> f64 {
        let [a, b, c] = self.corners;
        let orientation = (b - a).perp(&(c - a)).signum();
        [(a, b), (b, c), (c, a)]
            .iter()
            .map(|(s, e)| {
                let edge = e - s;
                orientation * edge.perp(&(q - s)) / edge.norm()
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// Render `plates` as seen by `camera` on a uniform `background`.
pub fn render<R: Rng>(
    camera: &Camera,
    plates: &[Plate],
    background: f64,
    config: &RenderConfig,
    rng: &mut R,
) -> GrayImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut buf = vec![background as f32; w * h];
    // The region that differs from the background, for a cheaper blur.
    let mut dirty: Option<(usize, usize, usize, usize)> = None;
    for plate in plates {
        let Some(corners) = project_all(camera, plate) else {
            continue;
        };
        let tri = Projected {
            corners,
            grey: plate.grey,
        };
        let Some((x0, y0, x1, y1)) = pixel_bounds(camera, plate, 2.0) else {
            continue;
        };
        dirty = Some(match dirty {
            None => (x0, y0, x1, y1),
            Some((a, b, c, d)) => (a.min(x0), b.min(y0), c.max(x1), d.max(y1)),
        });
        let n = config.supersample.max(1);
        let step = 1.0 / f64::from(n);
        for y in y0..y1 {
            for x in x0..x1 {
                let centre = Point2::new(x as f64 + 0.5, y as f64 + 0.5);
                let d = tri.inside_distance(&camera.undistort(&centre));
                let coverage = if d > 1.0 {
                    1.0
                } else if d < -1.0 {
                    0.0
                } else {
                    let mut hits = 0u32;
                    for sy in 0..n {
                        for sx in 0..n {
                            let s = Point2::new(
                                x as f64 + (f64::from(sx) + 0.5) * step,
                                y as f64 + (f64::from(sy) + 0.5) * step,
                            );
                            if tri.inside_distance(&camera.undistort(&s)) > 0.0 {
                                hits += 1;
                            }
                        }
                    }
                    f64::from(hits) / f64::from(n * n)
                };
                if coverage > 0.0 {
                    let px = &mut buf[y * w + x];
                    let value = background + (tri.grey - background) * coverage;
                    // White on white: the brighter wins (silhouettes of one grey).
                    *px = px.max(value as f32);
                }
            }
        }
    }
    if let Some((x0, y0, x1, y1)) = dirty
        && config.blur_sigma_px > 0.0
    {
        blur_region(&mut buf, w, h, config.blur_sigma_px, (x0, y0, x1, y1));
    }
    let sigma = config.noise_sigma as f32;
    let pixels = buf
        .into_iter()
        .map(|v| {
            let noise: f32 = if sigma > 0.0 {
                StandardNormal.sample(rng)
            } else {
                0.0
            };
            (v + sigma * noise).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    GrayImage::from_raw(camera.width, camera.height, pixels)
        .expect("buffer has width * height pixels")
}

fn project_all(camera: &Camera, plate: &Plate) -> Option<[Point2<f64>; 3]> {
    let [a, b, c] = plate.corners;
    Some([
        camera.project_ideal(&a)?,
        camera.project_ideal(&b)?,
        camera.project_ideal(&c)?,
    ])
}

/// Pixel box (x0, y0, x1, y1), exclusive ends, that holds the plate's distorted
/// image plus `margin` pixels, clipped to the image; `None` if off-image.
fn pixel_bounds(
    camera: &Camera,
    plate: &Plate,
    margin: f64,
) -> Option<(usize, usize, usize, usize)> {
    let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    // Distortion bends edges, so bound sampled edge points, not only corners.
    for p in plate.edge_samples(16) {
        let q = camera.project(&p)?;
        lo = Point2::new(lo.x.min(q.x), lo.y.min(q.y));
        hi = Point2::new(hi.x.max(q.x), hi.y.max(q.y));
    }
    let clip = |v: f64, max: u32| v.clamp(0.0, f64::from(max)) as usize;
    let b = (
        clip((lo.x - margin).floor(), camera.width),
        clip((lo.y - margin).floor(), camera.height),
        clip((hi.x + margin).ceil(), camera.width),
        clip((hi.y + margin).ceil(), camera.height),
    );
    (b.0 < b.2 && b.1 < b.3).then_some(b)
}

/// Separable Gaussian blur of a box grown by the kernel radius; outside it the
/// image is uniform, and a blur leaves a uniform image unchanged.
fn blur_region(
    buf: &mut [f32],
    w: usize,
    h: usize,
    sigma: f64,
    region: (usize, usize, usize, usize),
) {
    let radius = (3.0 * sigma).ceil() as usize;
    let kernel: Vec<f32> = {
        let k: Vec<f64> = (0..=2 * radius)
            .map(|i| {
                let d = i as f64 - radius as f64;
                (-d * d / (2.0 * sigma * sigma)).exp()
            })
            .collect();
        let sum: f64 = k.iter().sum();
        k.iter().map(|v| (v / sum) as f32).collect()
    };
    let x0 = region.0.saturating_sub(radius);
    let y0 = region.1.saturating_sub(radius);
    let x1 = (region.2 + radius).min(w);
    let y1 = (region.3 + radius).min(h);
    let sample = |buf: &[f32], x: isize, y: isize| {
        let x = x.clamp(0, w as isize - 1) as usize;
        let y = y.clamp(0, h as isize - 1) as usize;
        buf[y * w + x]
    };
    let mut tmp = buf.to_vec();
    for y in y0..y1 {
        for x in x0..x1 {
            tmp[y * w + x] = kernel
                .iter()
                .enumerate()
                .map(|(i, k)| {
                    k * sample(buf, x as isize + i as isize - radius as isize, y as isize)
                })
                .sum();
        }
    }
    for y in y0..y1 {
        for x in x0..x1 {
            buf[y * w + x] = kernel
                .iter()
                .enumerate()
                .map(|(i, k)| {
                    k * sample(&tmp, x as isize, y as isize + i as isize - radius as isize)
                })
                .sum();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::camera::{CamerasConfig, nominal_pair};
    use super::*;
    use nalgebra::Point3;
    use rand::SeedableRng;

    #[test]
    fn a_white_triangle_appears_with_the_right_area() {
        let aim = Point3::new(380.0, 0.0, 140.0);
        let cam = nominal_pair(&CamerasConfig::default(), aim)[0].clone();
        let plate = Plate::vertical(Point3::new(380.0, 0.0, 150.0), 50.0, -50.0, 0.0, 3.0, 230.0);
        let config = RenderConfig {
            noise_sigma: 0.0,
            ..RenderConfig::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let img = render(&cam, &[plate], 25.0, &config, &mut rng);
        // Area in pixels from the coverage sum vs. the projected triangle's area.
        let coverage: f64 = img
            .pixels()
            .map(|p| (f64::from(p.0[0]) - 25.0) / 205.0)
            .sum();
        let [a, b, c] = project_all(&cam, &plate).expect("visible");
        let area = 0.5 * (b - a).perp(&(c - a)).abs();
        assert!(
            (coverage - area).abs() / area < 0.01,
            "coverage {coverage} vs area {area}"
        );
        // The tip is white-ish, far corners of the image are background.
        assert_eq!(img.get_pixel(0, 0).0[0], 25);
    }
}
