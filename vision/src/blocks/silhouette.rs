//! The geometry of one box silhouette: its sides as sub-pixel lines, the
//! polygon they bound, the image of the box's vertical and its height.
//!
//! Under (near-)affine projection an upright box's silhouette is a centrally
//! symmetric hexagon: two vertical sides (the box's outermost vertical
//! edges), two upper sides (the top face's far edges) and two lower sides
//! (the bottom face's near edges). In a face-on view an upper and a lower
//! side shrink to nothing and the hexagon becomes a rectangle. Steps:
//!
//! 1. the convex hull of the outer boundary, simplified by Douglas-Peucker
//!    (the hull bridges a finger's dark notch);
//! 2. the longest near-vertical side going up is the left vertical, the
//!    longest going down the right one; the chains between them over the
//!    top and under the bottom are each one side, or two when they bend by
//!    more than `min_corner_depth_px`; where that is not a box, one chain
//!    may be three when the other is one (near a face-on view in
//!    perspective, the top face's depth edges flank its far edge);
//! 3. sub-pixel edge points across every side ([`edge_crossing`]) and a
//!    consensus line through each ([`fit_line_consensus`]), which keeps the
//!    longer straight part when a side carries on into a shallow neighbour;
//! 4. the polygon of the fitted lines (adjacent lines within 6 degrees of
//!    parallel are one side);
//! 5. the height: the top face is the brightest face, and every line along
//!    the box's vertical through a side face runs exactly the box's height
//!    from the silhouette's lower boundary to the top face's lower edge
//!    (the side faces are parallelograms with vertical sides). So profiles
//!    along the vertical across the width find the step up into the top
//!    face (sub-pixel, at the mid level between the two faces' greys); the
//!    robust mean of their lengths is the height. This works in a face-on
//!    view too, where the silhouette alone cannot tell the top face's depth
//!    from the height. Without that step (top and side faces equally
//!    bright) the height comes from the vertical sides' corners.

use super::BlockParams;
use crate::blobs::Run;
use crate::contour::outer_boundary;
use crate::edges::{EdgeSearch, Line2, Sampler, edge_crossing, fit_line_consensus};
use crate::polygon::{approximate_closed, distance_to_segment, polygon_area};
use imageproc::geometry::convex_hull;
use imageproc::point::Point;
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

/// Which part of the silhouette a side is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SideKind {
    /// The left vertical side (a vertical edge of the box).
    LeftVertical,
    /// An upper side: a far edge of the top face.
    Upper,
    /// The right vertical side.
    RightVertical,
    /// A lower side: a near edge of the bottom face.
    Lower,
}

/// One fitted side of a silhouette.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Side {
    /// What the side is.
    pub kind: SideKind,
    /// The fitted line (through the centroid of its edge points).
    pub line: SideLine,
    /// Start of the side: the corner with the previous side (px).
    pub start: Point2<f64>,
    /// End of the side: the corner with the next side (px).
    pub end: Point2<f64>,
    /// Number of edge points on the line.
    pub edge_points: usize,
    /// RMS distance of the edge points from the line (px).
    pub rms_px: f64,
}

/// A line as a point and a unit direction (serialisable [`Line2`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SideLine {
    /// A point on the line.
    pub point: Point2<f64>,
    /// Unit direction.
    pub direction: Vector2<f64>,
}

impl From<Line2> for SideLine {
    fn from(l: Line2) -> Self {
        SideLine {
            point: l.point,
            direction: l.dir,
        }
    }
}

impl From<SideLine> for Line2 {
    fn from(l: SideLine) -> Self {
        Line2 {
            point: l.point,
            dir: l.direction,
        }
    }
}

/// How the image of a box's centre was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentreSource {
    /// Where the lines joining opposite corners of the side-line polygon
    /// meet (the images of the box's space diagonals; exact under perspective).
    Diagonals,
    /// The midpoint of the two lateral vertical edges (near a face-on view,
    /// where some corners are too shallow for the diagonals).
    VerticalEdges,
    /// The midpoint of the top and bottom vertices (a finger hides a
    /// vertical side; affine approximation).
    TopBottom,
    /// On the line up through the fingertip pads' midpoint (a held block,
    /// centred between the pads across, whose vertical sides the fingers
    /// hide), midway between the silhouette's ends on it.
    Pads,
    /// From the top face of a cube whose lower part another box hides: its
    /// lateral corners' midpoint, half the vertical edge below it (the
    /// vertical's length from the top face's edges, as for a fingertip pad's
    /// bottom face; see [`top_face_cube`]).
    TopFace,
    /// From the lower half of a cube in front of another box, which hides
    /// its top face in the silhouette: as for a fingertip pad (see
    /// [`bottom_face_cube`]).
    BottomFace,
    /// The centroid of the silhouette's convex hull (a held block whose
    /// outline a finger breaks too much for side fits; the hull bridges the
    /// finger, and a cube's silhouette is centrally symmetric about its
    /// centre's image up to perspective). No vertical or height.
    Hull,
}

/// Where a box's height was measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeightSource {
    /// Profiles from the lower boundary up to the top face's edge.
    TopFace,
    /// The corners of the vertical sides (no visible top-face edge).
    Corners,
}

/// The measured geometry of one box silhouette.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxShape {
    /// The sides in order around the silhouette (up the left vertical, over
    /// the top, down the right vertical, under the bottom).
    pub sides: Vec<Side>,
    /// The image of the box's centre.
    pub centre: Point2<f64>,
    /// How [`centre`](Self::centre) was found.
    pub centre_source: CentreSource,
    /// Centroid of the polygon bounded by the side lines (the centre when
    /// not all sides are visible).
    pub polygon_centroid: Point2<f64>,
    /// Where the lines joining opposite corners meet (the images of the
    /// box's space diagonals: the image of its centre, also under
    /// perspective), when the polygon is a hexagon or a quadrilateral with
    /// clear corners.
    pub diagonal_centre: Option<Point2<f64>>,
    /// Area of that polygon (px²; 0 when not all sides are visible).
    pub polygon_area_px: f64,
    /// Unit image direction of the box's vertical, pointing up.
    pub up: Vector2<f64>,
    /// Length of the image of the box's vertical through its centre, from
    /// the bottom face's centre to the top face's (px).
    pub height_px: f64,
    /// Distance from the centre's image up to the top face centre's (px):
    /// more than half the height under perspective from above.
    pub half_up_px: f64,
    /// Distance from the centre's image down to the bottom face centre's (px).
    pub half_down_px: f64,
    /// Spread (standard deviation) of the height profiles (px; 0 from corners).
    pub height_spread_px: f64,
    /// How the height was measured.
    pub height_source: HeightSource,
    /// Number of height profiles used.
    pub scans: usize,
    /// RMS line-fit residual over all sides (px).
    pub residual_px: f64,
}

impl BoxShape {
    /// The upper sides (one or two), longest first, each oriented left to right.
    pub fn top_edges(&self) -> Vec<&Side> {
        let mut v: Vec<&Side> = self
            .sides
            .iter()
            .filter(|s| s.kind == SideKind::Upper)
            .collect();
        v.sort_by(|a, b| {
            (b.end - b.start)
                .norm()
                .total_cmp(&(a.end - a.start).norm())
        });
        v
    }
}

/// What the analysis needs besides the silhouette.
pub struct ShapeSearch<'a> {
    /// The extractor's parameters.
    pub params: &'a BlockParams,
    /// Binarisation level.
    pub threshold: u8,
    /// Foreground minus background grey level.
    pub contrast: f64,
    /// Image points to keep the edge and height profiles away from (fingertip pads).
    pub avoid: &'a dyn Fn(Point2<f64>) -> bool,
    /// Outline points on a cut between boxes overlapping in the image (see
    /// [`split`](super::split)): no edge of this box, so a side or a corner
    /// there is hidden, never extrapolated over.
    pub cut: &'a dyn Fn(Point2<f64>) -> bool,
    /// Whether something (a finger) hides part of the silhouette: its
    /// corners may then lie off the visible outline.
    pub occluded: bool,
    /// Mean grey level of the background.
    pub background: f64,
}

/// Adjacent side lines closer to parallel than this (sine, 2 degrees) are one side.
const MIN_SIN_CORNER: f64 = 0.035;
/// Outline corners turning by less than this are not corners (the side
/// fits find shallow bends themselves), degrees.
const MERGE_TURN_DEG: f64 = 8.0;
/// Corners from lines meeting at less than this (sine, 20 degrees) do not give a height.
const MIN_SIN_HEIGHT: f64 = 0.34;
/// Smallest sine between a height profile and the top face's edge it
/// crosses for that edge's line to give the height: at a shallower angle
/// the profile runs along the edge's blur, and the steps it finds there
/// (over a narrow face seen nearly edge on) lie off the edge.
const MIN_SIN_FACE_EDGE: f64 = 0.6;
/// Largest distance of a line-polygon corner from the pixel outline (px).
const MAX_CORNER_SHIFT_PX: f64 = 4.0;
/// The same when a finger hides part of the silhouette (it may hide a corner).
const OCCLUDED_CORNER_SHIFT_PX: f64 = 15.0;
/// Step of the height profiles (px).
const SCAN_STEP: f64 = 0.5;
/// Samples averaged on either side of a face step.
const STEP_WINDOW: usize = 4;
/// Parallel lines, a pixel apart, averaged into each height profile (odd).
const PROFILE_LINES: usize = 3;
/// Samples skipped on either side of a face step (its blur) before the windows.
const STEP_GAP: usize = 2;
/// A face step is taken where it stands this many of the profile's own
/// robust standard deviations of the step statistic above zero.
const STEP_SIGMAS: f64 = 6.0;
/// Bisection steps refining a face step: 0.5 px / 2^12.
const BISECTIONS: usize = 12;
/// A step up into the top face lies at least this fraction of the way up the profile.
const MIN_HEIGHT_FRACTION: f64 = 0.4;
/// Profiles keep this much more than `edge_clearance_px` from the vertical sides (px).
const SIDE_CLEARANCE_PX: f64 = 1.5;
/// Smallest sine between a vertical side and its neighbours for its
/// corners to give the height of a side face too narrow for profiles.
const MIN_SIN_NARROW: f64 = 0.25;
/// Fewest profiles over one side face for a line along the top face's edge there.
const MIN_FACE_SCANS: usize = 3;

