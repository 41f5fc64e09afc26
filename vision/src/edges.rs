//! Sub-pixel edges: intensity profiles across a side, their mid-level
//! crossings, total-least-squares lines and line intersections.
//!
//! imageproc has no sub-pixel edge locator, so this is our own code. An edge
//! of a flat, anti-aliased, blurred silhouette has an intensity profile that
//! is point-symmetric about the true edge, so the place where the
//! (bilinearly interpolated) profile crosses the level half-way between the
//! local foreground and background is an unbiased estimate of the edge.

use image::GrayImage;
use nalgebra::{Point2, Vector2};

/// Bilinear interpolation of a grey image in continuous coordinates
/// (pixel `(i, j)` has its centre at `(i + 0.5, j + 0.5)`).
pub struct Sampler<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
}

impl<'a> Sampler<'a> {
    /// Wraps `image`.
    pub fn new(image: &'a GrayImage) -> Self {
        Self {
            data: image.as_raw(),
            width: image.width() as usize,
            height: image.height() as usize,
        }
    }

    /// Interpolated grey value at `p`, or `None` outside the square spanned
    /// by the pixel centres.
    #[inline]
    pub fn at(&self, p: Point2<f64>) -> Option<f64> {
        let (x, y) = (p.x - 0.5, p.y - 0.5);
        let (xmax, ymax) = (self.width as f64 - 1.0, self.height as f64 - 1.0);
        if !(x >= 0.0 && y >= 0.0 && x <= xmax && y <= ymax) || self.width < 2 || self.height < 2 {
            return None;
        }
        // x, y >= 0 here, so truncation is floor (and avoids a libm call).
        let i = (x as usize).min(self.width - 2);
        let j = (y as usize).min(self.height - 2);
        let (fx, fy) = (x - i as f64, y - j as f64);
        let k = j * self.width + i;
        let top = self.data.get(k..k + 2)?;
        let bottom = self.data.get(k + self.width..k + self.width + 2)?;
        let g = |v: u8| GREY[usize::from(v)];
        let (g00, g10, g01, g11) = (g(top[0]), g(top[1]), g(bottom[0]), g(bottom[1]));
        let t = g00 + fx * (g10 - g00);
        let b = g01 + fx * (g11 - g01);
        Some(t + fy * (b - t))
    }

    /// The values at `start + k step` for `k` in `0..out.len()`, as [`at`](Self::at)
    /// gives them; `false` (and `out` unspecified) when one lies outside.
    /// One check for the whole profile (the image's square is convex, so a
    /// segment with both ends inside is inside), then plain reads: a third
    /// of the time of one checked call per sample.
    pub fn profile(&self, start: Point2<f64>, step: Vector2<f64>, out: &mut [f64]) -> bool {
        let Some(last) = out.len().checked_sub(1) else {
            return true;
        };
        let end = start + step * last as f64;
        let (xmax, ymax) = (self.width as f64 - 1.0, self.height as f64 - 1.0);
        let inside = |p: Point2<f64>| {
            let (x, y) = (p.x - 0.5, p.y - 0.5);
            x >= 0.0 && y >= 0.0 && x <= xmax && y <= ymax
        };
        if self.width < 2 || self.height < 2 || !inside(start) || !inside(end) {
            return false;
        }
        // Positions in 32.32 fixed point, stepped by adding: the cell and
        // the fractions by shifts and masks, where floats need saturating
        // conversions both ways (a third of the samples' time).
        let fix = |v: f64| (v * FIXED_ONE) as i64;
        let (mut x, mut y) = (fix(start.x - 0.5), fix(start.y - 0.5));
        let (dx, dy) = (fix(step.x), fix(step.y));
        let w = self.width;
        let (wmax, hmax) = ((w - 2) as i64, (self.height - 2) as i64);
        for v in out.iter_mut() {
            // Rounding of the step can take the last point a hair outside.
            let (xc, yc) = (x.max(0), y.max(0));
            let (i, j) = ((xc >> 32).min(wmax), (yc >> 32).min(hmax));
            let fx = (xc - (i << 32)) as f64 / FIXED_ONE;
            let fy = (yc - (j << 32)) as f64 / FIXED_ONE;
            let k = j as usize * w + i as usize;
            *v = self.lerp_cell(k, fx, fy);
            x += dx;
            y += dy;
        }
        true
    }

