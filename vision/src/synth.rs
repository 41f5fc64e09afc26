//! Test-only synthetic images: exact-area (supersampled near edges)
//! triangles, separable Gaussian blur, deterministic Gaussian noise.

use image::{GrayImage, Luma};
use nalgebra::{Matrix3, Point2, Point3, Rotation2, Vector2, Vector3};

/// A triangle's corners, apex first.
pub(crate) type Tri = [Point2<f64>; 3];

/// SplitMix64 pseudo-random numbers (deterministic per seed).
pub(crate) struct Rng(u64);

impl Rng {
    pub(crate) fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x2545_F491_4F6C_DD1D))
    }
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[lo, hi)`.
    pub(crate) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    /// Standard normal (Box-Muller).
    pub(crate) fn gauss(&mut self) -> f64 {
        let u1 = self.uniform(f64::MIN_POSITIVE, 1.0);
        let u2 = self.uniform(0.0, 1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Triangle with apex `tip`, base `height` px away (above when `apex_down`),
/// `width` wide, base centre shifted sideways by `skew * width` and its ends
/// raised/lowered by `slope` px (perspective), the whole rotated by `tilt_deg`
/// about the apex.
pub(crate) fn triangle(
    tip: Point2<f64>,
    width: f64,
    height: f64,
    tilt_deg: f64,
    skew: f64,
    slope: f64,
    apex_down: bool,
) -> Tri {
    let hb = if apex_down { -height } else { height };
    let rot = Rotation2::new(tilt_deg.to_radians());
    let corner = |x: f64, y: f64| tip + rot * Vector2::new(x, y);
    [
        tip,
        corner(-width / 2.0 + skew * width, hb - slope),
        corner(width / 2.0 + skew * width, hb + slope),
    ]
}

/// Signed tilt (degrees) of `t`'s apex axis (apex minus base midpoint) from
/// the image vertical in its pointing direction; the convention of
/// [`crate::orientation`]: rotating by `a` adds `a`.
pub(crate) fn axis_tilt_deg(t: &Tri) -> f64 {
    let axis = t[0] - Point2::from((t[1].coords + t[2].coords) * 0.5);
    let reference = if axis.y >= 0.0 {
        Vector2::new(0.0, 1.0)
    } else {
        Vector2::new(0.0, -1.0)
    };
    reference
        .perp(&axis)
        .atan2(reference.dot(&axis))
        .to_degrees()
}

/// `t` rotated by `deg` about `centre`.
pub(crate) fn rotate_about(t: &Tri, centre: Point2<f64>, deg: f64) -> Tri {
    let rot = Rotation2::new(deg.to_radians());
    t.map(|p| centre + rot * (p - centre))
}

/// `t` rotated about its apex so that its apex axis is tilted `deg`.
pub(crate) fn with_axis_tilt(t: &Tri, deg: f64) -> Tri {
    rotate_about(t, t[0], deg - axis_tilt_deg(t))
}

/// Inward unit normals and offsets of a triangle's edges: `n . p + c >= 0` inside.
fn half_planes(t: &Tri) -> [(Vector2<f64>, f64); 3] {
    let orient = (t[1] - t[0]).perp(&(t[2] - t[0])).signum();
    std::array::from_fn(|k| {
        let (a, b) = (t[k], t[(k + 1) % 3]);
        let d = (b - a).normalize();
        let n = Vector2::new(-d.y, d.x) * orient;
        (n, -n.dot(&a.coords))
    })
}

/// Renders `tris` (union, grey `fg`) over `bg`, plus square `specks`
/// `(x, y, side)`, blurs with `blur_sigma`, adds noise with `noise_sigma`.
pub(crate) fn render(
    size: (u32, u32),
    tris: &[Tri],
    specks: &[(u32, u32, u32)],
    (bg, fg): (f64, f64),
    blur_sigma: f64,
    noise_sigma: f64,
    rng: &mut Rng,
) -> GrayImage {
    let (w, h) = (size.0 as usize, size.1 as usize);
    let mut cov = vec![0.0f64; w * h];
    let planes: Vec<_> = tris.iter().map(half_planes).collect();
    const S: usize = 16; // supersampling per axis near edges
    for y in 0..h {
        for x in 0..w {
            let c = Vector2::new(x as f64 + 0.5, y as f64 + 0.5);
            let dist = |hp: &[(Vector2<f64>, f64); 3]| {
                hp.iter()
                    .map(|(n, o)| n.dot(&c) + o)
                    .fold(f64::INFINITY, f64::min)
            };
            let d: Vec<f64> = planes.iter().map(dist).collect();
            cov[y * w + x] = if d.iter().any(|&v| v >= 0.71) {
                1.0
            } else if d.iter().all(|&v| v <= -0.71) {
                0.0
            } else {
                let mut n = 0;
                for sy in 0..S {
                    for sx in 0..S {
                        let p = Vector2::new(
                            x as f64 + (sx as f64 + 0.5) / S as f64,
                            y as f64 + (sy as f64 + 0.5) / S as f64,
                        );
                        if planes
                            .iter()
                            .any(|hp| hp.iter().all(|(nn, o)| nn.dot(&p) + o >= 0.0))
                        {
                            n += 1;
                        }
                    }
                }
                n as f64 / (S * S) as f64
            };
        }
    }
    for &(sx, sy, side) in specks {
        for y in sy as usize..(sy + side) as usize {
            for x in sx as usize..(sx + side) as usize {
                cov[y * w + x] = 1.0;
            }
        }
    }
    let cov = blur(&cov, w, h, blur_sigma);
    GrayImage::from_fn(size.0, size.1, |x, y| {
        let v = bg + (fg - bg) * cov[y as usize * w + x as usize] + noise_sigma * rng.gauss();
        Luma([v.round().clamp(0.0, 255.0) as u8])
    })
}

/// Separable Gaussian blur of a `w` x `h` buffer with clamped borders.
fn blur(src: &[f64], w: usize, h: usize, sigma: f64) -> Vec<f64> {
    if sigma <= 0.0 {
        return src.to_vec();
    }
    let r = (3.5 * sigma).ceil() as isize;
    let k: Vec<f64> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let ks: f64 = k.iter().sum();
    let pass = |src: &[f64], horizontal: bool| -> Vec<f64> {
        let mut out = vec![0.0; w * h];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut acc = 0.0;
                for (i, kv) in k.iter().enumerate() {
                    let o = i as isize - r;
                    let (xx, yy) = if horizontal { (x + o, y) } else { (x, y + o) };
                    let (xx, yy) = (xx.clamp(0, w as isize - 1), yy.clamp(0, h as isize - 1));
                    acc += kv * src[yy as usize * w + xx as usize];
                }
                out[y as usize * w + x as usize] = acc / ks;
            }
        }
        out
    };
    pass(&pass(src, true), false)
}

/// A convex polygon (corners in order, either orientation) of one grey level.
#[derive(Debug, Clone)]
pub(crate) struct Face {
    /// Corners in image coordinates.
    pub(crate) corners: Vec<Point2<f64>>,
    /// Grey level.
    pub(crate) grey: f64,
}

impl Face {
    /// Smallest signed distance of `q` to the edges (positive inside).
    fn inside_distance(&self, q: Vector2<f64>) -> f64 {
        let c = &self.corners;
        let n = c.len();
        let mut area2 = 0.0;
        for k in 0..n {
            let (a, b) = (c[k], c[(k + 1) % n]);
            area2 += a.x * b.y - b.x * a.y;
        }
        let orient = area2.signum();
        let mut best = f64::INFINITY;
        for k in 0..n {
            let (a, b) = (c[k], c[(k + 1) % n]);
            let e = b - a;
            let len = e.norm();
            if len < 1e-12 {
                continue;
            }
            let d = orient * (e.x * (q.y - a.y) - e.y * (q.x - a.x)) / len;
            best = best.min(d);
        }
        best
    }
}

/// Renders convex `faces` in painter's order (later faces cover earlier
/// ones) over grey `bg`, with exact-area coverage (supersampled near edges),
/// a Gaussian blur and Gaussian noise.
pub(crate) fn render_faces(
    size: (u32, u32),
    faces: &[Face],
    bg: f64,
    blur_sigma: f64,
    noise_sigma: f64,
    rng: &mut Rng,
) -> GrayImage {
    render_faces_on(size, faces, &|_, _| bg, blur_sigma, noise_sigma, rng)
}

/// [`render_faces`] over a background whose grey at `(x, y)` is `bg(x, y)`.
pub(crate) fn render_faces_on(
    size: (u32, u32),
    faces: &[Face],
    bg: &dyn Fn(f64, f64) -> f64,
    blur_sigma: f64,
    noise_sigma: f64,
    rng: &mut Rng,
) -> GrayImage {
    let (w, h) = (size.0 as usize, size.1 as usize);
    let mut val: Vec<f64> = (0..w * h)
        .map(|i| bg((i % w) as f64 + 0.5, (i / w) as f64 + 0.5))
        .collect();
    const S: usize = 8;
    // Bounding boxes, to skip far faces quickly.
    let boxes: Vec<(f64, f64, f64, f64)> = faces
        .iter()
        .map(|f| {
            let xs = f.corners.iter().map(|p| p.x);
            let ys = f.corners.iter().map(|p| p.y);
            (
                xs.clone().fold(f64::INFINITY, f64::min) - 1.0,
                ys.clone().fold(f64::INFINITY, f64::min) - 1.0,
                xs.fold(f64::NEG_INFINITY, f64::max) + 1.0,
                ys.fold(f64::NEG_INFINITY, f64::max) + 1.0,
            )
        })
        .collect();
    let (mut x_lo, mut y_lo, mut x_hi, mut y_hi) = (f64::INFINITY, f64::INFINITY, 0.0f64, 0.0f64);
    for b in &boxes {
        x_lo = x_lo.min(b.0);
        y_lo = y_lo.min(b.1);
        x_hi = x_hi.max(b.2);
        y_hi = y_hi.max(b.3);
    }
    let xr = (x_lo.max(0.0) as usize)..(x_hi.ceil().clamp(0.0, w as f64) as usize);
    let yr = (y_lo.max(0.0) as usize)..(y_hi.ceil().clamp(0.0, h as f64) as usize);
    for y in yr {
        for x in xr.clone() {
            let c = Vector2::new(x as f64 + 0.5, y as f64 + 0.5);
            let near: Vec<(usize, f64)> = faces
                .iter()
                .enumerate()
                .filter(|(k, _)| {
                    let b = boxes[*k];
                    c.x >= b.0 && c.x <= b.2 && c.y >= b.1 && c.y <= b.3
                })
                .map(|(k, f)| (k, f.inside_distance(c)))
                .filter(|&(_, d)| d > -0.71)
                .collect();
            let Some(&(top, d_top)) = near.last() else {
                continue;
            };
            if d_top >= 0.71 {
                val[y * w + x] = faces[top].grey;
                continue;
            }
            let mut acc = 0.0;
            for sy in 0..S {
                for sx in 0..S {
                    let p = Vector2::new(
                        x as f64 + (sx as f64 + 0.5) / S as f64,
                        y as f64 + (sy as f64 + 0.5) / S as f64,
                    );
                    let g = near
                        .iter()
                        .rev()
                        .find(|(k, _)| faces[*k].inside_distance(p) >= 0.0)
                        .map_or_else(|| bg(p.x, p.y), |(k, _)| faces[*k].grey);
                    acc += g;
                }
            }
            val[y * w + x] = acc / (S * S) as f64;
        }
    }
    let val = blur(&val, w, h, blur_sigma);
    GrayImage::from_fn(size.0, size.1, |x, y| {
        let v = val[y as usize * w + x as usize] + noise_sigma * rng.gauss();
        Luma([v.round().clamp(0.0, 255.0) as u8])
    })
}

/// A pinhole camera: `x` right, `y` down, `z` along the optical axis.
#[derive(Debug, Clone)]
pub(crate) struct Cam {
    eye: Point3<f64>,
    rot: Matrix3<f64>,
    f: f64,
    centre: (f64, f64),
}

impl Cam {
    /// A camera at `distance` from `target`, looking down by `elevation_deg`,
    /// from azimuth `azimuth_deg` (0: looking along +y), focal length `f` px,
    /// principal point `centre`, rolled by `roll_deg`.
    pub(crate) fn looking_at(
        target: Point3<f64>,
        distance: f64,
        elevation_deg: f64,
        azimuth_deg: f64,
        roll_deg: f64,
        f: f64,
        centre: (f64, f64),
    ) -> Self {
        let (el, az) = (elevation_deg.to_radians(), azimuth_deg.to_radians());
        let fwd = Vector3::new(az.sin() * el.cos(), az.cos() * el.cos(), -el.sin());
        let eye = target - fwd * distance;
        let right = fwd.cross(&Vector3::z()).normalize();
        let down = fwd.cross(&right);
        let (cr, sr) = (roll_deg.to_radians().cos(), roll_deg.to_radians().sin());
        let (x, y) = (right * cr + down * sr, down * cr - right * sr);
        let rot = Matrix3::from_rows(&[x.transpose(), y.transpose(), fwd.transpose()]);
        Cam {
            eye,
            rot,
            f,
            centre,
        }
    }

    /// Image of world point `p`.
    pub(crate) fn project(&self, p: &Point3<f64>) -> Point2<f64> {
        let q = self.rot * (p - self.eye);
        Point2::new(
            self.centre.0 + self.f * q.x / q.z,
            self.centre.1 + self.f * q.y / q.z,
        )
    }

    /// Position of the eye.
    pub(crate) fn eye(&self) -> Point3<f64> {
        self.eye
    }

    /// Distance of `p` from the eye.
    pub(crate) fn distance(&self, p: &Point3<f64>) -> f64 {
        (p - self.eye).norm()
    }
}

/// A box standing upright: base centre `base`, yaw `yaw_deg` about z,
/// `size` along its first horizontal axis, `depth` along the second,
/// `height` tall, grey levels of its faces.
#[derive(Debug, Clone)]
pub(crate) struct Cuboid {
    pub(crate) base: Point3<f64>,
    pub(crate) yaw_deg: f64,
    pub(crate) size: f64,
    pub(crate) depth: f64,
    pub(crate) height: f64,
    /// Grey of the top face.
    pub(crate) top_grey: f64,
    /// Greys of the side faces are `side_grey.0 + side_grey.1 * max(0, cos(a - light_deg))`
    /// for a face whose outward normal has azimuth `a`; `side_grey.1 = 0` makes all sides equal.
    pub(crate) side_grey: (f64, f64),
    /// Light azimuth (degrees) of the side shading.
    pub(crate) light_deg: f64,
}

impl Cuboid {
    /// A white cube of `size` on the table at `(x, y)`, shaded like the
    /// simulator's blocks: Lambert with ambient 0.7 and the light 35 degrees
    /// from straight above at azimuth 20 degrees, the top face 230 (sides
    /// 170 to 212).
    pub(crate) fn cube(x: f64, y: f64, size: f64, yaw_deg: f64) -> Self {
        let norm = 0.7 + 0.3 * 35f64.to_radians().cos();
        Cuboid {
            base: Point3::new(x, y, 0.0),
            yaw_deg,
            size,
            depth: size,
            height: size,
            top_grey: 230.0,
            side_grey: (
                230.0 * 0.7 / norm,
                230.0 * 0.3 * 35f64.to_radians().sin() / norm,
            ),
            light_deg: 20.0,
        }
    }

    /// The centre of the box.
    pub(crate) fn centre(&self) -> Point3<f64> {
        self.base + Vector3::new(0.0, 0.0, self.height / 2.0)
    }

    /// The horizontal unit axes of the box (yaw, yaw + 90 degrees).
    pub(crate) fn axes(&self) -> [Vector3<f64>; 2] {
        let a = self.yaw_deg.to_radians();
        [
            Vector3::new(a.cos(), a.sin(), 0.0),
            Vector3::new(-a.sin(), a.cos(), 0.0),
        ]
    }

    /// The visible faces of the box as seen by `cam`.
    pub(crate) fn faces(&self, cam: &Cam) -> Vec<Face> {
        let [ax, ay] = self.axes();
        let (hx, hy) = (self.size / 2.0, self.depth / 2.0);
        let corner = |sx: f64, sy: f64, z: f64| -> Point3<f64> {
            self.base + ax * (sx * hx) + ay * (sy * hy) + Vector3::new(0.0, 0.0, z)
        };
        let mut out = Vec::new();
        let top_c = self.base + Vector3::new(0.0, 0.0, self.height);
        if (cam.eye - top_c).z > 0.0 {
            let t = self.height;
            out.push(Face {
                corners: [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                    .iter()
                    .map(|&(sx, sy)| cam.project(&corner(sx, sy, t)))
                    .collect(),
                grey: self.top_grey,
            });
        }
        let sides = [
            (ax, [(1.0, -1.0), (1.0, 1.0)]),
            (-ax, [(-1.0, 1.0), (-1.0, -1.0)]),
            (ay, [(1.0, 1.0), (-1.0, 1.0)]),
            (-ay, [(-1.0, -1.0), (1.0, -1.0)]),
        ];
        for (n, [(s0x, s0y), (s1x, s1y)]) in sides {
            let reach = if n.dot(&ax).abs() > 0.5 { hx } else { hy };
            let mid = self.centre() + n * reach;
            if n.dot(&(cam.eye - mid)) <= 0.0 {
                continue;
            }
            let az = n.y.atan2(n.x).to_degrees();
            let grey = self.side_grey.0
                + self.side_grey.1 * (az - self.light_deg).to_radians().cos().max(0.0);
            out.push(Face {
                corners: vec![
                    cam.project(&corner(s0x, s0y, 0.0)),
                    cam.project(&corner(s1x, s1y, 0.0)),
                    cam.project(&corner(s1x, s1y, self.height)),
                    cam.project(&corner(s0x, s0y, self.height)),
                ],
                grey,
            });
        }
        out
    }
}

/// Faces of `boxes` (each a group drawn in its own order), groups drawn
/// farthest first by the distance of their first box's centre from the eye.
pub(crate) fn scene_faces(cam: &Cam, groups: &[Vec<Cuboid>]) -> Vec<Face> {
    let mut order: Vec<usize> = (0..groups.len()).collect();
    let dist = |g: &Vec<Cuboid>| g.first().map_or(0.0, |b| cam.distance(&b.centre()));
    order.sort_by(|&a, &b| dist(&groups[b]).total_cmp(&dist(&groups[a])));
    order
        .into_iter()
        .flat_map(|g| groups[g].iter().flat_map(|b| b.faces(cam)))
        .collect()
}

/// Smooth value noise about 0 with amplitude about `amplitude`: random
/// values on grids of spacing `scale`, `scale / 2` and `scale / 4` (weights
/// 1, 1/2, 1/4), interpolated with a smoothstep.
pub(crate) struct ValueNoise {
    grids: Vec<(f64, usize, Vec<f64>)>,
    amplitude: f64,
}

impl ValueNoise {
    pub(crate) fn new(size: (u32, u32), scale: f64, amplitude: f64, rng: &mut Rng) -> Self {
        let grids = [1.0, 0.5, 0.25]
            .iter()
            .map(|&f| {
                let step = scale * f;
                let nx = (f64::from(size.0) / step).ceil() as usize + 2;
                let ny = (f64::from(size.1) / step).ceil() as usize + 2;
                let values = (0..nx * ny).map(|_| rng.uniform(-1.0, 1.0) * f).collect();
                (step, nx, values)
            })
            .collect();
        Self { grids, amplitude }
    }

    pub(crate) fn at(&self, x: f64, y: f64) -> f64 {
        let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
        let mut sum = 0.0;
        for (step, nx, v) in &self.grids {
            let (gx, gy) = (x / step, y / step);
            let (ix, iy) = (gx.floor() as usize, gy.floor() as usize);
            let (tx, ty) = (smooth(gx.fract()), smooth(gy.fract()));
            let g = |i: usize, j: usize| v[j * nx + i];
            let top = g(ix, iy) * (1.0 - tx) + g(ix + 1, iy) * tx;
            let bottom = g(ix, iy + 1) * (1.0 - tx) + g(ix + 1, iy + 1) * tx;
            sum += top * (1.0 - ty) + bottom * ty;
        }
        self.amplitude * sum / 1.75
    }
}
