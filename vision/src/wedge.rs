//! The tip of a narrow or blurred triangle by fitting a model of its image:
//! a wedge (two half-planes meeting at the apex) of grey `f` over `b`,
//! blurred by a Gaussian of `sigma` (Rohr's corner model). Fitted by robust
//! Levenberg-Marquardt to the grey values of the pixels near the apex.
//!
//! Why: the line fit of [`crate::tip`] reads each side from profiles that
//! must stay clear of the other side; on a sliver, or under blur that is
//! wide against the triangle, the clean profiles start far from the apex,
//! the other side's blur still shifts them outwards by tenths of a pixel,
//! and the intersection multiplies that by `1 / sin(apex / 2)`: tips several
//! pixels beyond the true one, or no tip at all. The model has both edges
//! and their overlap in it, so every pixel near the apex is evidence.
//!
//! The blurred wedge at a point is a bivariate normal probability: with
//! `n1, n2` the sides' outward normals and `u` the point less the apex, the
//! grey is `b + (f - b) P(n1.Z <= -n1.u / sigma, n2.Z <= -n2.u / sigma)`
//! for a standard normal `Z` in the plane, a bivariate normal CDF with
//! correlation `n1.n2`, computed with Owen's T function (crate `owens-t`).

use crate::edges::outward_normal;
use crate::polygon::distance_to_triangle;
use image::GrayImage;
use nalgebra::{Point2, SMatrix, SVector, Vector2};

type Params = SVector<f64, 7>;
type Normal = SMatrix<f64, 7, 7>;

/// A fitted wedge.
#[derive(Debug, Clone, PartialEq)]
pub struct WedgeFit {
    /// The apex.
    pub tip: Point2<f64>,
    /// Unit directions of the two sides from the apex, in the order of the
    /// base corners given to [`fit_wedge`].
    pub dirs: [Vector2<f64>; 2],
    /// Fitted blur (Gaussian sigma, px).
    pub blur_px: f64,
    /// Fitted background and foreground grey levels.
    pub levels: (f64, f64),
    /// Standard deviation of the tip's x and y (px), from the fit's
    /// covariance scaled by its residual.
    pub sigma_px: [f64; 2],
    /// Robust RMS residual over the pixels (grey levels).
    pub rms_grey: f64,
    /// Pixels fitted.
    pub pixels: usize,
    /// Levenberg-Marquardt iterations taken.
    pub iterations: usize,
}

/// What the fit starts from and may use.
#[derive(Debug, Clone, Copy)]
pub struct WedgeStart {
    /// Approximate apex (within a few pixels).
    pub apex: Point2<f64>,
    /// Approximate base corners (they set the sides' directions and where
    /// the third edge is).
    pub base: [Point2<f64>; 2],
    /// Blur estimate (Gaussian sigma, px).
    pub blur: f64,
    /// Image noise (grey-level standard deviation).
    pub noise: f64,
}

/// Another triangle near the apex (the target under a hand coming down onto
/// it), of the same grey: where their blurred images overlap, its share of
/// each pixel's grey is in the model, so the pixels between the two tips
/// count as evidence instead of being cut out. Its coverage near its own
/// apex is its blurred wedge (sides to its base corners, its blur) times
/// the blurred half-plane inside its base; pixels within the window's reach
/// of its base edge, where that product is off at the base corners, are
/// left out.
#[derive(Debug, Clone, Copy)]
pub struct Neighbour {
    /// Its apex and base corners.
    pub corners: [Point2<f64>; 3],
    /// Its blur (Gaussian sigma, px).
    pub blur: f64,
}

impl Neighbour {
    /// The neighbour's blurred coverage at pixel centre `c`, 0 to 1, or
    /// `None` where the model of it is not trusted (near its base edge,
    /// within `reach`).
    fn coverage(&self, c: Point2<f64>, reach: f64) -> Option<f64> {
        let [a, b0, b1] = self.corners;
        if crate::polygon::distance_to_segment(c, b0, b1) < reach {
            return None;
        }
        let mut phi = [b0, b1].map(|b| (b - a).y.atan2((b - a).x));
        if (phi[1] - phi[0]).sin() < 0.0 {
            phi.swap(0, 1);
        }
        let x =
            Params::from_column_slice(&[a.x, a.y, phi[0], phi[1], self.blur.max(0.3), 0.0, 1.0]);
        let base = (b1 - b0).normalize();
        let mut inward = Vector2::new(-base.y, base.x);
        if inward.dot(&(a - b0)) < 0.0 {
            inward = -inward;
        }
        let inside_base = inward.dot(&(c - b0)) / self.blur.max(0.3);
        Some(Wedge::new(&x).at(c).0 * cdf(inside_base))
    }
}