    /// The bilinear value at fractions `fx`, `fy` into the cell whose
    /// top-left pixel is at index `k`.
    #[inline(always)]
    fn lerp_cell(&self, k: usize, fx: f64, fy: f64) -> f64 {
        let w = self.width;
        // One bounds check for the four pixels, not one each.
        let cell = &self.data[k..k + w + 2];
        let g = |i: usize| GREY[usize::from(cell[i])];
        let (g00, g10, g01, g11) = (g(0), g(1), g(w), g(w + 1));
        let t = g00 + fx * (g10 - g00);
        let b = g01 + fx * (g11 - g01);
        t + fy * (b - t)
    }

    /// The bilinear value minus `level` along `origin + t n` (pixel-centre
    /// coordinates) as a quadratic `[c0, c1, c2]` in `u = t - ta`, exact
    /// for `t` in `[ta, tb]` when that stretch lies in one pixel cell (the
    /// cell of its middle). The cell is clamped into the image, so rounding at its border cannot read outside it.
    #[inline(always)]
    fn cell_quadratic(
        &self,
        origin: (f64, f64),
        n: Vector2<f64>,
        ta: f64,
        tb: f64,
        level: f64,
    ) -> [f64; 3] {
        let w = self.width;
        let (wmax, hmax) = ((w - 2) as i32, (self.height - 2) as i32);
        let tm = 0.5 * (ta + tb);
        let (xm, ym) = (
            (origin.0 + n.x * tm).max(0.0),
            (origin.1 + n.y * tm).max(0.0),
        );
        let (i, j) = ((xm as i32).min(wmax), (ym as i32).min(hmax));
        let k = j as usize * w + i as usize;
        let cell = &self.data[k..k + w + 2];
        let g = |i: usize| GREY[usize::from(cell[i])];
        let (g00, g10, g01, g11) = (g(0), g(1), g(w), g(w + 1));
        let (a, b, c) = (g10 - g00, g01 - g00, g11 - g10 - g01 + g00);
        // The fractions into the cell at ta, and their rates along the line.
        let fx = origin.0 + n.x * ta - f64::from(i);
        let fy = origin.1 + n.y * ta - f64::from(j);
        [
            g00 + a * fx + b * fy + c * fx * fy - level,
            a * n.x + b * n.y + c * (fx * n.y + fy * n.x),
            c * n.x * n.y,
        ]
    }
}

/// One pixel in the 32.32 fixed point of [`Sampler::profile`].
const FIXED_ONE: f64 = 4_294_967_296.0;

/// Grey levels as floats: a load, where converting each byte is a chain of
/// dependent conversions that made a profile's samples several times slower.
static GREY: [f64; 256] = {
    let mut t = [0.0; 256];
    let mut i = 0;
    while i < 256 {
        t[i] = i as f64;
        i += 1;
    }
    t
};

/// How to search an edge across a side.
#[derive(Debug, Clone, Copy)]
pub struct EdgeSearch {
    /// Half length of the profile (px).
    pub half_width: f64,
    /// Smallest accepted local foreground-background difference (grey levels).
    pub min_contrast: f64,
    /// Step between the profile's samples (px), at most 1: a crossing is
    /// solved exactly between the two that bracket it, so a coarser step
    /// only sees less of what else the profile crosses.
    pub step_px: f64,
}

impl EdgeSearch {
    /// A search `half_width` either side of the expected edge for at least
    /// `min_contrast`, sampled every [`PROFILE_STEP_PX`].
    pub fn new(half_width: f64, min_contrast: f64) -> Self {
        Self {
            half_width,
            min_contrast,
            step_px: PROFILE_STEP_PX,
        }
    }
}

/// The usual step of a search profile (px): a second edge half a pixel or
/// more from the first shows as a second crossing.
pub const PROFILE_STEP_PX: f64 = 0.5;
/// Coarse samples averaged at each end for the local levels.
const END_SAMPLES: usize = 3;

