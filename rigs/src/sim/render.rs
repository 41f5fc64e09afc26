//! Renders plates into 8-bit grey images the way a CCD camera would: exact
//! area coverage at the edges (anti-aliasing), a Gaussian blur for the lens,
//! additive Gaussian sensor noise, rounding to whole grey levels.

use super::camera::Camera;
use super::scene::Plate;
use image::GrayImage;
use nalgebra::{Point2, Point3, Vector2, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// How images are degraded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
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
    finish(buf, dirty, camera, config, rng)
}

/// Blur the region that differs from the background, add sensor noise, round.
fn finish<R: Rng>(
    mut buf: Vec<f32>,
    dirty: Option<(usize, usize, usize, usize)>,
    camera: &Camera,
    config: &RenderConfig,
    rng: &mut R,
) -> GrayImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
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

/// A flat convex polygon of a [`Solid`], with its grey level.
#[derive(Debug, Clone, PartialEq)]
pub struct Face {
    /// The corners, mm, counter-clockwise seen from outside the solid.
    pub corners: Vec<Point3<f64>>,
    /// Grey level it renders with.
    pub grey: f64,
}

impl Face {
    /// The outward normal (not normalised), by Newell's method.
    fn normal(&self) -> Vector3<f64> {
        let k = self.corners.len();
        let mut n = Vector3::zeros();
        for i in 0..k {
            let (a, b) = (self.corners[i], self.corners[(i + 1) % k]);
            n.x += (a.y - b.y) * (a.z + b.z);
            n.y += (a.z - b.z) * (a.x + b.x);
            n.z += (a.x - b.x) * (a.y + b.y);
        }
        n
    }
}

/// An opaque convex polyhedron, as its faces.
#[derive(Debug, Clone, PartialEq)]
pub struct Solid {
    /// The faces; together they bound a convex solid.
    pub faces: Vec<Face>,
}

impl Solid {
    fn vertices(&self) -> impl Iterator<Item = &Point3<f64>> {
        self.faces.iter().flat_map(|f| f.corners.iter())
    }

    fn centroid(&self) -> Point3<f64> {
        let (sum, n) = self
            .vertices()
            .fold((Vector3::zeros(), 0usize), |(s, n), p| {
                (s + p.coords, n + 1)
            });
        Point3::from(sum / n.max(1) as f64)
    }

    /// Directions of its edges, without repeats (parallel edges count once).
    fn edge_directions(&self) -> Vec<Vector3<f64>> {
        let mut out: Vec<Vector3<f64>> = Vec::new();
        for f in &self.faces {
            let k = f.corners.len();
            for i in 0..k {
                let d = f.corners[(i + 1) % k] - f.corners[i];
                let len = d.norm();
                if len < 1e-9 {
                    continue;
                }
                let d = d / len;
                if out.iter().all(|e| e.cross(&d).norm() > 1e-9) {
                    out.push(d);
                }
            }
        }
        out
    }
}

/// A front face projected into the ideal pixel plane: inward edge normals and offsets.
struct ProjectedFace {
    edges: Vec<(Vector2<f64>, f64)>,
    grey: f64,
}

impl ProjectedFace {
    /// Signed distance (pixels, positive inside) of `q` to the nearest edge.
    fn inside_distance(&self, q: &Point2<f64>) -> f64 {
        self.edges
            .iter()
            .map(|(n, c)| n.dot(&q.coords) - c)
            .fold(f64::INFINITY, f64::min)
    }

    /// The area of `poly` (a convex polygon) inside this face: `poly` clipped
    /// by each edge's half-plane (Sutherland-Hodgman), `scratch` reused.
    fn clipped_area(
        &self,
        poly: &[Point2<f64>],
        a: &mut Vec<Point2<f64>>,
        b: &mut Vec<Point2<f64>>,
    ) -> f64 {
        a.clear();
        a.extend_from_slice(poly);
        for (n, c) in &self.edges {
            b.clear();
            let k = a.len();
            for i in 0..k {
                let (p, q) = (a[i], a[(i + 1) % k]);
                let (dp, dq) = (n.dot(&p.coords) - c, n.dot(&q.coords) - c);
                if dp >= 0.0 {
                    b.push(p);
                }
                if (dp >= 0.0) != (dq >= 0.0) {
                    b.push(p + (q - p) * (dp / (dp - dq)));
                }
            }
            std::mem::swap(a, b);
            if a.len() < 3 {
                return 0.0;
            }
        }
        polygon_area(a)
    }
}

/// Area of a simple polygon (shoelace), unsigned.
fn polygon_area(p: &[Point2<f64>]) -> f64 {
    let k = p.len();
    ((0..k)
        .map(|i| p[i].coords.perp(&p[(i + 1) % k].coords))
        .sum::<f64>()
        / 2.0)
        .abs()
}

