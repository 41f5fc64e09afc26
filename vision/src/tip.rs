//! The sub-pixel tip of one triangle: edge points along the two sides next
//! to the apex, a robust straight line through each, and their intersection.
//!
//! Edge points are only taken where the search profile is clean:
//! * away from the apex and the base corner, where blur rounds the corner
//!   and the profile would see the neighbouring side: a sample at distance
//!   `s` from a corner with interior angle `a` is `s sin a` from the other
//!   side, so samples start at `(half_width + clearance) / sin a`;
//! * away from the other triangle (merged hourglass, tips close together):
//!   samples closer to its current outline than `half_width + clearance`
//!   are skipped;
//! * profiles with a second mid-level crossing or too little contrast are
//!   dropped by [`edge_crossing`].

use crate::edges::{
    EdgeSearch, Line2, Sampler, edge_crossing, edge_sigma, fit_line_consensus, fit_line_robust,
    outward_normal,
};
use crate::polygon::distance_to_triangle;
use nalgebra::{Point2, Vector2};

/// Settings of the tip fit.
#[derive(Debug, Clone, Copy)]
pub struct TipSearch {
    /// Profile search across a side.
    pub edge: EdgeSearch,
    /// Spacing of samples along a side (px).
    pub spacing: f64,
    /// At most this many profiles along a side: where the stretch sampled
    /// holds more at `spacing`, they are spread evenly over it instead.
    pub max_profiles: usize,
    /// Clearance between a profile and other edges (px).
    pub clearance: f64,
    /// Smallest number of inlier edge points per side.
    pub min_points: usize,
    /// Smallest fraction of the profiles along a side that must give a
    /// clean edge point (and be inliers of its line).
    pub min_fraction: f64,
    /// Outlier cut in robust standard deviations.
    pub outlier_sigma: f64,
}

/// The line fitted to one side next to the apex.
#[derive(Debug, Clone, PartialEq)]
pub struct SideFit {
    /// The fitted line (through the centroid of its points).
    pub line: Line2,
    /// Edge points used (inliers).
    pub points: Vec<Point2<f64>>,
    /// RMS distance of the points from the line (px).
    pub rms: f64,
}

/// A fitted tip.
#[derive(Debug, Clone, PartialEq)]
pub struct TipFit {
    /// Intersection of the two side lines.
    pub tip: Point2<f64>,
    /// The two sides, in the order of the `base` corners given to [`fit_tip`].
    pub sides: [SideFit; 2],
}

impl TipFit {
    /// Number of edge points over both sides.
    pub fn edge_points(&self) -> usize {
        self.sides[0].points.len() + self.sides[1].points.len()
    }

    /// Standard deviation of the tip's x and y (px) that the edge points'
    /// scatter explains: each side line's offset and direction uncertainty
    /// (scatter `max(rms, scatter_floor)` over its points, extrapolated from
    /// their centroid to the tip), carried through the intersection.
    pub fn sigma_px(&self, scatter_floor: f64) -> [f64; 2] {
        // Variance of each line's offset at the tip, along its normal.
        let var = self.sides.each_ref().map(|side| {
            let n = side.points.len().max(1) as f64;
            let s2 = side.rms.max(scatter_floor).powi(2);
            let along: Vec<f64> = side
                .points
                .iter()
                .map(|p| (p - side.line.point).dot(&side.line.dir))
                .collect();
            let spread: f64 = along.iter().map(|t| t * t).sum();
            let reach = (self.tip - side.line.point).dot(&side.line.dir);
            s2 / n + s2 * reach * reach / spread.max(1e-9)
        });
        // tip = A^-1 c with A's rows the normals: cov = A^-1 diag(var) A^-T.
        let (n0, n1) = (self.sides[0].line.normal(), self.sides[1].line.normal());
        let det = n0.x * n1.y - n0.y * n1.x;
        if det.abs() < 1e-9 {
            return [f64::INFINITY; 2];
        }
        // Columns of A^-1.
        let c0 = Vector2::new(n1.y, -n1.x) / det;
        let c1 = Vector2::new(-n0.y, n0.x) / det;
        let cov_xx = c0.x * c0.x * var[0] + c1.x * c1.x * var[1];
        let cov_yy = c0.y * c0.y * var[0] + c1.y * c1.y * var[1];
        [cov_xx.sqrt(), cov_yy.sqrt()]
    }