/// The window reaches this many blur sigmas (plus [`WINDOW_BASE_PX`])
/// beyond the edges: the blurred edge is flat there.
const WINDOW_BLURS: f64 = 3.0;
/// See [`WINDOW_BLURS`].
const WINDOW_BASE_PX: f64 = 1.5;
/// Along the axis, the window reaches this many times the distance at which
/// the wedge is as wide as the two edges' blurred bands: beyond it the sides
/// are separate edges and add little about the apex.
const WINDOW_INTERACTION: f64 = 2.0;
/// Fewest pixels a fit is attempted with.
const MIN_PIXELS: usize = 40;
/// Huber's threshold in noise standard deviations: pixels of clutter or of
/// a neighbour in the window count less.
const HUBER_NOISES: f64 = 2.0;
/// The wedge must stand out from its background by this many noise sigmas.
const MIN_CONTRAST_NOISES: f64 = 3.0;
/// Levenberg-Marquardt iterations at most.
const MAX_ITERATIONS: usize = 40;
/// Converged when the apex moves less than this (px).
const APEX_STEP_PX: f64 = 1e-3;

/// Beyond this many blur sigmas inside one side, the wedge is that side's
/// half-plane alone: the other side's edge profile, to within `Phi(-8)`,
/// about 1e-15. Most pixels along the sides take this cheaper path.
const ONE_EDGE_SIGMAS: f64 = 8.0;

/// What every pixel's model value shares at one parameter vector
/// `[ax, ay, phi1, phi2, sigma, b, f]`. Requires `sin(phi2 - phi1) > 0`
/// (the second side anticlockwise of the first in these coordinates).
struct Wedge {
    apex: Vector2<f64>,
    d: [Vector2<f64>; 2],
    /// Outward normals: `d[0]` turned by -90 degrees, `d[1]` by +90.
    n: [Vector2<f64>; 2],
    rho: f64,
    q: f64,
    sin21: f64,
    sigma: f64,
    b: f64,
    f: f64,
}

impl Wedge {
    fn new(x: &Params) -> Self {
        let d = [
            Vector2::new(x[2].cos(), x[2].sin()),
            Vector2::new(x[3].cos(), x[3].sin()),
        ];
        let rho = (-d[0].dot(&d[1])).clamp(-0.999_999, 0.999_999);
        Wedge {
            apex: Vector2::new(x[0], x[1]),
            n: [Vector2::new(d[0].y, -d[0].x), Vector2::new(-d[1].y, d[1].x)],
            d,
            rho,
            q: (1.0 - rho * rho).sqrt(),
            sin21: (x[3] - x[2]).sin(),
            sigma: x[4],
            b: x[5],
            f: x[6],
        }
    }

    /// The model's grey at pixel centre `c` and its derivatives with
    /// respect to the parameters.
    fn at(&self, c: Point2<f64>) -> (f64, Params) {
        let (s, rho, q) = (self.sigma, self.rho, self.q);
        let u = c.coords - self.apex;
        let h = [-self.n[0].dot(&u) / s, -self.n[1].dot(&u) / s];
        // W and its derivatives with respect to h1, h2 and rho.
        let (w, w_h, w_rho) = if h[1] > ONE_EDGE_SIGMAS {
            (cdf(h[0]), [pdf(h[0]), 0.0], 0.0)
        } else if h[0] > ONE_EDGE_SIGMAS {
            (cdf(h[1]), [0.0, pdf(h[1])], 0.0)
        } else if h[0] < -ONE_EDGE_SIGMAS || h[1] < -ONE_EDGE_SIGMAS {
            (0.0, [0.0, 0.0], 0.0)
        } else {
            (
                owens_t::biv_norm(-h[0], -h[1], rho),
                [
                    pdf(h[0]) * cdf((h[1] - rho * h[0]) / q),
                    pdf(h[1]) * cdf((h[0] - rho * h[1]) / q),
                ],
                (-(h[0] * h[0] - 2.0 * rho * h[0] * h[1] + h[1] * h[1]) / (2.0 * q * q)).exp()
                    / (std::f64::consts::TAU * q),
            )
        };
        let dh1 = [
            self.n[0].x / s,
            self.n[0].y / s,
            -self.d[0].dot(&u) / s,
            0.0,
            -h[0] / s,
        ];
        let dh2 = [
            self.n[1].x / s,
            self.n[1].y / s,
            0.0,
            self.d[1].dot(&u) / s,
            -h[1] / s,
        ];
        let drho = [0.0, 0.0, -self.sin21, self.sin21, 0.0];
        let contrast = self.f - self.b;
        let mut g = Params::zeros();
        for k in 0..5 {
            g[k] = contrast * (w_h[0] * dh1[k] + w_h[1] * dh2[k] + w_rho * drho[k]);
        }
        g[5] = 1.0 - w;
        g[6] = w;
        (self.b + contrast * w, g)
    }
}

