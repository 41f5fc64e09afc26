//! Following both triangles from one frame to the next by their edges alone.
//!
//! A search reads the whole region: its histogram, its blobs, their
//! outlines and polygons, then fits the tips. When the triangles moved
//! little since the last frame (a second capture to confirm a reading, the
//! target, the last small moves of an alignment), their sides are where they
//! were, give or take the motion: profiles across each side, as wide as the
//! motion allowed ([`TriangleTipParams::track_window_px`]), find them again
//! (a sparse first pass), profiles every
//! [`TriangleTipParams::track_spacing_px`] fit the tip from there, and the
//! base corners are measured again where the sides meet the base's edge.
//! The moving-edges idea of model-based trackers, on the tip fit's own
//! profiles.
//!
//! Every check of a search's fit still applies (the profiles' contrast and
//! single crossing, the sides' scatter and residual, the tip's sigma), and
//! the moved triangle must show its base where its sides put it, and most
//! of each side's profiles must be clean ([`MIN_CLEAN_FRACTION`]); anything
//! else (a tip that moved farther than the window, a side lost, the two
//! triangles too close for clean profiles, a blur that needs the wedge
//! model) hands the frame to the search.

use crate::edges::{EdgeSearch, Sampler, edge_crossing, fit_line, outward_normal};
use crate::extractor::{allowed_residual, straighten};
use crate::params::TriangleTipParams;
use crate::tip::{MIN_SIN_INTERSECTION, TipSearch, fit_tip};
use crate::{HAND_TIP, Observation, PointFeature, TARGET_TIP, TriangleReport};
use nalgebra::Point2;

/// What a search (or the last tracked frame) found, to follow in the next.
#[derive(Debug, Clone)]
pub(crate) struct Track {
    /// The hand's and the target's triangles, `[apex, base0, base1]`, as fitted.
    pub geo: [[Point2<f64>; 3]; 2],
    /// The profiles each triangle's tip was fitted with (set by its blur).
    pub search: [TipSearch; 2],
    /// The scatter of edge points that the noise, blur and contrast
    /// explain, per triangle (px).
    pub scatter: [f64; 2],
    /// The last reports of both triangles, for what tracking does not measure again.
    pub reports: [TriangleReport; 2],
    /// The image of the vertical, as last measured.
    pub roll_deg: Option<f64>,
}

/// Sparse first-pass profiles are at least this many times the usual
/// spacing apart, and at most [`FIRST_PASS_PROFILES`] fit along a side.
const FIRST_PASS_SPACING: f64 = 3.0;
/// See [`FIRST_PASS_SPACING`].
const FIRST_PASS_PROFILES: usize = 5;
/// Only triangles seen whole and clean are followed: at least this fraction
/// of each side's profiles must give an edge point on its line. Where
/// something bright touches a side (a distractor, a band, the other
/// triangle's blur) many fail, and the search, which reads the blob and can
/// cut it apart or refuse it, takes the frame.
const MIN_CLEAN_FRACTION: f64 = 0.8;
/// Step of the first pass's and the base's profiles (px): they only find
/// an edge (solved as exactly as the fine pass's), which the usual
/// half-pixel profiles of the second pass then check for a second crossing.
const COARSE_STEP_PX: f64 = 1.0;
/// Fractions of the base along which its edge is looked for.
const BASE_PROFILES_AT: [f64; 3] = [0.3, 0.5, 0.7];
/// The base may lie this far from where the moved sides put it (px), plus
/// this fraction of the side length (the triangle's image grows or shrinks
/// as the hand moves in depth).
const BASE_SLACK_PX: f64 = 1.5;
/// See [`BASE_SLACK_PX`].
const BASE_SLACK_OF_SIDE: f64 = 0.05;