/// Finds the edge along the line `p + t n`, `t` in `[-half_width, half_width]`,
/// with `n` a unit vector pointing from the bright inside to the dark outside.
///
/// Returns the sub-pixel edge point, or `None` when the profile leaves the
/// image, has too little contrast, or crosses the mid level more than once
/// (another edge inside the window).
pub fn edge_crossing(
    s: &Sampler<'_>,
    p: Point2<f64>,
    n: Vector2<f64>,
    search: &EdgeSearch,
) -> Option<Point2<f64>> {
    // Most profiles are short: a buffer of their size, not the longest's
    // (zeroing it was a tenth of a tracked frame).
    let step = search.step_px.clamp(0.01, 1.0);
    // Rounded by adding a half: both are positive (`f64::round` is a library call).
    let steps = (2.0 * search.half_width / step + 0.5) as usize;
    if steps < 32 {
        crossing_in::<32>(s, p, n, search, step, steps)
    } else {
        crossing_in::<128>(s, p, n, search, step, steps)
    }
}

/// [`edge_crossing`] with its profile of `steps + 1` samples in a buffer
/// of `N`.
fn crossing_in<const N: usize>(
    s: &Sampler<'_>,
    p: Point2<f64>,
    n: Vector2<f64>,
    search: &EdgeSearch,
    step: f64,
    steps: usize,
) -> Option<Point2<f64>> {
    if steps < 2 * END_SAMPLES || steps + 1 > N {
        return None;
    }
    let t_of = |k: usize| -search.half_width + k as f64 * step;
    let mut prof = [0.0f64; N];
    let prof = &mut prof[..=steps];
    if !s.profile(p + n * t_of(0), n * step, prof) {
        return None;
    }
    let prof = &prof[..];
    let inside = prof[..END_SAMPLES].iter().sum::<f64>() / END_SAMPLES as f64;
    let outside = prof[steps + 1 - END_SAMPLES..].iter().sum::<f64>() / END_SAMPLES as f64;
    if inside - outside < search.min_contrast {
        return None;
    }
    let mid = 0.5 * (inside + outside);
    let mut crossing = None;
    for k in 0..steps {
        if (prof[k] > mid) != (prof[k + 1] > mid) {
            if crossing.is_some() {
                return None;
            }
            crossing = Some(k);
        }
    }
    let k = crossing?;
    let (lo, hi) = (t_of(k), t_of(k + 1));
    let t = bilinear_crossing(s, p, n, mid, (lo, prof[k] - mid), (hi, prof[k + 1] - mid))?;
    Some(p + n * t)
}

/// `x.floor()` for the image coordinates here (|x| < 2^31), without the
/// library call that `f64::floor` is on x86-64's baseline (no SSE4.1): a
/// tenth of a tracked frame's time.
#[inline]
fn floor(x: f64) -> f64 {
    let t = f64::from(x as i32);
    if t > x { t - 1.0 } else { t }
}

/// Where the bilinear profile `s(p + t n)` crosses `mid` between the
/// bracket's ends `(t, value - mid)`, exactly (to rounding): inside one
/// pixel cell the bilinear interpolant along a line is a quadratic in `t`,
/// whose coefficients follow from the cell's four pixels, so the bracket is
/// cut where the line crosses a row or column of pixel centres (at most
/// once each, as the bracket is at most a pixel long), and the quadratic of
/// the first piece whose ends straddle the level is solved. One to three
/// cell reads, no samples to fit and no branchy bisection (which took 14
/// and dominated the tip fit's time).
fn bilinear_crossing(
    s: &Sampler<'_>,
    p: Point2<f64>,
    n: Vector2<f64>,
    mid: f64,
    lo: (f64, f64),
    hi: (f64, f64),
) -> Option<f64> {
    // Positions in pixel-centre coordinates: pixel (i, j) is at (i, j).
    let origin = (p.x - 0.5, p.y - 0.5);
    // Where the bracket crosses whole columns and rows.
    let mut cuts = [f64::NAN; 2];
    for (cut, (c, d)) in cuts.iter_mut().zip([(origin.0, n.x), (origin.1, n.y)]) {
        let (a, b) = (c + d * lo.0, c + d * hi.0);
        if floor(a) != floor(b) {
            *cut = (floor(a.max(b)) - c) / d;
        }
    }
    if cuts[0] > cuts[1] {
        cuts.swap(0, 1);
    }
    let ends = cuts
        .into_iter()
        .filter(|t| t.is_finite() && *t > lo.0 && *t < hi.0)
        .chain(std::iter::once(hi.0));
    // The first piece whose ends straddle zero, as the coarse test saw it.
    let (mut ta, mut start_above) = (lo.0, lo.1 > 0.0);
    for tb in ends {
        let q = s.cell_quadratic(origin, n, ta, tb, mid);
        let len = tb - ta;
        let end = q[0] + len * (q[1] + len * q[2]);
        if start_above != (end > 0.0) || tb == hi.0 {
            return Some(ta + quadratic_root(q, len));
        }
        (ta, start_above) = (tb, end > 0.0);
    }
    None
}