#[cfg(test)]
fn model(x: &Params, c: Point2<f64>) -> (f64, Params) {
    Wedge::new(x).at(c)
}

/// Standard normal density.
fn pdf(t: f64) -> f64 {
    (-0.5 * t * t).exp() / (std::f64::consts::TAU).sqrt()
}

/// Standard normal CDF.
fn cdf(t: f64) -> f64 {
    0.5 * libm::erfc(-t * std::f64::consts::FRAC_1_SQRT_2)
}

/// The pixels (centre, grey) the fit uses: within the blurred band of
/// either side or just inside it, near enough the apex to say something
/// about it, clear of the base edge and of `avoid`.
/// How far beyond the edges a wedge's window reaches at blur `blur`, px:
/// another triangle nearer the apex than this is in the window.
pub fn reach_px(blur: f64) -> f64 {
    WINDOW_BLURS * blur + WINDOW_BASE_PX
}

impl Neighbour {
    /// The triangle `[apex, base0, base1]` as its own wedge fit `w` (made
    /// with these base corners) has it: the fitted apex and side
    /// directions, the sides as long as before, the fitted blur.
    pub fn from_fit(w: &WedgeFit, corners: &[Point2<f64>; 3]) -> Self {
        let [a, b0, b1] = *corners;
        Self {
            corners: [
                w.tip,
                w.tip + w.dirs[0] * (b0 - a).norm(),
                w.tip + w.dirs[1] * (b1 - a).norm(),
            ],
            blur: w.blur_px,
        }
    }
}

/// A pixel of the window: its centre, its grey, and the neighbour's
/// modelled coverage of it (0 without one).
type Pixel = (Point2<f64>, f64, f64);

fn window(image: &GrayImage, start: &WedgeStart, neighbour: Option<&Neighbour>) -> Vec<Pixel> {
    let a = start.apex;
    let r = reach_px(start.blur);
    let dirs = start.base.map(|b| (b - a).normalize());
    // Outward normals of the two sides (the other side leads inside).
    let normals = [0, 1].map(|k| outward_normal(dirs[k], dirs[1 - k]));
    let base_dir = (start.base[1] - start.base[0]).normalize();
    let mut base_normal = Vector2::new(-base_dir.y, base_dir.x);
    if base_normal.dot(&(a - start.base[0])) < 0.0 {
        base_normal = -base_normal;
    }
    let height = base_normal.dot(&(a - start.base[0]));
    let half_sin = ((1.0 - dirs[0].dot(&dirs[1])) / 2.0).sqrt().max(0.05);
    let reach = WINDOW_INTERACTION * r / half_sin;
    // Keep pixels whose distance from the base line is at least this.
    let base_floor = r.max(height - reach);
    let (w, h) = (image.width() as f64, image.height() as f64);
    let corners = [a, start.base[0], start.base[1]];
    let lo = |i: usize| corners.iter().map(|p| p[i]).fold(f64::INFINITY, f64::min) - r;
    let hi = |i: usize| {
        corners
            .iter()
            .map(|p| p[i])
            .fold(f64::NEG_INFINITY, f64::max)
            + r
    };
    let (x0, x1) = (lo(0).max(0.0) as u32, hi(0).min(w - 1.0).max(0.0) as u32);
    let (y0, y1) = (lo(1).max(0.0) as u32, hi(1).min(h - 1.0).max(0.0) as u32);
    let mut out = Vec::new();
    for j in y0..=y1 {
        for i in x0..=x1 {
            let c = Point2::new(f64::from(i) + 0.5, f64::from(j) + 0.5);
            let u = c - a;
            let outside = normals[0].dot(&u).max(normals[1].dot(&u));
            if !(-1.5 * r..=r).contains(&outside) {
                continue;
            }
            if base_normal.dot(&(c - start.base[0])) < base_floor {
                continue;
            }
            let covered = match neighbour {
                Some(nb) if distance_to_triangle(c, &nb.corners) < r => match nb.coverage(c, r) {
                    Some(p) => p,
                    None => continue,
                },
                _ => 0.0,
            };
            out.push((c, f64::from(image.get_pixel(i, j)[0]), covered));
        }
    }
    out
}