    /// The fit with side `k` refitted to the straight line through the most
    /// of its points within `inlier_px` ([`fit_line_consensus`]), and the
    /// tip moved to the new intersection: a side that something touched
    /// along part of its length keeps the clean rest. `None` when fewer than
    /// `min_points` points stay or the lines are nearly parallel.
    pub fn with_side_refitted(
        &self,
        k: usize,
        inlier_px: f64,
        outlier_sigma: f64,
        min_points: usize,
    ) -> Option<TipFit> {
        let side = &self.sides[k];
        let fit = fit_line_consensus(&side.points, inlier_px, outlier_sigma)?;
        if fit.inliers.len() < min_points.max(3) {
            return None;
        }
        let mut sides = self.sides.clone();
        sides[k] = SideFit {
            line: fit.line,
            points: fit.inliers,
            rms: fit.rms,
        };
        let tip = sides[0]
            .line
            .intersect(&sides[1].line, MIN_SIN_INTERSECTION)?;
        Some(TipFit { tip, sides })
    }

    /// RMS line distance over all edge points (px).
    pub fn residual_px(&self) -> f64 {
        let n = self.edge_points().max(1) as f64;
        let ss: f64 = self
            .sides
            .iter()
            .map(|s| s.rms * s.rms * s.points.len() as f64)
            .sum();
        (ss / n).sqrt()
    }
}

/// Sine of the angle at `at` between the directions to `p` and `q`.
pub(crate) fn sin_angle(at: Point2<f64>, p: Point2<f64>, q: Point2<f64>) -> f64 {
    let (a, b) = (p - at, q - at);
    let n = a.norm() * b.norm();
    if n > 0.0 {
        (a.x * b.y - a.y * b.x).abs() / n
    } else {
        0.0
    }
}

/// Smallest sine used for corner margins (keeps margins finite for slivers).
const MIN_SIN: f64 = 0.2;
/// Lines closer to parallel than this (sine of the angle) have no usable intersection.
pub(crate) const MIN_SIN_INTERSECTION: f64 = 0.08;

fn fit_side(
    s: &Sampler<'_>,
    apex: Point2<f64>,
    end: Point2<f64>,
    other: Point2<f64>,
    avoid: Option<&[Point2<f64>; 3]>,
    cfg: &TipSearch,
) -> Result<SideFit, String> {
    let len = (end - apex).norm();
    if len < 1.0 {
        return Err("degenerate side".into());
    }
    let d: Vector2<f64> = (end - apex) / len;
    let n = outward_normal(d, other - apex);
    let need = cfg.edge.half_width + cfg.clearance;
    let s0 = need / sin_angle(apex, end, other).max(MIN_SIN);
    let s1 = len - need / sin_angle(end, apex, other).max(MIN_SIN);
    // Only a triangle near the side's sampled stretch can be too close to
    // one of its profiles: the others cost a distance per profile for nothing.
    let avoid = avoid.filter(|tri| {
        let (a, b) = (apex + d * s0, apex + d * s1.max(s0));
        let near = |lo: f64, hi: f64, v: [f64; 3]| {
            let (vmin, vmax) = (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]));
            vmin < hi + need && vmax > lo - need
        };
        near(a.x.min(b.x), a.x.max(b.x), tri.map(|p| p.x))
            && near(a.y.min(b.y), a.y.max(b.y), tri.map(|p| p.y))
    });
    let spacing = cfg
        .spacing
        .max((s1 - s0) / cfg.max_profiles.saturating_sub(1).max(1) as f64);
    let mut points = Vec::with_capacity(((s1 - s0) / spacing).max(0.0) as usize + 1);
    let mut tried = 0usize;
    let mut t = s0;
    // (Evenly spread profiles end at s1 but for rounding.)
    while t <= s1 + 1e-9 * len {
        let p = apex + d * t;
        t += spacing;
        if avoid.is_some_and(|tri| distance_to_triangle(p, tri) < need) {
            continue;
        }
        tried += 1;
        if let Some(e) = edge_crossing(s, p, n, &cfg.edge) {
            points.push(e);
        }
    }
    let need_points = cfg
        .min_points
        .max((cfg.min_fraction * tried as f64).ceil() as usize);
    if points.len() < need_points {
        return Err(format!(
            "only {} clean edge points of {tried} profiles on a {len:.0} px side (need {need_points})",
            points.len(),
        ));
    }
    let fit = fit_line_robust(&points, cfg.outlier_sigma)
        .ok_or_else(|| "edge points do not define a line".to_string())?;
    if fit.inliers.len() < need_points {
        return Err(format!(
            "only {} of {} edge points are on a line",
            fit.inliers.len(),
            points.len()
        ));
    }
    Ok(SideFit {
        line: fit.line,
        points: fit.inliers,
        rms: fit.rms,
    })
}