/// The faces of `solid` that face `camera`, projected; `None` if any corner
/// lies behind the camera.
fn front_faces(camera: &Camera, solid: &Solid) -> Option<Vec<ProjectedFace>> {
    let mut out = Vec::new();
    for face in &solid.faces {
        let Some(first) = face.corners.first() else {
            continue;
        };
        if face.normal().dot(&(camera.centre - first)) <= 0.0 {
            continue;
        }
        let pts = face
            .corners
            .iter()
            .map(|c| camera.project_ideal(c))
            .collect::<Option<Vec<_>>>()?;
        let k = pts.len();
        let area: f64 = (0..k)
            .map(|i| pts[i].coords.perp(&pts[(i + 1) % k].coords))
            .sum();
        if area.abs() < 1e-9 {
            continue;
        }
        let orientation = area.signum();
        let edges = (0..k)
            .filter_map(|i| {
                let (s, e) = (pts[i], pts[(i + 1) % k]);
                let edge = e - s;
                let len = edge.norm();
                (len > 1e-12).then(|| {
                    let n = Vector2::new(-edge.y, edge.x) * (orientation / len);
                    (n, n.dot(&s.coords))
                })
            })
            .collect();
        out.push(ProjectedFace {
            edges,
            grey: face.grey,
        });
    }
    Some(out)
}

/// Pixel box (x0, y0, x1, y1), exclusive ends, holding the solid's distorted
/// image plus `margin` pixels, clipped; `None` if off-image or behind the camera.
fn solid_bounds(
    camera: &Camera,
    solid: &Solid,
    margin: f64,
) -> Option<(usize, usize, usize, usize)> {
    let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    for face in &solid.faces {
        let k = face.corners.len();
        for i in 0..k {
            let (s, e) = (face.corners[i], face.corners[(i + 1) % k]);
            // Distortion bends edges: bound sampled edge points.
            for t in 0..8 {
                let q = camera.project(&(s + (e - s) * (f64::from(t) / 8.0)))?;
                lo = Point2::new(lo.x.min(q.x), lo.y.min(q.y));
                hi = Point2::new(hi.x.max(q.x), hi.y.max(q.y));
            }
        }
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

/// Whether `a` is nearer the eye than `b`, from a plane separating them (the
/// separating-axis test over both solids' face normals and their edges'
/// cross products); `None` if they interpenetrate by more than 1 mm.
fn nearer(a: &Solid, b: &Solid, eye: &Point3<f64>) -> Option<bool> {
    let mut axes: Vec<Vector3<f64>> = a.faces.iter().chain(&b.faces).map(Face::normal).collect();
    let (ea, eb) = (a.edge_directions(), b.edge_directions());
    for x in &ea {
        for y in &eb {
            axes.push(x.cross(y));
        }
    }
    let range = |s: &Solid, n: &Vector3<f64>| {
        s.vertices()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                let d = p.coords.dot(n);
                (lo.min(d), hi.max(d))
            })
    };
    // (gap, plane offset, axis, a on the low side)
    let mut best: Option<(f64, f64, Vector3<f64>, bool)> = None;
    for n in axes {
        let len = n.norm();
        if len < 1e-9 {
            continue;
        }
        let n = n / len;
        let (a0, a1) = range(a, &n);
        let (b0, b1) = range(b, &n);
        for (gap, mid, a_low) in [
            (b0 - a1, (a1 + b0) / 2.0, true),
            (a0 - b1, (b1 + a0) / 2.0, false),
        ] {
            if best.is_none_or(|(g, ..)| gap > g) {
                best = Some((gap, mid, n, a_low));
            }
        }
    }
    let (gap, mid, n, a_low) = best?;
    if gap < -1.0 {
        return None;
    }
    let eye_low = eye.coords.dot(&n) < mid;
    Some(eye_low == a_low)
}