/// A side of the outline polygon before fitting.
#[derive(Debug, Clone, Copy)]
struct Segment {
    kind: SideKind,
    a: Point2<f64>,
    b: Point2<f64>,
}

fn unit(v: Vector2<f64>) -> Vector2<f64> {
    let n = v.norm();
    if n > 0.0 { v / n } else { v }
}

/// Twice the signed area; positive when the outline goes up its left side
/// (image `v` pointing down).
fn signed_area2(poly: &[Point2<f64>]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|k| {
            let (p, q) = (poly[k], poly[(k + 1) % n]);
            p.x * q.y - q.x * p.y
        })
        .sum()
}

/// The sides of the chains over the top and under the bottom between the
/// vertical sides. Each chain is one side, or two split at its farthest
/// vertex from its chord when that is at least `min_depth` off (a box's
/// hexagon: the top face's two far edges, the bottom face's two near ones).
/// With `three`, where the other chain is one side, a chain may split once
/// more, into three: near a face-on view in perspective the top face's
/// depth edges flank its far edge, nearly in line with the vertical sides.
fn split_chains(
    chains: [(&[Point2<f64>], SideKind); 2],
    min_depth: f64,
    three: bool,
) -> [Vec<Segment>; 2] {
    // Each chain's parts, as its vertex indices where they meet.
    let mut cuts: [Vec<usize>; 2] = chains.map(|(chain, _)| vec![0, chain.len() - 1]);
    // The deepest vertex of a chain's part (the first of equals), if it is a bend.
    let bend = |c: usize, a: usize, b: usize| {
        let chain = chains[c].0;
        (a + 1..b)
            .map(|k| (k, distance_to_segment(chain[k], chain[a], chain[b])))
            .min_by(|x, y| y.1.total_cmp(&x.1))
            .filter(|&(_, d)| d >= min_depth)
    };
    for (c, cut) in cuts.iter_mut().enumerate() {
        if let Some((k, _)) = bend(c, cut[0], cut[1]) {
            cut.insert(1, k);
        }
    }
    let split_twice = (0..2).find(|&c| cuts[c].len() == 3 && cuts[1 - c].len() == 2);
    if let Some(c) = split_twice.filter(|_| three) {
        let cut = &cuts[c];
        let deeper = [(cut[0], cut[1]), (cut[1], cut[2])]
            .into_iter()
            .filter_map(|(a, b)| bend(c, a, b))
            .min_by(|x, y| y.1.total_cmp(&x.1));
        if let Some((k, _)) = deeper {
            let at = cuts[c].partition_point(|&v| v < k);
            cuts[c].insert(at, k);
        }
    }
    [0, 1].map(|c| {
        let (chain, kind) = chains[c];
        (cuts[c].windows(2))
            .map(|w| Segment {
                kind,
                a: chain[w[0]],
                b: chain[w[1]],
            })
            .collect()
    })
}

/// Removes the outline's corners that turn by less than [`MERGE_TURN_DEG`].
fn merge_collinear(poly: &mut Vec<Point2<f64>>) {
    let min_turn = MERGE_TURN_DEG.to_radians();
    loop {
        let n = poly.len();
        if n <= 4 {
            return;
        }
        let turn = |k: usize| {
            let (a, b, c) = (poly[(k + n - 1) % n], poly[k], poly[(k + 1) % n]);
            let (d0, d1) = (b - a, c - b);
            d0.perp(&d1).atan2(d0.dot(&d1)).abs()
        };
        let Some(k) = (0..n)
            .filter(|&k| turn(k) < min_turn)
            .min_by(|&a, &b| turn(a).total_cmp(&turn(b)))
        else {
            return;
        };
        poly.remove(k);
    }
}

/// How an outline is read into sides.
#[derive(Clone, Copy, Default)]
struct SideReading {
    /// A chain over the top or under the bottom may split into three (see
    /// [`split_chains`]).
    three: bool,
    /// The vertical sides run on through the near-vertical edges beside
    /// them going the same way: a blurred obtuse corner bevels the outline
    /// with a short steep edge, and a side read from the bevel leaves the
    /// edge.
    bevelled: bool,
}

/// The sides of the simplified hull, classified as `reading` says.
fn outline_segments(
    runs: &[Run],
    p: &BlockParams,
    reading: SideReading,
) -> Result<(Vec<Segment>, Vec<Point2<f64>>), String> {
    let boundary = outer_boundary(runs);
    if boundary.len() < 8 {
        return Err("outline too small".into());
    }
    let pts: Vec<Point<f64>> = boundary.iter().map(|q| Point::new(q.x, q.y)).collect();
    let mut hull: Vec<Point2<f64>> = convex_hull(pts)
        .into_iter()
        .map(|q| Point2::new(q.x, q.y))
        .collect();
    if signed_area2(&hull) < 0.0 {
        hull.reverse();
    }
    let mut poly = approximate_closed(&hull, p.polygon_epsilon_px);
    if signed_area2(&poly) < 0.0 {
        poly.reverse();
    }
    merge_collinear(&mut poly);
    let n = poly.len();
    if n < 4 {
        return Err(format!("outline has only {n} corners"));
    }
    let max_tan = p.max_vertical_tilt_deg.to_radians().tan();
    // Edge k's way: up (the left side), down (the right), or not vertical.
    let up = |k: usize| {
        let d = poly[(k + 1) % n] - poly[k];
        (d.x.abs() <= max_tan * d.y.abs()).then_some(d.y < 0.0)
    };
    let edge_len = |k: usize| (poly[(k + 1) % n] - poly[k]).norm();
    // The longest near-vertical edge on each side (its index), with the
    // vertices where its side starts and ends.
    let mut best_l: Option<(usize, usize, usize)> = None;
    let mut best_r: Option<(usize, usize, usize)> = None;
    for k in 0..n {
        let Some(going_up) = up(k) else {
            continue;
        };
        let (mut start, mut end) = (k, (k + 1) % n);
        if reading.bevelled {
            while up((start + n - 1) % n) == Some(going_up) && (start + n - 1) % n != end {
                start = (start + n - 1) % n;
            }
            while up(end) == Some(going_up) && end != start {
                end = (end + 1) % n;
            }
        }
        let slot = if going_up { &mut best_l } else { &mut best_r };
        if slot.is_none_or(|(l, _, _)| edge_len(k) > edge_len(l)) {
            *slot = Some((k, start, end));
        }
    }
    let (Some((_, il_start, il_end)), Some((_, ir_start, ir_end))) = (best_l, best_r) else {
        return Err(format!(
            "no vertical sides (within {} degrees of the image vertical) on both sides of the outline",
            p.max_vertical_tilt_deg
        ));
    };
    let chain = |from: usize, to: usize| -> Vec<Point2<f64>> {
        let mut v = vec![poly[from % n]];
        let mut k = from % n;
        while k != to % n {
            k = (k + 1) % n;
            v.push(poly[k]);
        }
        v
    };
    let upper = chain(il_end, ir_start);
    let lower = chain(ir_end, il_start);
    if upper.len() < 2 || lower.len() < 2 {
        return Err("the vertical sides meet without a top or a bottom between them".into());
    }
    let mut segs = vec![Segment {
        kind: SideKind::LeftVertical,
        a: poly[il_start],
        b: poly[il_end],
    }];
    let [over, under] = split_chains(
        [(&upper, SideKind::Upper), (&lower, SideKind::Lower)],
        p.min_corner_depth_px,
        reading.three,
    );
    segs.extend(over);
    segs.push(Segment {
        kind: SideKind::RightVertical,
        a: poly[ir_start],
        b: poly[ir_end],
    });
    segs.extend(under);
    Ok((segs, poly))
}

/// Interior angle (radians) at the corner where `into` ends and `out` starts.
fn interior_angle(into: &Segment, out: &Segment) -> f64 {
    let (d0, d1) = (unit(into.b - into.a), unit(out.b - out.a));
    let turn = d0.perp(&d1).atan2(d0.dot(&d1)).abs();
    std::f64::consts::PI - turn
}

/// Clearance (px) a profile needs from a corner with interior angle `theta`.
fn corner_clearance(theta: f64, half_width: f64, clearance: f64) -> f64 {
    if theta >= std::f64::consts::FRAC_PI_2 {
        clearance
    } else {
        clearance + half_width / theta.tan().max(0.2)
    }
}

/// A side line fitted to sub-pixel edge points.
struct Fit {
    kind: SideKind,
    line: Line2,
    points: usize,
    rms: f64,
}