/// Both triangles followed from `track` into `image`: the observation, the
/// two reports and the track for the next frame; `Err` says why the frame
/// must be searched instead.
pub(crate) fn follow(
    image: &image::GrayImage,
    track: &Track,
    p: &TriangleTipParams,
) -> Result<(Observation, [TriangleReport; 2], Track), String> {
    let s = Sampler::new(image);
    let window = p.track_window_px;
    // Where each triangle is now, from its sides found within the window.
    let mut geo = track.geo;
    for (k, g) in geo.iter_mut().enumerate() {
        let [apex, b0, b1] = track.geo[k];
        let cfg = &track.search[k];
        let wide = TipSearch {
            edge: EdgeSearch {
                half_width: cfg.edge.half_width + window,
                step_px: COARSE_STEP_PX,
                ..cfg.edge
            },
            // A line from a handful of points is within a few hundredths of
            // a pixel: enough to place the profiles of the pass that counts.
            spacing: cfg.spacing * FIRST_PASS_SPACING,
            max_profiles: FIRST_PASS_PROFILES,
            min_fraction: cfg.min_fraction.max(MIN_CLEAN_FRACTION),
            ..*cfg
        };
        let f = fit_tip(&s, apex, [b0, b1], Some(&track.geo[1 - k]), &wide)?;
        let moved = f.tip - apex;
        if moved.norm() > window {
            return Err(format!(
                "a tip moved {:.1} px, beyond track_window_px {window}",
                moved.norm()
            ));
        }
        *g = [
            f.tip,
            f.sides[0].line.project(b0 + moved),
            f.sides[1].line.project(b1 + moved),
        ];
    }
    // The tips, fitted from there with the usual profiles.
    let mut fits = Vec::with_capacity(2);
    for k in 0..2 {
        let [apex, b0, b1] = geo[k];
        let clean = TipSearch {
            min_fraction: track.search[k].min_fraction.max(MIN_CLEAN_FRACTION),
            spacing: track.search[k].spacing.max(p.track_spacing_px),
            ..track.search[k]
        };
        let f = fit_tip(&s, apex, [b0, b1], Some(&geo[1 - k]), &clean)?;
        let f = straighten(f, track.scatter[k], p)?;
        let residual = f.residual_px();
        let allowed = allowed_residual(track.scatter[k], p);
        if residual > allowed {
            return Err(format!(
                "side lines fit badly: RMS residual {residual:.2} px > {allowed:.2}"
            ));
        }
        // The base corners where the sides meet the base as measured now:
        // projected from the last frame's, they would slide along the
        // sides from frame to frame as the side lines turn by their noise.
        let base = fit_line(&base_where_expected(
            &s,
            &[
                f.tip,
                f.sides[0].line.project(b0),
                f.sides[1].line.project(b1),
            ],
            &track.search[k],
        )?)
        .ok_or_else(|| "the base's edge points are not on a line".to_string())?;
        let corner = |side: usize| {
            f.sides[side]
                .line
                .intersect(&base, MIN_SIN_INTERSECTION)
                .ok_or_else(|| "a side is nearly parallel to the base".to_string())
        };
        geo[k] = [f.tip, corner(0)?, corner(1)?];
        fits.push(f);
    }
    let names = [HAND_TIP, TARGET_TIP];
    let mut points = Vec::with_capacity(2);
    let mut reports = track.reports.clone();
    for (k, f) in fits.iter().enumerate() {
        let sigma = f.sigma_px(track.scatter[k]);
        let spread = sigma[0].hypot(sigma[1]);
        if spread > p.max_tip_sigma_px {
            return Err(format!(
                "the tip is not localised: sigma {spread:.2} px over max_tip_sigma_px {}",
                p.max_tip_sigma_px
            ));
        }
        let r = &mut reports[k];
        r.tip = f.tip;
        r.corners = geo[k];
        r.residual_px = f.residual_px();
        r.edge_points = f.edge_points();
        for (side, fit) in r.sides.iter_mut().zip(&f.sides) {
            side.point = fit.line.point;
            side.direction = fit.line.dir;
            side.edge_points = fit.points.len();
            side.rms_px = fit.rms;
        }
        points.push(PointFeature {
            name: names[k].to_string(),
            position: f.tip,
            residual_px: r.residual_px,
            sigma_px: Some(sigma),
        });
    }
    let next = Track {
        geo,
        reports: reports.clone(),
        ..track.clone()
    };
    let observation = Observation {
        points,
        lines: Vec::new(),
        vertical_tilt_deg: track.roll_deg,
    };
    Ok((observation, reports, next))
}

/// The base's edge points when the base of the triangle `[apex, b0, b1]`
/// is an edge, bright inside, where the fitted sides put it: a triangle's
/// two sides alone could be any bright wedge's.
fn base_where_expected(
    s: &Sampler<'_>,
    g: &[Point2<f64>; 3],
    cfg: &TipSearch,
) -> Result<Vec<Point2<f64>>, String> {
    let [apex, b0, b1] = *g;
    let len = (b1 - b0).norm();
    if len < 1.0 {
        return Err("degenerate base".into());
    }
    let n = outward_normal((b1 - b0) / len, apex - b0);
    let slack = BASE_SLACK_PX + BASE_SLACK_OF_SIDE * (b0 - apex).norm().max((b1 - apex).norm());
    let search = EdgeSearch {
        half_width: cfg.edge.half_width + slack,
        step_px: COARSE_STEP_PX,
        ..cfg.edge
    };
    let mut points = Vec::with_capacity(BASE_PROFILES_AT.len());
    for f in BASE_PROFILES_AT {
        let at = b0 + (b1 - b0) * f;
        let found = edge_crossing(s, at, n, &search)
            .ok_or_else(|| "the base is not where the sides put it".to_string())?;
        let off = (found - at).dot(&n);
        if off.abs() > slack {
            return Err(format!(
                "the base lies {off:.1} px from where the sides put it (slack {slack:.1})"
            ));
        }
        points.push(found);
    }
    Ok(points)
}