/// Fits the tip of the triangle `apex, base[0], base[1]` (approximate
/// corners, within about 2 px) in the image behind `s`, keeping the search
/// profiles clear of the triangle `avoid` (the other triangle, if any).
pub fn fit_tip(
    s: &Sampler<'_>,
    apex: Point2<f64>,
    base: [Point2<f64>; 2],
    avoid: Option<&[Point2<f64>; 3]>,
    cfg: &TipSearch,
) -> Result<TipFit, String> {
    let a =
        fit_side(s, apex, base[0], base[1], avoid, cfg).map_err(|e| format!("first side: {e}"))?;
    let b =
        fit_side(s, apex, base[1], base[0], avoid, cfg).map_err(|e| format!("second side: {e}"))?;
    let tip = a
        .line
        .intersect(&b.line, MIN_SIN_INTERSECTION)
        .ok_or_else(|| "side lines are nearly parallel".to_string())?;
    Ok(TipFit { tip, sides: [a, b] })
}

/// Profiles for the blur estimate reach this far outside an edge (px): the
/// dark level is flat there for any blur up to about 2.5 px.
const BLUR_PROFILE_OUTSIDE_PX: f64 = 6.0;
/// Positions along each side (fractions of its length) of the blur profiles.
const BLUR_PROFILE_AT: [f64; 3] = [0.35, 0.5, 0.65];

/// The blur (Gaussian sigma, px) of the triangle `corners`' edges: the
/// median of [`edge_sigma`] over profiles across the middles of its sides,
/// each reaching inside no farther than the triangle is wide there. `None`
/// when no profile is clean.
pub fn blur_sigma(s: &Sampler<'_>, corners: &[Point2<f64>; 3], min_contrast: f64) -> Option<f64> {
    let [a, b, c] = *corners;
    let perimeter = (b - a).norm() + (c - b).norm() + (a - c).norm();
    let inradius = 2.0 * crate::polygon::triangle_area(a, b, c) / perimeter.max(1e-9);
    let inside = (1.2 * inradius).clamp(1.5, BLUR_PROFILE_OUTSIDE_PX);
    let mut sigmas = Vec::with_capacity(9);
    for k in 0..3 {
        let (p, q, other) = (corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]);
        let len = (q - p).norm();
        if len < 1.0 {
            continue;
        }
        let d = (q - p) / len;
        let n = outward_normal(d, other - p);
        for f in BLUR_PROFILE_AT {
            if let Some(sigma) = edge_sigma(
                s,
                p + (q - p) * f,
                n,
                inside,
                BLUR_PROFILE_OUTSIDE_PX,
                min_contrast,
            ) {
                sigmas.push(sigma);
            }
        }
    }
    if sigmas.is_empty() {
        return None;
    }
    sigmas.sort_by(f64::total_cmp);
    Some(sigmas[sigmas.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn side(points: Vec<Point2<f64>>) -> SideFit {
        let fit = fit_line_robust(&points, 3.0).expect("a line");
        SideFit {
            line: fit.line,
            points: fit.inliers,
            rms: fit.rms,
        }
    }

    #[test]
    fn a_side_bent_along_part_of_its_length_is_refitted_to_its_straight_rest() {
        // Tip at the origin, sides along y = 2x and y = -2x (down the
        // image). The first side's 10 points nearest the tip are pushed
        // out by 0.3-0.6 px, as a band lying against it pushes them: the
        // robust fit keeps them, and its tip moves.
        let along = |dx: f64, t: f64| Point2::new(dx * t, 2.0 * t);
        let normal = Vector2::new(2.0, -1.0) / 5f64.sqrt();
        let bent: Vec<Point2<f64>> = (0..30)
            .map(|i| {
                let t = 4.0 + f64::from(i);
                let push = if i < 10 {
                    0.3 + 0.03 * f64::from(i)
                } else {
                    0.0
                };
                along(1.0, t) + normal * push
            })
            .collect();
        let straight: Vec<Point2<f64>> = (0..30).map(|i| along(-1.0, 4.0 + f64::from(i))).collect();
        let (a, b) = (side(bent), side(straight));
        let tip = a
            .line
            .intersect(&b.line, MIN_SIN_INTERSECTION)
            .expect("tip");
        let f = TipFit { tip, sides: [a, b] };
        assert!(
            f.tip.coords.norm() > 0.1,
            "the bend moves the tip: {}",
            f.tip
        );
        let g = f
            .with_side_refitted(0, 0.05, 3.0, 3)
            .expect("a straight stretch");
        assert_eq!(g.sides[0].points.len(), 20, "the clean stretch only");
        assert!(g.tip.coords.norm() < 1e-6, "{}", g.tip);
        assert!(g.sides[0].rms < 1e-9);
        // No stretch of 25 points is straight to 0.05 px: nothing to refit to.
        assert!(f.with_side_refitted(0, 0.05, 3.0, 25).is_none());
    }
}