fn fit_segment(
    s: &Sampler<'_>,
    segs: &[Segment],
    k: usize,
    search: &ShapeSearch<'_>,
) -> Result<Vec<Fit>, String> {
    let p = search.params;
    let n = segs.len();
    let seg = &segs[k];
    let len = (seg.b - seg.a).norm();
    if len < 1.0 {
        return Err("degenerate side".into());
    }
    let d = (seg.b - seg.a) / len;
    // Outward normal: the outline goes up its left side.
    let normal = Vector2::new(d.y, -d.x);
    let hw = p.edge_search_half_width_px;
    let c0 = corner_clearance(
        interior_angle(&segs[(k + n - 1) % n], seg),
        hw,
        p.edge_clearance_px,
    );
    let c1 = corner_clearance(
        interior_angle(seg, &segs[(k + 1) % n]),
        hw,
        p.edge_clearance_px,
    );
    let edge = EdgeSearch::new(hw, 0.5 * search.contrast);
    let mut points = Vec::new();
    let mut t = c0;
    while t <= len - c1 {
        let q = seg.a + d * t;
        t += p.edge_sample_spacing_px;
        if (search.avoid)(q) {
            continue;
        }
        if let Some(e) = edge_crossing(s, q, normal, &edge) {
            // A dark finger in front of the box makes an edge with no
            // background beyond it: the darkest grey 1.5-4 px beyond the
            // edge is the finger's, not the background's. (A finger beside
            // the box, its pad pressed on the box, leaves a gap.)
            let beyond = [1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
                .iter()
                .filter_map(|d| s.at(e + normal * *d))
                .fold(f64::INFINITY, f64::min);
            if beyond <= search.background + p.occluder_grey_margin {
                points.push(e);
            }
        }
    }
    if points.len() < p.min_edge_points {
        return Err(format!(
            "{} clean edge points on a {len:.0} px side (need {})",
            points.len(),
            p.min_edge_points
        ));
    }
    let main = fit_line_consensus(&points, p.line_inlier_px, p.outlier_sigma)
        .ok_or_else(|| "edge points do not define a line".to_string())?;
    if main.inliers.len() < p.min_edge_points {
        return Err(format!(
            "only {} of {} edge points on a line",
            main.inliers.len(),
            points.len()
        ));
    }
    if main.rms > p.max_residual_px {
        return Err(format!(
            "RMS residual {:.2} px > max_residual_px {}",
            main.rms, p.max_residual_px
        ));
    }
    // A second straight part: the side carries on into a shallow neighbour,
    // past one end of the first. Where it lies among the first's points it
    // is a wiggle (the step where the blocks of a tower do not quite line
    // up), not a bend. Near a shallow bend the first's inliers run on past
    // it, as far as the parts stay within `line_inlier_px` of each other.
    let span = |f: &crate::edges::LineFit| {
        f.inliers
            .iter()
            .map(|q| (q - seg.a).dot(&d))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
                (lo.min(t), hi.max(t))
            })
    };
    let main_span = span(&main);
    let beyond = |f: &crate::edges::LineFit| {
        let (lo, hi) = span(f);
        let slack =
            p.line_inlier_px / sin_between(&f.line, &main.line) + 2.0 * p.edge_sample_spacing_px;
        lo >= main_span.1 - slack || hi <= main_span.0 + slack
    };
    let rest: Vec<Point2<f64>> = points
        .iter()
        .copied()
        .filter(|q| main.line.signed_distance(*q).abs() > p.line_inlier_px)
        .collect();
    let second = (rest.len() >= p.min_edge_points)
        .then(|| fit_line_consensus(&rest, p.line_inlier_px, p.outlier_sigma))
        .flatten()
        .filter(|f| {
            f.inliers.len() >= p.min_edge_points
                && f.rms <= p.max_residual_px
                && sin_between(&f.line, &main.line) >= MIN_SIN_CORNER
                && beyond(f)
        });
    let along = |f: &crate::edges::LineFit| {
        f.inliers.iter().map(|q| (q - seg.a).dot(&d)).sum::<f64>() / f.inliers.len() as f64
    };
    let main_pos = along(&main);
    let make = |f: crate::edges::LineFit, kind: SideKind| {
        // Orient as the outline runs.
        let dir = if f.line.dir.dot(&d) < 0.0 {
            -f.line.dir
        } else {
            f.line.dir
        };
        Fit {
            kind,
            line: Line2 {
                point: f.line.point,
                dir,
            },
            points: f.inliers.len(),
            rms: f.rms,
        }
    };
    let mut out = vec![make(main, seg.kind)];
    if let Some(f) = second {
        let after = along(&f) > main_pos;
        // Past the end of a vertical side going up (the left one) is the top.
        let kind = match (seg.kind, after) {
            (SideKind::LeftVertical, true) | (SideKind::RightVertical, false) => SideKind::Upper,
            (SideKind::LeftVertical, false) | (SideKind::RightVertical, true) => SideKind::Lower,
            (k, _) => k,
        };
        let extra = make(f, kind);
        if after {
            out.push(extra);
        } else {
            out.insert(0, extra);
        }
    }
    Ok(out)
}

fn sin_between(a: &Line2, b: &Line2) -> f64 {
    a.dir.perp(&b.dir).abs()
}

/// When a vertical side's outline carries on into a shallow neighbour (the
/// top face's depth edge above it near a face-on view, or a narrow face's
/// bottom edge below it), both straight parts can be near vertical and the
/// longer is not always the box's vertical edge. The box's two vertical
/// edges are parallel (up to perspective) while such neighbours lean away:
/// of the near-vertical parts of the two vertical sides, the pair closest to
/// parallel are the vertical edges; the other part of each side is an upper
/// side if above it, a lower side if below.
fn choose_verticals(groups: &mut [Vec<Fit>], segs: &[Segment], max_tilt_deg: f64) {
    let max_tan = max_tilt_deg.to_radians().tan();
    let n = segs.len();
    let find = |kind: SideKind| segs.iter().position(|g| g.kind == kind);
    let (Some(l), Some(r)) = (find(SideKind::LeftVertical), find(SideKind::RightVertical)) else {
        return;
    };
    // Each side with its outline neighbours, in outline order: the left one
    // runs up (lower side, vertical, upper side), the right one down.
    let chain = |v: usize| -> Vec<(usize, usize)> {
        [(v + n - 1) % n, v, (v + 1) % n]
            .iter()
            .flat_map(|&g| (0..groups[g].len()).map(move |k| (g, k)))
            .collect()
    };
    let (chain_l, chain_r) = (chain(l), chain(r));
    let up = |f: &Fit| {
        if f.line.dir.y < 0.0 {
            f.line.dir
        } else {
            -f.line.dir
        }
    };
    let near_vertical = |&(g, k): &(usize, usize)| {
        let d = groups[g][k].line.dir;
        d.x.abs() <= max_tan * d.y.abs()
    };
    let angle = |a: (usize, usize), b: (usize, usize)| {
        up(&groups[a.0][a.1]).perp(&up(&groups[b.0][b.1])).abs()
    };
    let mut best: Option<(f64, usize, usize)> = None;
    for (i, a) in chain_l.iter().enumerate().filter(|(_, a)| near_vertical(a)) {
        for (j, b) in chain_r.iter().enumerate().filter(|(_, b)| near_vertical(b)) {
            let x = angle(*a, *b);
            if best.is_none_or(|(y, ..)| x < y) {
                best = Some((x, i, j));
            }
        }
    }
    let Some((best_angle, bi, bj)) = best else {
        return;
    };
    // Keep the fits' own choice (the parts with the most points) unless it
    // is clearly not parallel and another pair clearly is (in a nearly
    // affine view a shallow upper part on one side and lower part on the
    // other are parallel too).
    let main = |c: &[(usize, usize)], kind: SideKind| {
        c.iter().position(|&(g, k)| groups[g][k].kind == kind)
    };
    let (i, j) = match (
        main(&chain_l, SideKind::LeftVertical),
        main(&chain_r, SideKind::RightVertical),
    ) {
        (Some(i), Some(j)) => {
            let a = angle(chain_l[i], chain_r[j]);
            if a > SWITCH_VERTICALS_SIN && best_angle < a - SWITCH_VERTICALS_GAIN {
                (bi, bj)
            } else {
                (i, j)
            }
        }
        _ => (bi, bj),
    };
    for (c, chosen, vertical, before, after) in [
        (
            &chain_l,
            i,
            SideKind::LeftVertical,
            SideKind::Lower,
            SideKind::Upper,
        ),
        (
            &chain_r,
            j,
            SideKind::RightVertical,
            SideKind::Upper,
            SideKind::Lower,
        ),
    ] {
        for (m, &(g, k)) in c.iter().enumerate() {
            groups[g][k].kind = match m.cmp(&chosen) {
                std::cmp::Ordering::Less => before,
                std::cmp::Ordering::Equal => vertical,
                std::cmp::Ordering::Greater => after,
            };
        }
    }
}

/// The vertical sides' main parts are replaced by more parallel ones only
/// when they are more than this far from parallel (sine, 1.5 degrees) ...
const SWITCH_VERTICALS_SIN: f64 = 0.026;
/// ... and the other pair is parallel by this much more (sine, 1 degree).
const SWITCH_VERTICALS_GAIN: f64 = 0.017;

/// Drops lines until adjacent ones meet at a clear angle; the corners.
fn line_polygon(mut fits: Vec<Fit>) -> Result<(Vec<Fit>, Vec<Point2<f64>>), String> {
    loop {
        let n = fits.len();
        if n < 4 {
            return Err(format!("only {n} usable sides"));
        }
        let weak = (0..n).find(|&k| {
            let next = (k + 1) % n;
            sin_between(&fits[k].line, &fits[next].line) < MIN_SIN_CORNER
        });
        let Some(k) = weak else {
            break;
        };
        let next = (k + 1) % n;
        let vertical = |f: &Fit| matches!(f.kind, SideKind::LeftVertical | SideKind::RightVertical);
        let drop = match (vertical(&fits[k]), vertical(&fits[next])) {
            (true, true) => return Err("the vertical sides are adjacent".into()),
            (true, false) => next,
            (false, true) => k,
            (false, false) => {
                if fits[k].points < fits[next].points {
                    k
                } else {
                    next
                }
            }
        };
        fits.remove(drop);
    }
    let n = fits.len();
    let mut corners = Vec::with_capacity(n);
    for k in 0..n {
        let prev = &fits[(k + n - 1) % n].line;
        let c = prev
            .intersect(&fits[k].line, MIN_SIN_CORNER)
            .ok_or_else(|| "side lines are parallel".to_string())?;
        corners.push(c);
    }
    Ok((fits, corners))
}