/// The root in `[0, len]` of `q[0] + q[1] u + q[2] u^2` (the one nearer the
/// middle if both are), clamped there; the chord's where rounding leaves none.
fn quadratic_root(q: [f64; 3], len: f64) -> f64 {
    let [c0, c1, c2] = q;
    let u = if c2.abs() * len <= 1e-12 * (c1.abs() + c0.abs()) {
        -c0 / c1
    } else {
        let disc = (c1 * c1 - 4.0 * c2 * c0).max(0.0).sqrt();
        // The numerically stable pair of roots.
        let h = -0.5 * (c1 + c1.signum() * disc);
        let (r0, r1) = (h / c2, c0 / h);
        let inside = |r: f64| (-1e-9 * len..=len * (1.0 + 1e-9)).contains(&r);
        let centre = 0.5 * len;
        if inside(r0) && !(inside(r1) && (r1 - centre).abs() < (r0 - centre).abs()) {
            r0
        } else {
            r1
        }
    };
    if u.is_finite() {
        u.clamp(0.0, len)
    } else {
        let end = c0 + len * (c1 + len * c2);
        (len * c0 / (c0 - end)).clamp(0.0, len)
    }
}

/// Standard deviation of a normal distribution per unit of its interquartile range.
const SIGMA_PER_IQR: f64 = 1.0 / 1.348_979_5;

/// The blur of the edge crossed by the line `p + t n` (`n` from bright to
/// dark), `t` in `[-inside, outside]`: the distance between the profile's
/// 75 % and 25 % levels (between its two end levels) over that of a
/// Gaussian edge, i.e. the edge's Gaussian sigma (camera blur, pixel area
/// and interpolation together). `None` if the profile leaves the image, has
/// less than `min_contrast` or is not a single edge.
pub fn edge_sigma(
    s: &Sampler<'_>,
    p: Point2<f64>,
    n: Vector2<f64>,
    inside: f64,
    outside: f64,
    min_contrast: f64,
) -> Option<f64> {
    const STEP: f64 = 0.25;
    let steps = ((inside + outside) / STEP).round() as usize;
    if !(8..=256).contains(&steps) {
        return None;
    }
    let mut prof = [0.0f64; 257];
    for (k, v) in prof.iter_mut().enumerate().take(steps + 1) {
        *v = s.at(p + n * (-inside + k as f64 * STEP))?;
    }
    let prof = &prof[..=steps];
    let ends = 4;
    let hi = prof[..ends].iter().sum::<f64>() / ends as f64;
    let lo = prof[steps + 1 - ends..].iter().sum::<f64>() / ends as f64;
    if hi - lo < min_contrast {
        return None;
    }
    // Where the profile last stays above a level, walking outwards.
    let cross = |frac: f64| -> Option<f64> {
        let level = lo + frac * (hi - lo);
        let k = prof.iter().rposition(|&v| v > level)?;
        let (a, b) = (prof[k], *prof.get(k + 1)?);
        Some(-inside + (k as f64 + (a - level) / (a - b)) * STEP)
    };
    let width = cross(0.25)? - cross(0.75)?;
    (width > 0.0).then_some(width * SIGMA_PER_IQR)
}

/// The unit normal of direction `d` (a unit vector along a side) that
/// points away from `inside` (any vector from the side into its polygon).
pub fn outward_normal(d: Vector2<f64>, inside: Vector2<f64>) -> Vector2<f64> {
    let n = Vector2::new(-d.y, d.x);
    if n.dot(&inside) > 0.0 { -n } else { n }
}

