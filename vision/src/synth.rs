//! Test-only synthetic images: exact-area (supersampled near edges)
//! triangles, separable Gaussian blur, deterministic Gaussian noise.

use image::{GrayImage, Luma};
use nalgebra::{Point2, Rotation2, Vector2};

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
    // Separable Gaussian blur with clamped borders.
    let r = (3.5 * blur_sigma).ceil() as isize;
    let k: Vec<f64> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * blur_sigma * blur_sigma)).exp())
        .collect();
    let ks: f64 = k.iter().sum();
    let blur = |src: &[f64], horizontal: bool| -> Vec<f64> {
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
    let cov = blur(&blur(&cov, true), false);
    GrayImage::from_fn(size.0, size.1, |x, y| {
        let v = bg + (fg - bg) * cov[y as usize * w + x as usize] + noise_sigma * rng.gauss();
        Luma([v.round().clamp(0.0, 255.0) as u8])
    })
}