/// Centroid of a simple polygon.
pub(crate) fn polygon_centroid(poly: &[Point2<f64>]) -> Option<Point2<f64>> {
    let n = poly.len();
    let (mut a, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for k in 0..n {
        let (p, q) = (poly[k], poly[(k + 1) % n]);
        let c = p.x * q.y - q.x * p.y;
        a += c;
        cx += (p.x + q.x) * c;
        cy += (p.y + q.y) * c;
    }
    (a.abs() > 1e-9).then(|| Point2::new(cx / (3.0 * a), cy / (3.0 * a)))
}

/// Whether a corner `d` px from the outline lies on a cut and further off
/// the outline than a partly hidden corner may be: two boxes' silhouettes
/// meet there, and the corner of the one in front (or of two touching at a
/// corner) lies a few pixels inside the other's, where no edge is seen.
fn hidden_on_cut(c: Point2<f64>, d: f64, search: &ShapeSearch<'_>) -> bool {
    (search.cut)(c) && d > OCCLUDED_CORNER_SHIFT_PX
}

/// Distance from `q` to the closed polygon outline `poly`.
fn distance_to_outline(q: Point2<f64>, poly: &[Point2<f64>]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|k| distance_to_segment(q, poly[k], poly[(k + 1) % n]))
        .fold(f64::INFINITY, f64::min)
}

/// Where the line `b + s u` enters and leaves the convex polygon `corners`
/// (sides `k` from `corners[k]` to `corners[k + 1]`), with the sides that
/// bound it there.
fn clip(
    b: Point2<f64>,
    u: Vector2<f64>,
    corners: &[Point2<f64>],
) -> Option<(f64, usize, f64, usize)> {
    let n = corners.len();
    let (mut lo, mut lo_k, mut hi, mut hi_k) = (f64::NEG_INFINITY, 0, f64::INFINITY, 0);
    for k in 0..n {
        let (a, c) = (corners[k], corners[(k + 1) % n]);
        let d = c - a;
        let out = Vector2::new(d.y, -d.x);
        // Inside: out . (b + s u - a) <= 0.
        let f = out.dot(&(b - a));
        let g = out.dot(&u);
        if g.abs() < 1e-12 {
            if f > 0.0 {
                return None;
            }
            continue;
        }
        let s = -f / g;
        if g > 0.0 {
            if s < hi {
                hi = s;
                hi_k = k;
            }
        } else if s > lo {
            lo = s;
            lo_k = k;
        }
    }
    (lo < hi).then_some((lo, lo_k, hi, hi_k))
}