/// An infinite straight line through `point` with unit direction `dir`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line2 {
    /// A point on the line (the centroid of the fitted points).
    pub point: Point2<f64>,
    /// Unit direction.
    pub dir: Vector2<f64>,
}

impl Line2 {
    /// Unit normal (direction turned by +90 degrees).
    pub fn normal(&self) -> Vector2<f64> {
        Vector2::new(-self.dir.y, self.dir.x)
    }

    /// Signed distance of `p` from the line (positive on the [`normal`](Self::normal) side).
    pub fn signed_distance(&self, p: Point2<f64>) -> f64 {
        (p - self.point).dot(&self.normal())
    }

    /// Orthogonal projection of `p` onto the line.
    pub fn project(&self, p: Point2<f64>) -> Point2<f64> {
        self.point + self.dir * (p - self.point).dot(&self.dir)
    }

    /// Intersection with `other`; `None` when the lines are within
    /// `min_sin_angle` (sine of the angle between them) of parallel.
    pub fn intersect(&self, other: &Line2, min_sin_angle: f64) -> Option<Point2<f64>> {
        let (d1, d2) = (self.dir, other.dir);
        let det = d1.x * d2.y - d1.y * d2.x;
        if det.abs() < min_sin_angle {
            return None;
        }
        let w = other.point - self.point;
        let a = (w.x * d2.y - w.y * d2.x) / det;
        Some(self.point + d1 * a)
    }
}

/// Total-least-squares line through `points` (at least 2, not all equal).
pub fn fit_line(points: &[Point2<f64>]) -> Option<Line2> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let d = p.coords - c;
        sxx += d.x * d.x;
        sxy += d.x * d.y;
        syy += d.y * d.y;
    }
    if sxx + syy <= 0.0 {
        return None;
    }
    // Principal axis of the 2 x 2 scatter matrix.
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Some(Line2 {
        point: Point2::from(c),
        dir: Vector2::new(theta.cos(), theta.sin()),
    })
}

/// A line fitted robustly to edge points.
#[derive(Debug, Clone, PartialEq)]
pub struct LineFit {
    /// The fitted line.
    pub line: Line2,
    /// The points kept (inliers).
    pub inliers: Vec<Point2<f64>>,
    /// RMS distance of the inliers from the line (px).
    pub rms: f64,
}

/// Smallest outlier cut (px), so that very clean data keeps its points.
const MIN_OUTLIER_CUT_PX: f64 = 0.15;

/// TLS line with outlier rejection: points farther than `outlier_sigma`
/// robust standard deviations (1.4826 x median absolute residual; the cut is
/// at least 0.15 px) are dropped and the line refitted, twice.
pub fn fit_line_robust(points: &[Point2<f64>], outlier_sigma: f64) -> Option<LineFit> {
    let mut kept: Vec<Point2<f64>> = points.to_vec();
    let mut line = fit_line(&kept)?;
    for _ in 0..2 {
        let mut abs_r: Vec<f64> = kept
            .iter()
            .map(|p| line.signed_distance(*p).abs())
            .collect();
        let half = abs_r.len() / 2;
        let sigma = 1.4826 * *abs_r.select_nth_unstable_by(half, f64::total_cmp).1;
        let cut = (outlier_sigma * sigma).max(MIN_OUTLIER_CUT_PX);
        let next: Vec<Point2<f64>> = kept
            .iter()
            .copied()
            .filter(|p| line.signed_distance(*p).abs() <= cut)
            .collect();
        if next.len() == kept.len() || next.len() < 2 {
            break;
        }
        kept = next;
        line = fit_line(&kept)?;
    }
    let rms = (kept
        .iter()
        .map(|p| line.signed_distance(*p).powi(2))
        .sum::<f64>()
        / kept.len() as f64)
        .sqrt();
    Some(LineFit {
        line,
        inliers: kept,
        rms,
    })
}

/// Most points tried as line ends by [`fit_line_consensus`] (evenly spread).
const CONSENSUS_CANDIDATES: usize = 40;