/// The order to paint `solids` in, far to near: a solid is painted after every
/// solid it may hide (by separating planes, for solids whose images may
/// overlap); ties and cycles go farthest centroid first.
fn paint_order(camera: &Camera, solids: &[Solid]) -> Vec<usize> {
    let n = solids.len();
    let eye = camera.centre;
    let dist: Vec<f64> = solids.iter().map(|s| (s.centroid() - eye).norm()).collect();
    let boxes: Vec<Option<(Point2<f64>, Point2<f64>)>> = solids
        .iter()
        .map(|s| {
            s.vertices().try_fold(
                (
                    Point2::new(f64::INFINITY, f64::INFINITY),
                    Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
                ),
                |(lo, hi), p| {
                    let q = camera.project(p)?;
                    Some((
                        Point2::new(lo.x.min(q.x), lo.y.min(q.y)),
                        Point2::new(hi.x.max(q.x), hi.y.max(q.y)),
                    ))
                },
            )
        })
        .collect();
    let mut later: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut waiting = vec![0usize; n];
    for i in 0..n {
        for j in i + 1..n {
            let (Some((lo_i, hi_i)), Some((lo_j, hi_j))) = (boxes[i], boxes[j]) else {
                continue;
            };
            let margin = 4.0;
            if lo_i.x > hi_j.x + margin
                || lo_j.x > hi_i.x + margin
                || lo_i.y > hi_j.y + margin
                || lo_j.y > hi_i.y + margin
            {
                continue;
            }
            let i_nearer = nearer(&solids[i], &solids[j], &eye).unwrap_or(dist[i] < dist[j]);
            let (first, second) = if i_nearer { (j, i) } else { (i, j) };
            later[first].push(second);
            waiting[second] += 1;
        }
    }
    let mut done = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        let pick = |only_ready: bool| {
            (0..n)
                .filter(|&k| !done[k] && (!only_ready || waiting[k] == 0))
                .max_by(|&a, &b| dist[a].total_cmp(&dist[b]).then(b.cmp(&a)))
        };
        let Some(k) = pick(true).or_else(|| pick(false)) else {
            break;
        };
        done[k] = true;
        order.push(k);
        for &m in &later[k] {
            waiting[m] = waiting[m].saturating_sub(1);
        }
    }
    order
}

/// Render opaque convex `solids` as seen by `camera` on a uniform
/// `background`, nearer solids hiding farther ones (painter's algorithm:
/// back faces culled, solids painted far to near). Each pixel takes a solid's
/// exact area coverage `c` as `old * (1 - c) + grey * c`: at edges the pixel
/// square (its corners undistorted) is clipped by each front face, so the
/// coverage is exact (no supersampling; `config.supersample` is not used) and
/// a solid's inner edges, where its faces' areas add up to the whole pixel,
/// leave no seams. Then blur and noise as in [`render`].
pub fn render_solids<R: Rng>(
    camera: &Camera,
    solids: &[Solid],
    background: f64,
    config: &RenderConfig,
    rng: &mut R,
) -> GrayImage {
    let w = camera.width as usize;
    let mut buf = vec![background as f32; w * camera.height as usize];
    let mut dirty: Option<(usize, usize, usize, usize)> = None;
    let (mut scratch_a, mut scratch_b) = (Vec::with_capacity(16), Vec::with_capacity(16));
    let mut touching: Vec<usize> = Vec::with_capacity(8);
    for i in paint_order(camera, solids) {
        let solid = &solids[i];
        let Some(faces) = front_faces(camera, solid) else {
            continue;
        };
        if faces.is_empty() {
            continue;
        }
        let Some((x0, y0, x1, y1)) = solid_bounds(camera, solid, 2.0) else {
            continue;
        };
        dirty = Some(match dirty {
            None => (x0, y0, x1, y1),
            Some((a, b, c, d)) => (a.min(x0), b.min(y0), c.max(x1), d.max(y1)),
        });
        for y in y0..y1 {
            for x in x0..x1 {
                let (fx, fy) = (x as f64, y as f64);
                let centre = camera.undistort(&Point2::new(fx + 0.5, fy + 0.5));
                let mut full = None;
                touching.clear();
                for (k, f) in faces.iter().enumerate() {
                    let d = f.inside_distance(&centre);
                    if d > 1.0 {
                        full = Some(f.grey);
                        break;
                    }
                    if d >= -1.0 {
                        touching.push(k);
                    }
                }
                let (coverage, grey) = match full {
                    Some(g) => (1.0, g),
                    None if touching.is_empty() => continue,
                    None => {
                        let square = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
                            .map(|(dx, dy)| camera.undistort(&Point2::new(fx + dx, fy + dy)));
                        let whole = polygon_area(&square);
                        let (mut area, mut sum) = (0.0, 0.0);
                        for &k in &touching {
                            let a = faces[k].clipped_area(&square, &mut scratch_a, &mut scratch_b);
                            area += a;
                            sum += a * faces[k].grey;
                        }
                        if area <= 0.0 || whole <= 0.0 {
                            continue;
                        }
                        ((area / whole).min(1.0), sum / area)
                    }
                };
                let px = &mut buf[y * w + x];
                *px = (f64::from(*px) * (1.0 - coverage) + grey * coverage) as f32;
            }
        }
    }
    finish(buf, dirty, camera, config, rng)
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