/// Robust standard deviation of `x`: 1.4826 times the median absolute
/// deviation from the median (Gaussian-consistent).
fn robust_sigma(x: &[f64]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    let mut v = x.to_vec();
    let mid = v.len() / 2;
    let (_, &mut median, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    for e in &mut v {
        *e = (*e - median).abs();
    }
    let (_, &mut mad, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    1.4826 * mad
}

/// Where the profile `b + s u` steps up into the top face: `s`.
fn scan_height(
    s: &Sampler<'_>,
    b: Point2<f64>,
    u: Vector2<f64>,
    s_bot: f64,
    s_top: f64,
    search: &ShapeSearch<'_>,
) -> Option<f64> {
    let p = search.params;
    let thr = f64::from(search.threshold);
    let start = s_bot + 2.0;
    let end = s_top - 2.0;
    if end - start < 4.0 * (STEP_WINDOW + STEP_GAP) as f64 * SCAN_STEP {
        return None;
    }
    let m = ((end - start) / SCAN_STEP) as usize + 1;
    // The grey level at `q`: the mean of PROFILE_LINES samples across the
    // profile, a pixel apart. The step between two faces runs across the
    // profile, so this averages the noise (which decides the smallest step
    // seen) and not the step; a face step a few grey levels high on a small
    // block in a noisy image stands out of it.
    let across = Vector2::new(-u.y, u.x);
    let level = |q: Point2<f64>| -> Option<f64> {
        let half = (PROFILE_LINES / 2) as f64;
        let mut sum = 0.0;
        for i in 0..PROFILE_LINES {
            sum += s.at(q + across * (i as f64 - half))?;
        }
        Some(sum / PROFILE_LINES as f64)
    };
    let mut v = Vec::with_capacity(m);
    for k in 0..m {
        let q = b + u * (start + k as f64 * SCAN_STEP);
        if (search.avoid)(q) {
            return None;
        }
        let g = level(q)?;
        if g <= thr {
            return None; // a dark occluder (a finger) crosses the profile
        }
        v.push(g);
    }
    let (w, g) = (STEP_WINDOW, STEP_GAP);
    let mean = |r: std::ops::Range<usize>| {
        let n = r.len() as f64;
        v[r].iter().sum::<f64>() / n
    };
    // The step at sample k: the window above it less the window below, each
    // a gap clear of k (the blur spreads a face edge over a few samples).
    let reach = w + g;
    let step = |k: usize| mean(k + g..k + reach) - mean(k - reach..k - g);
    let steps: Vec<f64> = (reach..=m - reach).map(step).collect();
    // The smallest step taken: well clear of the statistic's own noise,
    // measured on this profile (it is flat along most of its length), and
    // never below the grey-level floor.
    let min_step = p.min_face_contrast.max(STEP_SIGMAS * robust_sigma(&steps));
    // The topmost local maximum of the rising step between windows.
    let mut found = None;
    let mut k = m - reach;
    while k >= reach {
        let d = steps[k - reach];
        if d >= min_step {
            // Climb to the local maximum of the step (going down the profile).
            let mut best = (k, d);
            let mut j = k;
            while j > reach {
                j -= 1;
                let dj = steps[j - reach];
                if dj > best.1 {
                    best = (j, dj);
                } else {
                    break;
                }
            }
            found = Some(best.0);
            break;
        }
        k -= 1;
    }
    let k = found?;
    // Face levels clear of the step's blur (which an oblique profile
    // stretches): 2.5-5 px away where the profile allows, at least 1 px.
    let (near, far) = (5usize, 10usize);
    let lo_end = k.saturating_sub(near).max(1);
    let lo = mean(k.saturating_sub(far).min(lo_end - 1)..lo_end);
    let hi_start = (k + near).min(m - 1).max(k + 2).min(m - 1);
    let hi = mean(hi_start..(k + far).min(m).max(hi_start + 1));
    if hi - lo < min_step {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    // The mid-level crossing nearest the step.
    let mut bracket = None;
    for off in 0..reach {
        for j in [k + off, k.wrapping_sub(off + 1)] {
            if j >= 1 && j < m && v[j - 1] <= mid && v[j] > mid {
                bracket = Some(j);
                break;
            }
        }
        if bracket.is_some() {
            break;
        }
    }
    let j = bracket?;
    let (mut a, mut c) = (
        start + (j - 1) as f64 * SCAN_STEP,
        start + j as f64 * SCAN_STEP,
    );
    for _ in 0..BISECTIONS {
        let mm = 0.5 * (a + c);
        if level(b + u * mm)? > mid {
            c = mm;
        } else {
            a = mm;
        }
    }
    let crossing = 0.5 * (a + c);
    // The side faces run the box's full height, more than the top face's
    // depth: a step low down is something else (the blur of the bottom edge
    // where a side face is as bright as the top).
    (crossing - s_bot >= MIN_HEIGHT_FRACTION * (s_top - s_bot)).then_some(crossing)
}

/// The fitted side lines of a box silhouette and their corners.
struct Outline {
    /// The side lines in order (up the left vertical, over the top, ...).
    fits: Vec<Fit>,
    /// `corners[k]` starts side `k` (where side `k - 1` meets it).
    corners: Vec<Point2<f64>>,
}

/// Steps 1-4: the sides of the silhouette `runs` as sub-pixel lines, as a
/// hexagon with two sides over the top and two under; where that is not a
/// box, with three in one chain (a face-on view in perspective), else the
/// first error. Not for a partly hidden silhouette: a finger or a pad on it
/// bends a chain too, and [`analyse_partial`] measures it.
fn fit_outline(s: &Sampler<'_>, runs: &[Run], search: &ShapeSearch<'_>) -> Result<Outline, String> {
    let first = fit_outline_read(s, runs, search, SideReading::default());
    if search.occluded {
        return first;
    }
    first.or_else(|e| {
        [
            SideReading {
                three: true,
                bevelled: false,
            },
            SideReading {
                three: false,
                bevelled: true,
            },
        ]
        .into_iter()
        .find_map(|reading| fit_outline_read(s, runs, search, reading).ok())
        .ok_or(e)
    })
}

/// [`fit_outline`] with the sides read as `reading` says.
fn fit_outline_read(
    s: &Sampler<'_>,
    runs: &[Run],
    search: &ShapeSearch<'_>,
    reading: SideReading,
) -> Result<Outline, String> {
    let p = search.params;
    let (segs, outline) = outline_segments(runs, p, reading)?;
    let mut groups: Vec<Vec<Fit>> = Vec::with_capacity(segs.len());
    for k in 0..segs.len() {
        match fit_segment(s, &segs, k, search) {
            Ok(f) => groups.push(f),
            Err(e)
                if matches!(
                    segs[k].kind,
                    SideKind::LeftVertical | SideKind::RightVertical
                ) =>
            {
                return Err(format!("vertical side: {e}"));
            }
            Err(e) if (search.cut)(Point2::from((segs[k].a.coords + segs[k].b.coords) / 2.0)) => {
                return Err(format!("a side along a cut is hidden: {e}"));
            }
            Err(_) => groups.push(Vec::new()),
        }
    }
    choose_verticals(&mut groups, &segs, p.max_vertical_tilt_deg);
    let fits: Vec<Fit> = groups.into_iter().flatten().collect();
    let (fits, corners) = line_polygon(fits)?;
    let max_shift = if search.occluded {
        OCCLUDED_CORNER_SHIFT_PX
    } else {
        MAX_CORNER_SHIFT_PX
    };
    for c in &corners {
        // Where two boxes' silhouettes meet, the corner of the one in front
        // lies a few pixels inside the other's, as a finger may hide one.
        let bound = match (search.cut)(*c) {
            true => OCCLUDED_CORNER_SHIFT_PX,
            false => max_shift,
        };
        let d = distance_to_outline(*c, &outline);
        if d > bound {
            return Err(format!(
                "a corner of the side lines is {d:.1} px off the outline: not a box"
            ));
        }
    }
    Ok(Outline { fits, corners })
}

/// The image of the centre of a small cube (a fingertip pad) whose
/// silhouette is `runs`, with the RMS line-fit residual, from the lower half
/// of the silhouette only (a finger standing on the pad hides part of its
/// top): the vertical sides and the two lower sides give the bottom face's
/// two visible edges `e1`, `e2` and its lateral corners. For a cube under
/// near-affine projection the bottom face's centre is the lateral corners'
/// midpoint, and half the vertical edge's image is `sqrt(|e⊥|² - |e∥|²) / 2`
/// summed over both edges (components across and along the image of the
/// vertical): the two equal, perpendicular horizontal edges fix how far the
/// camera looks down. Needs both lower sides (not a face-on view).
pub fn cube_centre(
    s: &Sampler<'_>,
    runs: &[Run],
    search: &ShapeSearch<'_>,
) -> Result<(Point2<f64>, f64), String> {
    let p = search.params;
    let LowerHalf {
        segs,
        fits,
        il,
        ir,
        up,
    } = lower_half(s, runs, search)?;
    let across = Vector2::new(-up.y, up.x);
    // In order: left vertical, right vertical, the lower sides from right to left.
    let lower: Vec<&Fit> = fits[ir + 1..].iter().collect();
    let meet = |a: &Line2, b: &Line2| a.intersect(b, MIN_SIN_DIAGONAL);
    let corner =
        |a: &Fit, b: &Fit| meet(&a.line, &b.line).ok_or_else(|| "shallow corner".to_string());
    let (centre, used) = match lower.as_slice() {
        [l_right, l_left] => {
            let (centre, _) = cube_from_bottom(
                corner(l_left, &fits[il])?,
                corner(l_right, l_left)?,
                corner(&fits[ir], l_right)?,
                up,
            )?;
            (centre, vec![&fits[il], &fits[ir], *l_left, *l_right])
        }
        [l_only] => {
            // Face on: the silhouette is a rectangle from the bottom edge to
            // the top face's far edge, which shows on both sides of the
            // finger (the finger is narrower than the pad along this view).
            let bl = corner(l_only, &fits[il])?;
            let br = corner(&fits[ir], l_only)?;
            let seg = |kind: SideKind| segs.iter().find(|g| g.kind == kind);
            let (Some(left), Some(right)) =
                (seg(SideKind::LeftVertical), seg(SideKind::RightVertical))
            else {
                return Err("vertical sides lost".into());
            };
            // The ears are only a few pixels wide: profiles along the
            // vertical 1 px in from the vertical sides, about the outline's
            // top corners (which blur rounds off by a few pixels).
            let edge = EdgeSearch::new(p.edge_search_half_width_px + 3.0, 0.5 * search.contrast);
            let ear = |top: Point2<f64>, inward: Vector2<f64>| {
                edge_crossing(s, top + inward * 1.0, up, &edge)
            };
            let far_dir = unit(l_only.line.dir);
            let ears: Vec<Point2<f64>> = [ear(left.b, across), ear(right.a, -across)]
                .into_iter()
                .flatten()
                .collect();
            let far = match ears.as_slice() {
                [a, b] => Line2 {
                    point: Point2::from((a.coords + b.coords) / 2.0),
                    dir: if (b - a).norm() > 1.0 {
                        unit(b - a)
                    } else {
                        far_dir
                    },
                },
                [a] => Line2 {
                    point: *a,
                    dir: far_dir,
                },
                _ => return Err("the top face's far edge is hidden".into()),
            };
            let tl = meet(&fits[il].line, &far).ok_or_else(|| "shallow corner".to_string())?;
            let tr = meet(&fits[ir].line, &far).ok_or_else(|| "shallow corner".to_string())?;
            let centre = Point2::from((bl.coords + br.coords + tl.coords + tr.coords) / 4.0);
            (centre, vec![&fits[il], &fits[ir], *l_only])
        }
        _ => return Err(format!("{} lower sides", lower.len())),
    };
    let total: usize = used.iter().map(|f| f.points).sum();
    let ss: f64 = used.iter().map(|f| f.rms * f.rms * f.points as f64).sum();
    Ok((centre, (ss / total.max(1) as f64).sqrt()))
}

/// The lower half of a cube's silhouette: the outline's segments, the
/// fits of its vertical and lower sides (in order: left vertical, right
/// vertical, the lower sides from right to left), where the verticals are
/// among them, and the image of the vertical (up).
struct LowerHalf {
    segs: Vec<Segment>,
    fits: Vec<Fit>,
    il: usize,
    ir: usize,
    up: Vector2<f64>,
}

fn lower_half(
    s: &Sampler<'_>,
    runs: &[Run],
    search: &ShapeSearch<'_>,
) -> Result<LowerHalf, String> {
    let p = search.params;
    let (segs, _) = outline_segments(runs, p, SideReading::default())?;
    let mut fits: Vec<Fit> = Vec::new();
    for k in 0..segs.len() {
        if segs[k].kind == SideKind::Upper {
            continue;
        }
        match fit_segment(s, &segs, k, search) {
            Ok(f) => fits.extend(f.into_iter().filter(|f| f.kind != SideKind::Upper)),
            // A short lower side that cannot be fitted: read the view as face-on.
            Err(_) if segs[k].kind == SideKind::Lower => {}
            Err(e) => return Err(format!("{:?} side: {e}", segs[k].kind)),
        }
    }
    let find = |kind: SideKind| fits.iter().position(|f| f.kind == kind);
    let (Some(il), Some(ir)) = (find(SideKind::LeftVertical), find(SideKind::RightVertical)) else {
        return Err("a vertical side was lost".into());
    };
    let up_of = |l: &Line2| if l.dir.y < 0.0 { l.dir } else { -l.dir };
    let up = unit(up_of(&fits[il].line) + up_of(&fits[ir].line));
    Ok(LowerHalf {
        segs,
        fits,
        il,
        ir,
        up,
    })
}

/// A cube's centre and the image length of its vertical edge from its
/// bottom face's visible corners: left `bl`, front `bottom`, right `br`
/// (see [`cube_centre`]).
fn cube_from_bottom(
    bl: Point2<f64>,
    bottom: Point2<f64>,
    br: Point2<f64>,
    up: Vector2<f64>,
) -> Result<(Point2<f64>, f64), String> {
    let across = Vector2::new(-up.y, up.x);
    let (e1, e2) = (bottom - bl, br - bottom);
    let sq = |e: Vector2<f64>| e.dot(&across).powi(2) - e.dot(&up).powi(2);
    let c2 = sq(e1) + sq(e2);
    if c2 <= 0.0 {
        return Err("the bottom edges are too steep for a cube".into());
    }
    let h = c2.sqrt();
    Ok((
        Point2::from((bl.coords + br.coords) / 2.0) + up * (h / 2.0),
        h,
    ))
}

/// A cube in front of another box, whose top face's far edges lie inside
/// the other's silhouette, measured from its lower half alone as
/// [`cube_centre`] does (both vertical sides and both lower sides). The silhouette must cover
/// the cube so found, up to `max_notch_fraction`.
pub fn bottom_face_cube(
    s: &Sampler<'_>,
    runs: &[Run],
    search: &ShapeSearch<'_>,
) -> Result<BoxShape, String> {
    let p = search.params;
    let LowerHalf {
        fits, il, ir, up, ..
    } = lower_half(s, runs, search)?;
    let [l_right, l_left] = &fits[ir + 1..] else {
        return Err(format!("{} lower sides (need two)", fits.len() - ir - 1));
    };
    let corner = |a: &Fit, b: &Fit| {
        a.line
            .intersect(&b.line, MIN_SIN_DIAGONAL)
            .ok_or_else(|| "shallow corner".to_string())
    };
    let bl = corner(l_left, &fits[il])?;
    let bottom = corner(l_right, l_left)?;
    let br = corner(&fits[ir], l_right)?;
    if [bl, bottom, br].into_iter().any(|c| (search.cut)(c)) {
        return Err("a bottom face corner lies on a cut: hidden".into());
    }
    let (centre, height_px) = cube_from_bottom(bl, bottom, br, up)?;
    let lift = up * height_px;
    let hexagon = [
        bl,
        bottom,
        br,
        br + lift,
        bl + (br - bottom) + lift,
        bl + lift,
    ];
    let inside = pixels_inside(runs, &hexagon);
    let missing = 1.0 - inside / polygon_area(&hexagon).max(1.0);
    if missing > p.max_notch_fraction {
        return Err(format!(
            "{:.0} % of the cube its lower half makes is not in the silhouette",
            100.0 * missing
        ));
    }
    let used = [&fits[il], &fits[ir], l_left, l_right];
    Ok(cube_shape(
        Vec::new(),
        (centre, CentreSource::BottomFace),
        up,
        height_px,
        &used,
    ))
}

/// A cube measured from some of its corners: its centre (and how it was
/// found), the image of its vertical and the vertical edge's image length,
/// with the RMS residual of the side fits `used`.
fn cube_shape(
    sides: Vec<Side>,
    (centre, centre_source): (Point2<f64>, CentreSource),
    up: Vector2<f64>,
    height_px: f64,
    used: &[&Fit],
) -> BoxShape {
    let total: usize = used.iter().map(|f| f.points).sum();
    let ss: f64 = used.iter().map(|f| f.rms * f.rms * f.points as f64).sum();
    BoxShape {
        sides,
        centre,
        centre_source,
        polygon_centroid: centre,
        diagonal_centre: None,
        polygon_area_px: 0.0,
        up,
        height_px,
        half_up_px: height_px / 2.0,
        half_down_px: height_px / 2.0,
        height_spread_px: 0.0,
        height_source: HeightSource::Corners,
        scans: 0,
        residual_px: (ss / total.max(1) as f64).sqrt(),
    }
}

/// A cube whose lower part another box in front hides, measured from its
/// top face: the two upper sides meet at the top face's far corner, each
/// meets a visible vertical side at a lateral corner. Under near-affine
/// projection the top face's two edges `e1`, `e2` (equal, perpendicular,
/// horizontal) give the vertical edge's image length: with the components
/// across and along the image of the vertical, `h² = Σ|e⊥|² − Σ|e∥|²`; with
/// one lateral corner hidden, the other edge's direction alone does (the
/// slopes `r = e∥ / e⊥` of two such edges multiply to `−sin²` of the angle
/// the camera looks down). The centre is the lateral corners' midpoint less
/// half the vertical. The silhouette must lie inside the cube so found, up
/// to `max_notch_fraction`.
pub fn top_face_cube(
    s: &Sampler<'_>,
    runs: &[Run],
    search: &ShapeSearch<'_>,
) -> Result<BoxShape, String> {
    let p = search.params;
    let (segs, _) = outline_segments(runs, p, SideReading::default())?;
    let fits = fits_that_fit(s, &segs, search);
    let best = |kind: SideKind| {
        fits.iter()
            .filter(|f| f.kind == kind)
            .max_by_key(|f| f.points)
    };
    let uppers = best_two(&fits, SideKind::Upper);
    let [u0, u1] = uppers.as_slice() else {
        return Err(format!("{} upper sides visible (need two)", uppers.len()));
    };
    let far = u0
        .line
        .intersect(&u1.line, MIN_SIN_DIAGONAL)
        .ok_or("the top face's far corner is too shallow")?;
    let left = best(SideKind::LeftVertical)
        .and_then(|v| Some((v, v.line.intersect(&u0.line, MIN_SIN_HEIGHT)?)));
    let right = best(SideKind::RightVertical)
        .and_then(|v| Some((v, v.line.intersect(&u1.line, MIN_SIN_HEIGHT)?)));
    let seen_corners = [Some(far), left.map(|l| l.1), right.map(|r| r.1)];
    if seen_corners.into_iter().flatten().any(|c| (search.cut)(c)) {
        return Err("a top face corner lies on a cut: hidden".into());
    }
    let up_of = |l: &Line2| if l.dir.y < 0.0 { l.dir } else { -l.dir };
    let up = match (left, right) {
        (Some((a, _)), Some((b, _))) => unit(up_of(&a.line) + up_of(&b.line)),
        (Some((v, _)), None) | (None, Some((v, _))) => unit(up_of(&v.line)),
        (None, None) => return Err("no vertical side meets the top face".into()),
    };
    let across = Vector2::new(-up.y, up.x);
    let parts = |e: Vector2<f64>| (e.dot(&across), e.dot(&up));
    // The top face's edges from the far corner: to the left corner along
    // u0, to the right along u1.
    let (d0, d1) = (unit(-u0.line.dir), unit(u1.line.dir));
    let d0 = if d0.dot(&across) > 0.0 { -d0 } else { d0 };
    let d1 = if d1.dot(&across) < 0.0 { -d1 } else { d1 };
    let (tl, tr, height_px) = match (left, right) {
        (Some((_, tl)), Some((_, tr))) => {
            let sq = |e: Vector2<f64>| {
                let (a, u) = parts(e);
                a * a - u * u
            };
            let h2 = sq(tl - far) + sq(tr - far);
            if h2 <= 0.0 {
                return Err("the top edges are too flat for a cube".into());
            }
            (tl, tr, h2.sqrt())
        }
        (Some((_, seen)), None) | (None, Some((_, seen))) => {
            let (e, other) = if left.is_some() {
                (seen - far, d1)
            } else {
                (seen - far, d0)
            };
            let ((ea, eu), (oa, ou)) = (parts(e), parts(other));
            if ea.abs() < 1e-9 || oa.abs() < 1e-9 {
                return Err("a top edge runs along the vertical".into());
            }
            // Near a face-on view one edge lies flat and the product vanishes.
            let sin2 = -(eu / ea) * (ou / oa);
            if !(MIN_SIN_HEIGHT.powi(2)..1.0).contains(&sin2) {
                return Err("the top edges are too flat to give the height".into());
            }
            // Edge e = s a (cos t, sin t sin f): its length in the plane
            // gives s a, and the other edge has the same.
            let sin_f = sin2.sqrt();
            let tan_t = (eu / ea) / sin_f;
            let sa = ea.abs() * (1.0 + tan_t * tan_t).sqrt();
            // The other edge's image, s a (-sin t, cos t sin f), is this long.
            let len = sa * ((tan_t * tan_t + sin2) / (1.0 + tan_t * tan_t)).sqrt();
            let hidden = far + other * len;
            let h = sa * (1.0 - sin2).sqrt();
            if left.is_some() {
                (seen, hidden, h)
            } else {
                (hidden, seen, h)
            }
        }
        (None, None) => unreachable!("handled above"),
    };
    let top = Point2::from((tl.coords + tr.coords) / 2.0);
    let centre = top - up * (height_px / 2.0);
    let down = -up * height_px;
    let hexagon = [far, tr, tr + down, top + (top - far) + down, tl + down, tl];
    let inside = pixels_inside(runs, &hexagon);
    let blob = runs.iter().map(Run::len).sum::<usize>() as f64;
    let outside = 1.0 - inside / blob.max(1.0);
    if outside > p.max_notch_fraction {
        return Err(format!(
            "{:.0} % of the silhouette lies outside the cube its top face makes",
            100.0 * outside
        ));
    }
    let side = |f: &Fit, start: Point2<f64>, end: Point2<f64>| Side {
        kind: f.kind,
        line: f.line.into(),
        start,
        end,
        edge_points: f.points,
        rms_px: f.rms,
    };
    let used: Vec<&Fit> = [Some(*u0), Some(*u1), left.map(|l| l.0), right.map(|r| r.0)]
        .into_iter()
        .flatten()
        .collect();
    Ok(cube_shape(
        vec![side(u0, tl, far), side(u1, far, tr)],
        (centre, CentreSource::TopFace),
        up,
        height_px,
        &used,
    ))
}

/// Measures the box silhouette made of `runs` in the image behind `s`.
/// When part of it is hidden (`search.occluded`) and the full measurement
/// fails, a partial one: see `analyse_partial`.
pub fn analyse(
    s: &Sampler<'_>,
    runs: &[Run],
    search: &ShapeSearch<'_>,
) -> Result<BoxShape, String> {
    match analyse_full(s, runs, search) {
        Err(e) if search.occluded => {
            analyse_partial(s, runs, search).map_err(|e2| format!("{e}; as partly hidden: {e2}"))
        }
        r => r,
    }
}

/// A held box whose vertical sides the fingers hide, measured along one
/// profile through `on_axis` in the direction `up` (the image of the
/// vertical there). `on_axis` is a point on the image of the box's vertical
/// axis (the fingertip pads' midpoint: the pads are centred on the block
/// across, but a grasp can hold it above or below its centre). From its
/// bottom edge to the step up into its top face is its height; the centre is
/// midway between the silhouette's two ends on the profile (a box's
/// silhouette is centrally symmetric about the image of its centre).
/// Returns the shape with no sides.
pub fn column_box(
    s: &Sampler<'_>,
    on_axis: Point2<f64>,
    up: Vector2<f64>,
    search: &ShapeSearch<'_>,
) -> Result<BoxShape, String> {
    let p = search.params;
    let thr = f64::from(search.threshold);
    // The silhouette's ends along the profile: walk out to the background,
    // then find the edge sub-pixel.
    let end = |dir: Vector2<f64>| -> Option<f64> {
        let mut t = 0.0;
        while s.at(on_axis + dir * t)? > thr {
            t += SCAN_STEP;
            if t > 500.0 {
                return None;
            }
        }
        let edge = EdgeSearch::new(p.edge_search_half_width_px, 0.5 * search.contrast);
        let e = edge_crossing(s, on_axis + dir * t, dir, &edge)?;
        Some((e - on_axis).dot(&dir))
    };
    let (Some(down), Some(top)) = (end(-up), end(up)) else {
        return Err("the profile through the centre leaves the image".into());
    };
    let crossing = scan_height(s, on_axis, up, -down, top, search).ok_or_else(|| {
        "no step up into the top face on the profile through the centre".to_string()
    })?;
    let height_px = crossing + down;
    let centre = on_axis + up * ((top - down) / 2.0);
    // One height profile, no side fits.
    Ok(BoxShape {
        height_source: HeightSource::TopFace,
        scans: 1,
        ..cube_shape(Vec::new(), (centre, CentreSource::Pads), up, height_px, &[])
    })
}

/// The shape of a held block known only by its convex hull `hull` (see
/// [`CentreSource::Hull`]): the centre and nothing else.
pub fn hull_box(hull: &[Point2<f64>]) -> Option<BoxShape> {
    let centre = polygon_centroid(hull)?;
    Some(BoxShape {
        sides: Vec::new(),
        centre,
        centre_source: CentreSource::Hull,
        polygon_centroid: centre,
        diagonal_centre: None,
        polygon_area_px: signed_area2(hull).abs() / 2.0,
        up: Vector2::new(0.0, -1.0),
        height_px: 0.0,
        half_up_px: 0.0,
        half_down_px: 0.0,
        height_spread_px: 0.0,
        height_source: HeightSource::Corners,
        scans: 0,
        residual_px: 0.0,
    })
}

/// A box silhouette of which a finger hides one vertical side (or more):
/// the centre is the midpoint of the top and bottom vertices (where the two
/// upper sides meet and where the two lower sides meet: opposite corners of
/// the box, so the midpoint is the centre's image under affine projection,
/// a few tenths of a pixel off under perspective); the vertical and the
/// height come from a visible vertical side between its corners.
fn analyse_partial(
    s: &Sampler<'_>,
    runs: &[Run],
    search: &ShapeSearch<'_>,
) -> Result<BoxShape, String> {
    let p = search.params;
    let (segs, outline) = outline_segments(runs, p, SideReading::default())?;
    let fits = fits_that_fit(s, &segs, search);
    let uppers = best_two(&fits, SideKind::Upper);
    let lowers = best_two(&fits, SideKind::Lower);
    let ([u0, u1], [l0, l1]) = (uppers.as_slice(), lowers.as_slice()) else {
        return Err(format!(
            "{} upper and {} lower sides visible (need two each)",
            uppers.len(),
            lowers.len()
        ));
    };
    let meet = |a: &Fit, b: &Fit, min_sin: f64| a.line.intersect(&b.line, min_sin);
    let (Some(top), Some(bottom)) = (
        meet(u0, u1, MIN_SIN_DIAGONAL),
        meet(l0, l1, MIN_SIN_DIAGONAL),
    ) else {
        return Err("the top or bottom vertex is too shallow".into());
    };
    for c in [top, bottom] {
        let d = distance_to_outline(c, &outline);
        if d > OCCLUDED_CORNER_SHIFT_PX {
            return Err(format!("a vertex is {d:.1} px off the outline: not a box"));
        }
    }
    let centre = Point2::from((top.coords + bottom.coords) / 2.0);
    // A vertical side with clear corners: the left one runs from the last
    // lower side to the first upper side, the right one from the last upper
    // side to the first lower side.
    let mut best: Option<(usize, f64, Point2<f64>, Point2<f64>)> = None;
    for v in fits
        .iter()
        .filter(|f| matches!(f.kind, SideKind::LeftVertical | SideKind::RightVertical))
    {
        let (below, above) = if v.kind == SideKind::LeftVertical {
            (*l1, *u0)
        } else {
            (*l0, *u1)
        };
        let (Some(b), Some(t)) = (
            meet(v, below, MIN_SIN_HEIGHT),
            meet(v, above, MIN_SIN_HEIGHT),
        ) else {
            continue;
        };
        if best.as_ref().is_none_or(|(n, ..)| v.points > *n) {
            best = Some((v.points, (t - b).norm(), t, b));
        }
    }
    let Some((_, height_px, t, b)) = best else {
        return Err("no vertical side with clear corners".into());
    };
    if [top, bottom, t, b]
        .into_iter()
        .any(|c| hidden_on_cut(c, distance_to_outline(c, &outline), search))
    {
        return Err("a corner lies on a cut: hidden".into());
    }
    // The box these corners make must be the silhouette, up to what a
    // finger may hide: lines of a pad or of a finger's cut can meet in
    // corners of a box that is not there.
    let hexagon = [top, top + (bottom - b), top + (bottom - t), bottom, b, t];
    let (inside, area) = (pixels_inside(runs, &hexagon), polygon_area(&hexagon));
    let blob = runs.iter().map(Run::len).sum::<usize>() as f64;
    let missing = 1.0 - (inside / area.max(1.0)).min(inside / blob.max(1.0));
    if missing > p.max_notch_fraction {
        return Err(format!(
            "the box the side lines make and the silhouette differ by {:.0} % (more than max_notch_fraction {})",
            100.0 * missing,
            p.max_notch_fraction
        ));
    }
    let up = unit(t - b);
    let upper_segs: Vec<&Segment> = segs.iter().filter(|g| g.kind == SideKind::Upper).collect();
    let sides: Vec<Side> = [*u0, *u1]
        .iter()
        .enumerate()
        .map(|(k, f)| {
            // The upper sides run from their outline ends to the top vertex.
            let far = upper_segs
                .get(k)
                .map_or(top, |g| f.line.project(if k == 0 { g.a } else { g.b }));
            let (start, end) = if k == 0 { (far, top) } else { (top, far) };
            Side {
                kind: f.kind,
                line: f.line.into(),
                start,
                end,
                edge_points: f.points,
                rms_px: f.rms,
            }
        })
        .collect();
    let all: Vec<&Fit> = fits.iter().collect();
    Ok(cube_shape(
        sides,
        (centre, CentreSource::TopBottom),
        up,
        height_px,
        &all,
    ))
}

/// The fits of every segment that can be fitted (a side hidden or cut is left out).
fn fits_that_fit(s: &Sampler<'_>, segs: &[Segment], search: &ShapeSearch<'_>) -> Vec<Fit> {
    (0..segs.len())
        .filter_map(|k| fit_segment(s, segs, k, search).ok())
        .flatten()
        .collect()
}

/// The two best-supported sides of a chain (`kind`), in outline order.
fn best_two(fits: &[Fit], kind: SideKind) -> Vec<&Fit> {
    let mut v: Vec<(usize, &Fit)> = (fits.iter().enumerate())
        .filter(|(_, f)| f.kind == kind)
        .collect();
    v.sort_by_key(|(_, f)| std::cmp::Reverse(f.points));
    v.truncate(2);
    v.sort_by_key(|(k, _)| *k);
    v.into_iter().map(|(_, f)| f).collect()
}

/// How many pixels of `runs` have their centre inside the convex polygon `poly`.
fn pixels_inside(runs: &[Run], poly: &[Point2<f64>]) -> f64 {
    let n = poly.len();
    let sign = signed_area2(poly).signum();
    let inside = |x: f64, y: f64| {
        (0..n).all(|k| {
            let (a, b) = (poly[k], poly[(k + 1) % n]);
            sign * ((b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x)) >= 0.0
        })
    };
    let mut count = 0usize;
    for r in runs {
        let y = f64::from(r.y) + 0.5;
        count += (r.x0..r.x1)
            .filter(|&x| inside(f64::from(x) + 0.5, y))
            .count();
    }
    count as f64
}

fn analyse_full(
    s: &Sampler<'_>,
    runs: &[Run],
    search: &ShapeSearch<'_>,
) -> Result<BoxShape, String> {
    let p = search.params;
    let Outline { fits, corners } = fit_outline(s, runs, search)?;
    let centroid =
        polygon_centroid(&corners).ok_or_else(|| "side lines enclose no area".to_string())?;
    let area = polygon_area(&corners);
    let n = fits.len();
    let find = |kind: SideKind| fits.iter().position(|f| f.kind == kind);
    let (Some(il), Some(ir)) = (find(SideKind::LeftVertical), find(SideKind::RightVertical)) else {
        return Err("a vertical side was lost".into());
    };
    let up_of = |l: &Line2| if l.dir.y < 0.0 { l.dir } else { -l.dir };
    let (ul, ur) = (up_of(&fits[il].line), up_of(&fits[ir].line));
    let mean_up = unit(ul + ur);
    let diagonal_centre = diagonal_centre(&corners);
    let provisional = diagonal_centre.unwrap_or(centroid);

    // Height from profiles up to the top face's edge, across the width
    // between the vertical sides (at the centre's height).
    let pl = fits[il].line.project(provisional);
    let pr = fits[ir].line.project(provisional);
    let across = pr - pl;
    let width = across.norm();
    // Profiles keep clear of the blur of the vertical sides and of the edge
    // between the two side faces.
    let margin = p.edge_clearance_px + SIDE_CLEARANCE_PX;
    // Where the two side faces meet: above the corner between the lower sides.
    let kink = (0..n)
        .find(|&k| fits[k].kind == SideKind::Lower && fits[(k + n - 1) % n].kind == SideKind::Lower)
        .map(|k| ((corners[k] - pl).dot(&across) / (width * width)).clamp(0.0, 1.0));
    let tk = kink.unwrap_or(2.0);
    // Crossings into the top face, per side face (left of the kink, right of it).
    let mut crossings: [Vec<Point2<f64>>; 2] = [Vec::new(), Vec::new()];
    if width > 2.0 * margin {
        let mut t = margin / width;
        while t <= 1.0 - margin / width {
            let b = pl + across * t;
            let u = unit(ul * (1.0 - t) + ur * t);
            let here = t;
            t += p.scan_spacing_px / width;
            if ((here - tk) * width).abs() < margin {
                continue;
            }
            let Some((s_bot, k_bot, s_top, k_top)) = clip(b, u, &corners) else {
                continue;
            };
            if fits[k_bot].kind != SideKind::Lower || fits[k_top].kind != SideKind::Upper {
                continue;
            }
            if let Some(sc) = scan_height(s, b, u, s_bot, s_top, search) {
                crossings[usize::from(here >= tk)].push(b + u * sc);
            }
        }
    }
    // The top face's lower edge over each side face, and the lower side below it.
    let lower_left = &fits[(il + n - 1) % n];
    let lower_right = &fits[(ir + 1) % n];
    let mut internal: [Option<crate::edges::LineFit>; 2] = [None, None];
    for f in 0..2 {
        if crossings[f].len() >= MIN_FACE_SCANS {
            internal[f] = fit_line_consensus(&crossings[f], p.line_inlier_px, p.outlier_sigma)
                .filter(|l| l.inliers.len() >= MIN_FACE_SCANS);
        }
    }
    let lower_lines = [lower_left, lower_right];
    // Height along the profile at `t` between face `f`'s lower side and top-face edge.
    // One side face (no kink): its top-face edge serves both ends.
    let faces = if kink.is_some() { 2 } else { 1 };
    let height_at = |f: usize, t: f64| -> Option<f64> {
        let f = f.min(faces - 1);
        let line = internal[f].as_ref()?;
        let lower = lower_lines[f];
        if lower.kind != SideKind::Lower {
            return None;
        }
        let scan = Line2 {
            point: pl + across * t,
            dir: unit(ul * (1.0 - t) + ur * t),
        };
        let top = scan.intersect(&line.line, MIN_SIN_FACE_EDGE)?;
        let bottom = scan.intersect(&lower.line, MIN_SIN_HEIGHT)?;
        Some((top - bottom).dot(&scan.dir))
    };
    let kink_t = kink.unwrap_or(0.5);
    // The vertical side's own corners with its neighbours, when these are
    // the top face's far edge and the bottom face's near edge.
    let corner_height = |k: usize| -> Option<f64> {
        let (prev, next) = (&fits[(k + n - 1) % n], &fits[(k + 1) % n]);
        let want = if k == il {
            (SideKind::Lower, SideKind::Upper)
        } else {
            (SideKind::Upper, SideKind::Lower)
        };
        let clear =
            sin_between(&prev.line, &fits[k].line).min(sin_between(&fits[k].line, &next.line));
        ((prev.kind, next.kind) == want && clear >= MIN_SIN_NARROW)
            .then(|| (corners[(k + 1) % n] - corners[k]).norm())
    };
    let end_height = |f: usize| -> Option<f64> {
        let t = if f == 0 { 0.0 } else { 1.0 };
        // A side face too narrow for profiles is seen nearly edge on: its
        // lateral edge is the vertical side between its corners (the top one
        // is clear, the bottom one shallow but usable); so is one whose top
        // edge is too steep for them (it crosses them at a shallow angle).
        // Failing that, the other face's height at the edge between the faces.
        height_at(f, t)
            .or_else(|| corner_height(if f == 0 { il } else { ir }))
            .or_else(|| height_at(1 - f, kink_t))
    };
    let ends = [end_height(0), end_height(1)];
    let fitted = match (ends[0], ends[1]) {
        (Some(a), Some(b)) => {
            let used: usize = internal.iter().flatten().map(|l| l.inliers.len()).sum();
            let spread = internal.iter().flatten().map(|l| l.rms).fold(0.0, f64::max);
            Some((0.5 * (a + b), spread, used))
        }
        _ => None,
    };
    let (height_px, height_spread_px, height_source, scans) = match fitted {
        Some((h, sd, used)) if used >= p.min_scans => (h, sd, HeightSource::TopFace, used),
        _ => {
            // The vertical sides' corners, where their neighbours meet them clearly.
            let mut best: Option<(f64, f64)> = None; // (conditioning, length)
            for k in [il, ir] {
                let (prev, next) = (&fits[(k + n - 1) % n].line, &fits[(k + 1) % n].line);
                let cond = sin_between(prev, &fits[k].line).min(sin_between(&fits[k].line, next));
                let len = (corners[(k + 1) % n] - corners[k]).norm();
                if best.is_none_or(|(c, _)| cond > c) {
                    best = Some((cond, len));
                }
            }
            let Some((cond, len)) = best else {
                return Err("height not measurable".into());
            };
            if cond < MIN_SIN_HEIGHT {
                return Err(format!(
                    "height not measurable: {} steps up into the top face, and the vertical sides' corners are too shallow",
                    crossings[0].len() + crossings[1].len()
                ));
            }
            (len, 0.0, HeightSource::Corners, 0)
        }
    };
    if height_px.is_nan() || height_px <= 0.0 {
        // A step into the top face below its bottom edge: not a box.
        return Err(format!("height {height_px:.1} px: not a box"));
    }
    // Without clear diagonals: the midpoint of the two lateral vertical
    // edges (diagonally opposite edges of the box), each located from its
    // clearer corner and its height.
    let (centre, centre_source) = match diagonal_centre {
        Some(c) => (c, CentreSource::Diagonals),
        None => {
            // A chain of one side may have lost a short side into a
            // vertical one (near face-on), which moves that vertical side's
            // corner on it; a chain of two has not.
            let count = |kind: SideKind| fits.iter().filter(|f| f.kind == kind).count();
            let (uppers, lowers) = (count(SideKind::Upper), count(SideKind::Lower));
            let corner_sin = |k: usize| sin_between(&fits[(k + n - 1) % n].line, &fits[k].line);
            let mid = |k: usize, h: f64| {
                let up_k = up_of(&fits[k].line);
                // Left side: corner k is its bottom; right side: its top.
                let (bottom, top) = if k == il {
                    (k, (k + 1) % n)
                } else {
                    ((k + 1) % n, k)
                };
                let use_top = match (uppers >= 2, lowers >= 2) {
                    (true, false) => true,
                    (false, _) => false,
                    (true, true) => corner_sin(top) >= corner_sin(bottom),
                };
                if use_top {
                    corners[top] - up_k * (h / 2.0)
                } else {
                    corners[bottom] + up_k * (h / 2.0)
                }
            };
            let hl = ends[0].unwrap_or(height_px);
            let hr = ends[1].unwrap_or(height_px);
            let c = Point2::from((mid(il, hl).coords + mid(ir, hr).coords) / 2.0);
            (c, CentreSource::VerticalEdges)
        }
    };
    // The verticals' vanishing point: the image of the box's vertical
    // through its centre runs to it, and the centre's image is the harmonic
    // conjugate of it with respect to the top and bottom face centres.
    let vanishing = fits[il].line.intersect(&fits[ir].line, 1e-9);
    let (up, half_up_px, half_down_px) = match vanishing {
        Some(v) if (v - centre).norm() > 2.0 * height_px => {
            let toward = unit(centre - v);
            let up = if toward.dot(&mean_up) < 0.0 {
                -toward
            } else {
                toward
            };
            let s_v = (v - centre).dot(&up);
            let delta =
                (height_px * height_px / (4.0 * s_v)).clamp(-0.05 * height_px, 0.05 * height_px);
            (up, height_px / 2.0 - delta, height_px / 2.0 + delta)
        }
        _ => (mean_up, height_px / 2.0, height_px / 2.0),
    };
    let total: usize = fits.iter().map(|f| f.points).sum();
    let ss: f64 = fits.iter().map(|f| f.rms * f.rms * f.points as f64).sum();
    let residual_px = (ss / total.max(1) as f64).sqrt();
    let sides = fits
        .iter()
        .enumerate()
        .map(|(k, f)| Side {
            kind: f.kind,
            line: f.line.into(),
            start: corners[k],
            end: corners[(k + 1) % n],
            edge_points: f.points,
            rms_px: f.rms,
        })
        .collect();
    Ok(BoxShape {
        sides,
        centre,
        centre_source,
        polygon_centroid: centroid,
        diagonal_centre,
        polygon_area_px: area,
        up,
        height_px,
        half_up_px,
        half_down_px,
        height_spread_px,
        height_source,
        scans,
        residual_px,
    })
}

/// Smallest sine of a corner angle for the diagonals to locate the centre.
const MIN_SIN_DIAGONAL: f64 = 0.2;

/// The point nearest (least squares) to the lines joining opposite corners
/// of a hexagon or quadrilateral (or a pentagon: a hexagon that lost a
/// corner): the images of the box's space diagonals, which meet at the image
/// of its centre under any perspective. Only diagonals between clear corners
/// count (near a face-on view one pair of opposite corners is shallow);
/// `None` for other polygons or when fewer than two diagonals are clear.
fn diagonal_centre(corners: &[Point2<f64>]) -> Option<Point2<f64>> {
    let n = corners.len();
    let sine = |k: usize| {
        let (a, b, c) = (corners[(k + n - 1) % n], corners[k], corners[(k + 1) % n]);
        let (d0, d1) = (unit(b - a), unit(c - b));
        d0.perp(&d1).abs()
    };
    let clear: Vec<bool> = (0..n).map(|k| sine(k) >= MIN_SIN_DIAGONAL).collect();
    let pairs: Vec<(usize, usize)> = match n {
        4 | 6 => (0..n / 2).map(|k| (k, k + n / 2)).collect(),
        5 => {
            // A hexagon that lost a corner near a face-on view: a short side
            // merged into a vertical one. By central symmetry its opposite
            // short side is still there, making the shallowest corner; the
            // lost corner is opposite that. With the shallowest as p0 the
            // hexagon is p0 p1 p2 (lost) p3 p4: diagonals p1-p3 and p2-p4.
            let p0 = (0..n).min_by(|&a, &b| sine(a).total_cmp(&sine(b)))?;
            let at = |i: usize| (p0 + i) % n;
            vec![(at(1), at(3)), (at(2), at(4))]
        }
        _ => return None,
    };
    let (mut m, mut r) = (nalgebra::Matrix2::<f64>::zeros(), Vector2::zeros());
    let mut used = 0;
    for (i, j) in pairs {
        if !(clear[i] && clear[j]) {
            continue;
        }
        let (a, b) = (corners[i], corners[j]);
        let d = unit(b - a);
        let nn = Vector2::new(-d.y, d.x);
        let w = nn * nn.transpose();
        m += w;
        r += w * a.coords;
        used += 1;
    }
    if used < 2 {
        return None;
    }
    let x = m.try_inverse()? * r;
    Some(Point2::from(x))
}