/// The straight line through the largest subset of `points` (within
/// `inlier_px` of it), refitted by [`fit_line_robust`] on that subset.
///
/// Unlike a plain least-squares fit this finds the longer of two straight
/// parts meeting at a shallow bend (a box side that carries on into a
/// neighbouring side at a few degrees) and ignores a minority of stray
/// points (a fingertip pad touching the side). Every pair among up to 40
/// evenly spread points is tried as a line, so the result is deterministic;
/// ties go to the smaller sum of squared distances.
pub fn fit_line_consensus(
    points: &[Point2<f64>],
    inlier_px: f64,
    outlier_sigma: f64,
) -> Option<LineFit> {
    let n = points.len();
    if n < 2 {
        return None;
    }
    let step = n.div_ceil(CONSENSUS_CANDIDATES).max(1);
    let cand: Vec<Point2<f64>> = points.iter().step_by(step).copied().collect();
    let mut best: Option<(usize, f64, Line2)> = None;
    for i in 0..cand.len() {
        for j in i + 1..cand.len() {
            let d = cand[j] - cand[i];
            let len = d.norm();
            if len < 1e-9 {
                continue;
            }
            let line = Line2 {
                point: cand[i],
                dir: d / len,
            };
            let (mut count, mut ss) = (0usize, 0.0);
            for p in points {
                let r = line.signed_distance(*p);
                if r.abs() <= inlier_px {
                    count += 1;
                    ss += r * r;
                }
            }
            let better = match &best {
                None => true,
                Some((c, s, _)) => count > *c || (count == *c && ss < *s),
            };
            if better {
                best = Some((count, ss, line));
            }
        }
    }
    let (_, _, line) = best?;
    let inliers: Vec<Point2<f64>> = points
        .iter()
        .copied()
        .filter(|p| line.signed_distance(*p).abs() <= inlier_px)
        .collect();
    fit_line_robust(&inliers, outlier_sigma)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    #[test]
    fn bilinear_uses_pixel_centres() {
        let img = GrayImage::from_fn(4, 3, |x, y| Luma([(10 * x + 100 * y) as u8]));
        let s = Sampler::new(&img);
        assert_eq!(s.at(Point2::new(0.5, 0.5)), Some(0.0));
        assert_eq!(s.at(Point2::new(2.5, 1.5)), Some(120.0));
        let v = s.at(Point2::new(1.25, 2.0)).expect("inside");
        assert!((v - (7.5 + 150.0)).abs() < 1e-12, "{v}");
        assert_eq!(s.at(Point2::new(0.4, 1.0)), None);
        assert_eq!(s.at(Point2::new(3.6, 1.0)), None);
    }

    #[test]
    fn a_crossing_is_where_the_bilinear_image_meets_the_level_inside_its_bracket() {
        // A rough image, brackets of half a pixel to a pixel in every
        // direction, crossing cell borders or not: the solved point's
        // bilinear value is the level, to rounding.
        let img = GrayImage::from_fn(24, 24, |x, y| Luma([((x * 73 + y * 151) % 241) as u8]));
        let s = Sampler::new(&img);
        let mut solved = 0;
        for k in 0..2000u32 {
            let f = |m: u32| f64::from((k * m) % 1000) / 1000.0;
            let p = Point2::new(6.0 + 12.0 * f(7919), 6.0 + 12.0 * f(104_729));
            let angle = std::f64::consts::TAU * f(31);
            let n = Vector2::new(angle.cos(), angle.sin());
            let (lo, hi) = (-0.5 * f(613), -0.5 * f(613) + 0.5 + 0.5 * f(887));
            let (a, b) = (s.at(p + n * lo).expect("in"), s.at(p + n * hi).expect("in"));
            if (a - b).abs() < 1.0 {
                continue;
            }
            let mid = a + (b - a) * (0.1 + 0.8 * f(401));
            let t = bilinear_crossing(&s, p, n, mid, (lo, a - mid), (hi, b - mid)).expect("a root");
            assert!((lo..=hi).contains(&t), "{t} outside [{lo}, {hi}]");
            let v = s.at(p + n * t).expect("in");
            assert!(
                (v - mid).abs() < 1e-7,
                "value {v} at the crossing of level {mid}"
            );
            solved += 1;
        }
        assert!(solved > 1500, "{solved}");
    }

    #[test]
    fn a_profile_reads_what_single_samples_read_or_nothing_outside() {
        let img = GrayImage::from_fn(40, 30, |x, y| Luma([((x * 37 + y * 91) % 251) as u8]));
        let s = Sampler::new(&img);
        let (start, step) = (Point2::new(3.3, 27.9), Vector2::new(0.45, -0.21));
        let mut out = [0.0; 60];
        assert!(s.profile(start, step, &mut out));
        // The profile steps in fixed point, 2^-32 px: within a millionth of
        // a grey level of the float position's sample.
        for (k, v) in out.iter().enumerate() {
            let one = s.at(start + step * k as f64).expect("inside");
            assert!((v - one).abs() < 1e-6, "sample {k}: {v} vs {one}");
        }
        // Running out of the image on either end.
        assert!(!s.profile(start, step, &mut [0.0; 90]));
        assert!(!s.profile(Point2::new(0.2, 5.0), step, &mut out));
    }

    #[test]
    fn crossing_of_a_vertical_ramp_edge() {
        // Columns < 10 bright, > 10 dark, one half-covered column at x = 10:
        // the true edge is at u = 10.5.
        let img = GrayImage::from_fn(20, 10, |x, _| {
            Luma([match x {
                0..=9 => 220,
                10 => 120,
                _ => 20,
            }])
        });
        let s = Sampler::new(&img);
        let search = EdgeSearch::new(4.0, 50.0);
        let e = edge_crossing(&s, Point2::new(9.0, 5.0), Vector2::new(1.0, 0.0), &search)
            .expect("edge");
        assert!((e.x - 10.5).abs() < 1e-4, "{e}");
        assert!((e.y - 5.0).abs() < 1e-12);
        // Searching with the normal reversed (dark to bright) finds no falling edge
        // with positive contrast.
        assert!(
            edge_crossing(&s, Point2::new(9.0, 5.0), Vector2::new(-1.0, 0.0), &search).is_none()
        );
    }

    #[test]
    fn two_edges_in_window_are_rejected() {
        // A thin bright bar inside a dark field, then bright again: two crossings.
        let img = GrayImage::from_fn(30, 5, |x, _| {
            Luma([if x < 10 || x == 13 { 220 } else { 20 }])
        });
        let s = Sampler::new(&img);
        let search = EdgeSearch::new(4.0, 50.0);
        assert!(
            edge_crossing(&s, Point2::new(10.0, 2.5), Vector2::new(1.0, 0.0), &search).is_none()
        );
    }

    #[test]
    fn tls_line_and_intersection() {
        let pts: Vec<Point2<f64>> = (0..20)
            .map(|i| {
                let t = f64::from(i);
                Point2::new(3.0 + t, 1.0 + 2.0 * t)
            })
            .collect();
        let l = fit_line(&pts).expect("line");
        assert!(l.signed_distance(Point2::new(3.0, 1.0)).abs() < 1e-9);
        assert!((l.dir.y / l.dir.x - 2.0).abs() < 1e-9);
        let h = Line2 {
            point: Point2::new(0.0, 11.0),
            dir: Vector2::new(1.0, 0.0),
        };
        let x = l.intersect(&h, 0.01).expect("crossing");
        assert!((x - Point2::new(8.0, 11.0)).norm() < 1e-9, "{x}");
        assert!(h.intersect(&h, 0.01).is_none());
    }

    #[test]
    fn robust_fit_drops_outliers() {
        let mut pts: Vec<Point2<f64>> = (0..30)
            .map(|i| {
                let t = f64::from(i);
                let wiggle = 0.05 * f64::from(i % 3) - 0.05;
                Point2::new(t, 5.0 + wiggle)
            })
            .collect();
        pts.push(Point2::new(10.0, 9.0));
        pts.push(Point2::new(12.0, 1.0));
        let f = fit_line_robust(&pts, 3.0).expect("fit");
        assert_eq!(f.inliers.len(), 30);
        assert!((f.line.signed_distance(Point2::new(0.0, 5.0))).abs() < 0.02);
        assert!(f.rms < 0.06);
    }
}