/// The robust cost at one parameter vector, with the Gauss-Newton normal
/// equations (Huber weights, iteratively reweighted) built there.
struct Evaluation {
    cost: f64,
    normal: Normal,
    grad: Params,
}

impl Evaluation {
    fn new(pixels: &[Pixel], x: &Params, huber: f64) -> Self {
        let mut e = Evaluation {
            cost: 0.0,
            normal: Normal::zeros(),
            grad: Params::zeros(),
        };
        let wedge = Wedge::new(x);
        for &(c, v, covered) in pixels {
            let (m, mut g) = wedge.at(c);
            let m = m + (x[6] - x[5]) * covered;
            g[5] -= covered;
            g[6] += covered;
            let r = v - m;
            let (w, cost) = if r.abs() <= huber {
                (1.0, 0.5 * r * r)
            } else {
                (huber / r.abs(), huber * r.abs() - 0.5 * huber * huber)
            };
            e.cost += cost;
            e.normal.ger(w, &g, &g, 1.0);
            e.grad += g * (w * r);
        }
        e
    }
}

/// Fits the blurred wedge at `start` to `image`, with the other triangle
/// (if any) in the model where its blur reaches the window ([`Neighbour`]).
/// Errors say why no plausible fit was found.
pub fn fit_wedge(
    image: &GrayImage,
    start: &WedgeStart,
    neighbour: Option<&Neighbour>,
) -> Result<WedgeFit, String> {
    let sides = start.base.map(|b| (b - start.apex).norm());
    if !(sides.iter().all(|&l| l >= 1.0 && l.is_finite()) && start.blur.is_finite()) {
        return Err(format!(
            "degenerate start: sides of {:.2} and {:.2} px, blur {}",
            sides[0], sides[1], start.blur
        ));
    }
    let pixels = window(image, start, neighbour);
    if pixels.len() < MIN_PIXELS {
        return Err(format!(
            "only {} pixels near the apex to fit (need {MIN_PIXELS})",
            pixels.len()
        ));
    }
    let a = start.apex;
    let mut phi = start.base.map(|b| {
        let d = b - a;
        d.y.atan2(d.x)
    });
    // The model wants the second side anticlockwise of the first.
    let swapped = (phi[1] - phi[0]).sin() < 0.0;
    if swapped {
        phi.swap(0, 1);
    }
    let mut x =
        Params::from_column_slice(&[a.x, a.y, phi[0], phi[1], start.blur.max(0.3), 0.0, 1.0]);
    // Levels: linear least squares with the geometry fixed (b, f enter linearly).
    {
        let (mut s00, mut s01, mut s11, mut r0, mut r1) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let wedge = Wedge::new(&x);
        for &(c, v, covered) in &pixels {
            let (_, g) = wedge.at(c);
            let (p, q) = (g[5] - covered, g[6] + covered);
            s00 += p * p;
            s01 += p * q;
            s11 += q * q;
            r0 += p * v;
            r1 += q * v;
        }
        let det = s00 * s11 - s01 * s01;
        if det.abs() < 1e-9 {
            return Err("the window does not show both the triangle and its background".into());
        }
        x[5] = (s11 * r0 - s01 * r1) / det;
        x[6] = (s00 * r1 - s01 * r0) / det;
    }
    let min_contrast = MIN_CONTRAST_NOISES * start.noise.max(0.5);
    if x[6] - x[5] < min_contrast {
        return Err(format!(
            "no wedge to fit: foreground {:.1} over background {:.1} (need {min_contrast:.1} more)",
            x[6], x[5]
        ));
    }
    let k = HUBER_NOISES * start.noise.max(0.5);
    let mut at = Evaluation::new(&pixels, &x, k);
    let mut lambda = 1e-4;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < MAX_ITERATIONS && !converged {
        iterations += 1;
        // One Levenberg-Marquardt step: raise the damping until the robust
        // cost falls; the evaluation at the accepted point carries its own
        // normal equations into the next step.
        let mut stepped = false;
        for _ in 0..8 {
            let mut damped = at.normal;
            for i in 0..7 {
                damped[(i, i)] *= 1.0 + lambda;
            }
            let Some(delta) = damped.cholesky().map(|ch| ch.solve(&at.grad)) else {
                lambda *= 10.0;
                continue;
            };
            let trial = x + delta;
            let valid = trial[4] > 0.2 && (trial[3] - trial[2]).sin() > 0.02 && trial[6] > trial[5];
            if !valid {
                lambda *= 4.0;
                continue;
            }
            let next = Evaluation::new(&pixels, &trial, k);
            // Nielsen's damping update from the ratio of the actual to the
            // predicted fall in cost: a Gauss-Newton step that overshoots
            // along a valley (the apex sliding along a side as that side
            // turns) raises the damping instead of zigzagging down it.
            let diagonal: f64 = (0..7)
                .map(|i| lambda * at.normal[(i, i)] * delta[i] * delta[i])
                .sum();
            let predicted = 0.5 * (delta.dot(&at.grad) + diagonal);
            let ratio = (at.cost - next.cost) / predicted.max(f64::MIN_POSITIVE);
            if next.cost < at.cost {
                converged = delta[0].hypot(delta[1]) < APEX_STEP_PX;
                x = trial;
                at = next;
                lambda = (lambda * (1.0 / 3.0f64).max(1.0 - (2.0 * ratio - 1.0).powi(3))).max(1e-9);
                stepped = true;
                break;
            }
            lambda *= 4.0;
        }
        // No step lowers the cost: at the minimum, to the damping's resolution.
        converged |= !stepped;
    }
    if !converged {
        return Err(format!(
            "the wedge fit did not converge in {MAX_ITERATIONS} iterations"
        ));
    }
    let (cost, normal) = (at.cost, at.normal);
    let n = pixels.len() as f64;
    // Robust residual scale: Huber's cost as the equivalent Gaussian RMS.
    let rms_grey = (2.0 * cost / (n - 7.0).max(1.0)).sqrt();
    let cov = normal
        .try_inverse()
        .ok_or_else(|| "the wedge fit is degenerate (its normal matrix is singular)".to_string())?;
    let s2 = rms_grey * rms_grey;
    let sigma_px = [
        (cov[(0, 0)] * s2).max(0.0).sqrt(),
        (cov[(1, 1)] * s2).max(0.0).sqrt(),
    ];
    let mut dirs = [x[2], x[3]].map(|p| Vector2::new(p.cos(), p.sin()));
    if swapped {
        dirs.swap(0, 1);
    }
    Ok(WedgeFit {
        tip: Point2::new(x[0], x[1]),
        dirs,
        blur_px: x[4],
        levels: (x[5], x[6]),
        sigma_px,
        rms_grey,
        pixels: pixels.len(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_degenerate_start_is_an_error_not_a_panic() {
        let image = GrayImage::new(64, 64);
        let start = WedgeStart {
            apex: Point2::new(30.0, 30.0),
            base: [Point2::new(30.0, 30.0), Point2::new(40.0, 50.0)],
            blur: 1.0,
            noise: 2.0,
        };
        let err = fit_wedge(&image, &start, None).expect_err("degenerate");
        assert!(err.contains("degenerate start"), "{err}");
        // A blank image: nothing to fit.
        let start = WedgeStart {
            base: [Point2::new(20.0, 50.0), Point2::new(40.0, 50.0)],
            ..start
        };
        let err = fit_wedge(&image, &start, None).expect_err("blank");
        assert!(err.contains("no wedge to fit"), "{err}");
    }

    #[test]
    fn model_derivatives_match_finite_differences() {
        let x = Params::from_column_slice(&[100.3, 50.7, 1.2, 1.6, 1.4, 30.0, 180.0]);
        for c in [
            Point2::new(100.0, 52.0),
            Point2::new(103.5, 58.0),
            Point2::new(98.0, 49.0),
            Point2::new(101.0, 70.0),
            // Along one side, far from the other: the one-edge path.
            Point2::new(122.0, 106.0),
            Point2::new(100.0, 110.0),
        ] {
            let (_, g) = model(&x, c);
            for k in 0..7 {
                let h = 1e-6 * x[k].abs().max(1.0);
                let (mut xp, mut xm) = (x, x);
                xp[k] += h;
                xm[k] -= h;
                let fd = (model(&xp, c).0 - model(&xm, c).0) / (2.0 * h);
                assert!(
                    (fd - g[k]).abs() <= 1e-5 * (1.0 + fd.abs()),
                    "parameter {k} at {c:?}: analytic {} vs numeric {fd}",
                    g[k]
                );
            }
        }
    }
}
