//! Which corner of each triangle is its apex, and which way it points.
//!
//! Any corner of a triangle can be read as its apex: that choice fixes the
//! apex axis (from the middle of the opposite side through the corner), so
//! whether it points down (hand) or up (target) and how far it is tilted from
//! the image vertical. A rolled camera tilts every axis by the same angle,
//! perspective by up to about 25 degrees more, so tilts up to
//! `max_axis_tilt_deg` (55 by default) must be accepted. Over that range the
//! tilt alone cannot decide: a triangle with a 50 degree apex, pointing up
//! and tilted 50 degrees, read from a base corner is a triangle pointing down
//! tilted about -5 degrees; an equilateral one looks the same rotated by
//! 60 degrees. Nor can the shape alone: a camera 40 degrees to the side and
//! 30 degrees down shears a 53 degree isosceles triangle so much that one leg
//! is shorter than the base and a base corner has the two most nearly equal
//! sides. So every reading gets a cost from several cues, and the readings of
//! all triangles in the image are chosen together:
//!
//! * shape: a base shorter than both legs (apex angle below 60 degrees, as
//!   both triangles have) is rewarded; a longer base is not penalised, so
//!   wide or sheared triangles fall back on the other cues;
//! * tilt: a weak preference for small tilts (a camera is usually upright);
//! * the pair, when there is one triangle pointing each way: the same roll
//!   for both (tilts within a few degrees), the hand not larger than the
//!   target nor much smaller (apex axes within a factor of 2), the hand's
//!   centroid above the target's in the frame of that
//!   roll (the hand's triangle hangs above the table the target stands on),
//!   and, when the triangles nearly touch, their apexes being the nearest
//!   corners (tips meet tips);
//! * the camera's roll as the last frames read it: a pair whose roll
//!   differs from it by more than perspective explains pays (reading the
//!   pair the other way round turns the roll by 40-65 degrees);
//! * where the target was last seen: the target stands still, so a
//!   triangle whose corners lie where the target's were is the target, and
//!   a reading that makes it anything else (the hand, when the pair is read
//!   the other way round) pays as much as a scene without a pair; after a
//!   knocked camera, or with the hand over the target, no triangle lies
//!   there and the cue is silent;
//! * a scene with two or more triangles but no pair pays a fixed penalty;
//! * which triangles are the hand and the target is part of the reading:
//!   any triangle pointing down may be the hand, any pointing up the
//!   target, the pair's cues deciding between them (a distractor larger
//!   than the plates takes no role they reject, a fragment far smaller
//!   than its partner pays the size cue); triangles cut out of something
//!   else at a higher grey level take a role only when no triangle whole
//!   at the detection level can; triangles
//!   outside the pair are distractors and take their own best reading
//!   (clutter lies at any angle: it need not share the camera's roll).
//!
//! The pair cues carry most of the weight: reading both triangles the other
//! way round turns the estimated roll by 40-65 degrees, which moves the
//! hand from above the target to beside or below it. A part of a merged
//! hourglass has a single reading: its apex is the corner at the waist.
//!
//! The weights were set by simulating corner sets of synthetic scenes (hand
//! 35-60 px wide, target 45-80 px, apex angles 30-77 degrees, skewed bases,
//! oblique-view shear) rolled by up to 50 degrees, and checked end to end by
//! the crate tests: with the hand above, diagonal to or touching the target,
//! no reading is wrong. With the hand level beside the target the layout cue
//! is weak: up to 25 degrees of roll no reading is wrong; up to 50 degrees
//! (test `survey_level_beside_at_large_roll`) generator shapes gave 0 wrong
//! and 4 ambiguous readings in 500 scenes, sheared plates with independent
//! sizes 13 wrong and 21 ambiguous (2 wrong and 10 ambiguous with the hand
//! 0.72-0.88 times as wide as the target, as in the rig).
//!
//! Readings are chosen without the tilt limit, which is applied afterwards:
//! a triangle whose best reading is tilted too far is rejected instead of
//! being read the other way round. The cost gap to the best reading that
//! takes another hand or target triangle or apex is reported as a margin.
//! When tracking, of the readings within `min_orientation_margin` of the
//! best, the one whose tips are clearly nearest where they were last seen
//! is taken (a second hand-like triangle beside the first is then no doubt).

use crate::params::TriangleTipParams;
use crate::triangles::{Pointing, Rejection, TriangleCandidate, TriangleShape};
use nalgebra::{Point2, Vector2};

/// Cost per unit of `ln(base / shorter leg)` below 0.
const W_BASE: f64 = 2.0;
/// Cost per 50 degrees of tilt of each triangle.
const W_TILT: f64 = 0.6;
/// Cost per 50 degrees of tilt difference (beyond [`ROLL_SLACK_DEG`]) from the pair's roll.
const W_ROLL: f64 = 2.0;
/// Tilt difference between triangles that perspective alone explains, degrees.
const ROLL_SLACK_DEG: f64 = 5.0;
/// Cost per unit of `ln(hand area / target area)` above 0.
const W_SIZE: f64 = 2.0;
/// The hand's and the target's apex axes may differ by this factor at no
/// cost: the rig's hand plate is 0.72-0.88 times the target's, and from
/// the start over the target to the goal the ratio of their distances from
/// a camera stays within about 0.7-1.4.
const MAX_AXIS_RATIO: f64 = 2.0;
/// Cost per unit of shortfall of the hand's elevation over the target.
const W_LAYOUT: f64 = 8.0;
/// Sine of the smallest elevation (in the roll's frame) of the hand's
/// centroid over the target's that costs nothing.
const MIN_ELEVATION_SIN: f64 = 0.4;
/// Cost per 20 px by which the apexes of nearly touching triangles are
/// farther apart than their nearest corners.
const W_TIPS: f64 = 1.0;
/// Triangles whose corners come this close are nearly touching (px).
const TOUCH_PX: f64 = 15.0;
/// Cost of a scene with two or more triangles but none pointing one of the ways.
const MISSING_PAIR: f64 = 4.0;
/// Cost per 50 degrees by which a pair's roll differs from the last frame's
/// beyond [`ROLL_DRIFT_DEG`]. The camera's roll is the camera's: between
/// frames only perspective moves the pair's (the hand's tilt changes as it
/// crosses the view), while reading the pair the other way round turns it
/// by 40-65 degrees. Where the hand is level beside the target and
/// perspective makes both triangles nearly equilateral, the shape and
/// layout cues can favour that swap; the roll the last frames showed does
/// not. Weak enough that the other cues still win after a camera knocked
/// 30 degrees round (0.75 against the true reading there).
const W_ROLL_PRIOR: f64 = 2.5;
/// A pair's roll may differ this much from the last frame's at no cost
/// (degrees): half the hand's change of tilt across the view.
const ROLL_DRIFT_DEG: f64 = 15.0;
/// Cost of a reading that does not take the triangle lying where the
/// target was last seen as the target, with the apex it had: as much as a
/// scene without a pair ([`MISSING_PAIR`]). The target stands still, so
/// between frames its corners stay put unless the camera moves; reading the
/// pair the other way round makes the target's triangle the hand.
const W_TARGET_MOVED: f64 = MISSING_PAIR;
/// The target's corners lie where they were last seen when each is within
/// this fraction of its apex axis of its place (4-8 px on the rig's
/// plates): polygon corners have pixel accuracy, while a knocked camera or
/// the hand overlapping the target moves them further, and then the cue is
/// not used.
const STILL_FRACTION: f64 = 0.1;
/// Of doubtful readings, the one whose tips are nearest where they were last
/// seen is taken when nearer than this fraction of the next one's distance.
const NEAREST_RATIO: f64 = 0.5;
/// Largest number of triangles whose readings are chosen jointly (3^n
/// combinations); beyond it each triangle takes its own best reading.
const MAX_JOINT: usize = 6;

/// One reading of a triangle: which corner is the apex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Index of the apex among the shape's corners.
    pub apex: usize,
    /// Which way it then points.
    pub pointing: Pointing,
    /// Signed tilt of its axis from the image vertical, degrees (see
    /// [`TriangleCandidate::tilt_deg`]).
    pub tilt_deg: f64,
    /// Cost of the reading on its own (shape and tilt).
    pub cost: f64,
}

/// Signed angle (degrees) from the image vertical, in the direction the axis
/// points, to `axis`; and that direction.
fn tilt_of(axis: Vector2<f64>) -> (Pointing, f64) {
    let (pointing, reference) = if axis.y >= 0.0 {
        (Pointing::Down, Vector2::new(0.0, 1.0))
    } else {
        (Pointing::Up, Vector2::new(0.0, -1.0))
    };
    let cross = reference.x * axis.y - reference.y * axis.x;
    (pointing, cross.atan2(reference.dot(&axis)).to_degrees())
}

/// The reading of `corners` with corner `k` as the apex.
pub fn reading(corners: &[Point2<f64>; 3], k: usize) -> Reading {
    let (a, b, c) = (corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]);
    let axis = a - Point2::from((b.coords + c.coords) * 0.5);
    let (pointing, tilt_deg) = tilt_of(axis);
    let shorter_leg = (b - a).norm().min((c - a).norm()).max(1e-9);
    let base = (b - c).norm().max(1e-9);
    let shape = W_BASE * (base / shorter_leg).ln().min(0.0);
    Reading {
        apex: k,
        pointing,
        tilt_deg,
        cost: shape + W_TILT * tilt_deg.abs() / 50.0,
    }
}

/// The possible readings of a shape: all three corners, or only the waist
/// corner of a merged part.
pub fn readings(shape: &TriangleShape) -> Vec<Reading> {
    match shape.waist_corner {
        Some(k) => vec![reading(&shape.corners, k)],
        None => (0..3).map(|k| reading(&shape.corners, k)).collect(),
    }
}

/// Length of a triangle's apex axis as `r` reads it (px), from the apex to
/// the middle of the opposite side.
fn apex_axis(s: &TriangleShape, r: &Reading) -> f64 {
    let k = r.apex;
    let mid = (s.corners[(k + 1) % 3].coords + s.corners[(k + 2) % 3].coords) * 0.5;
    (s.corners[k].coords - mid).norm().max(1e-9)
}

/// Cost of reading `hand` (pointing down) and `target` (pointing up) as the
/// pair, with their chosen readings; and the pair's roll (degrees).
fn pair_cost(hand: (&TriangleShape, &Reading), target: (&TriangleShape, &Reading)) -> (f64, f64) {
    let ((hs, hr), (ts, tr)) = (hand, target);
    let roll = 0.5 * (hr.tilt_deg + tr.tilt_deg);
    let mut cost = W_ROLL * ((hr.tilt_deg - tr.tilt_deg).abs() - ROLL_SLACK_DEG).max(0.0) / 50.0;
    cost += W_SIZE * (hs.area_px as f64 / ts.area_px.max(1) as f64).ln().max(0.0);
    // Plates of about one size at about one distance: apex axes (which a
    // plate turned about the vertical keeps, unlike its width) within a
    // factor MAX_AXIS_RATIO of each other.
    let ratio = (apex_axis(hs, hr) / apex_axis(ts, tr)).ln().abs();
    cost += W_SIZE * (ratio - MAX_AXIS_RATIO.ln()).max(0.0);
    let to_target = ts.centroid - hs.centroid;
    if to_target.norm() > 0.0 {
        let roll_rad = roll.to_radians();
        // The image "down" turned by the roll (rotating by `a` adds `a` to tilts).
        let down = Vector2::new(-roll_rad.sin(), roll_rad.cos());
        // Sine of the target's depression below the hand: > 0 as it should be.
        let below = to_target.dot(&down) / to_target.norm();
        cost += W_LAYOUT * (MIN_ELEVATION_SIN - below).max(0.0);
    }
    let nearest = hs
        .corners
        .iter()
        .flat_map(|p| ts.corners.iter().map(move |q| (p - q).norm()))
        .fold(f64::INFINITY, f64::min);
    if nearest < TOUCH_PX {
        let apexes = (hs.corners[hr.apex] - ts.corners[tr.apex]).norm();
        cost += W_TIPS * (apexes - nearest) / 20.0;
    }
    (cost, roll)
}

/// Which triangles (shape index, apex corner) a scene reading takes for the
/// hand and the target.
type PairKey = (Option<(usize, usize)>, Option<(usize, usize)>);

/// One way of reading the whole scene: a reading per shape and which shapes
/// are the hand and the target.
struct SceneReading {
    cost: f64,
    /// Index into the reading combinations.
    combo: usize,
    hand: Option<usize>,
    target: Option<usize>,
    roll: Option<f64>,
}

impl SceneReading {
    fn key(&self, combos: &[Vec<Reading>]) -> PairKey {
        let pick = &combos[self.combo];
        (
            self.hand.map(|i| (i, pick[i].apex)),
            self.target.map(|i| (i, pick[i].apex)),
        )
    }
}

/// What earlier frames showed, which the readings of the next are weighed
/// against.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LastSeen {
    /// The hand's and the target's tips where they were last found: of
    /// doubtful readings, the one whose tips are clearly nearest these is
    /// taken, and a reading whose target tip is far from the last one pays
    /// (`W_TARGET_MOVED`).
    pub tips: [Option<Point2<f64>>; 2],
    /// The pair's roll as last read (degrees): a reading that turns it far
    /// more than perspective can pays for it (`W_ROLL_PRIOR`).
    pub roll_deg: Option<f64>,
    /// The target's corners where it was last found, apex first: a
    /// triangle still lying there is the target (`W_TARGET_MOVED`).
    pub target: Option<[Point2<f64>; 3]>,
}

/// The shape and apex corner lying where the target's corners were `seen`
/// (apex first), each corner within [`STILL_FRACTION`] of the apex axis.
fn still_target(shapes: &[TriangleShape], seen: &[Point2<f64>; 3]) -> Option<(usize, usize)> {
    let mid = (seen[1].coords + seen[2].coords) * 0.5;
    let axis = (seen[0].coords - mid).norm();
    let mut best: Option<(f64, usize, usize)> = None;
    for (i, shape) in shapes.iter().enumerate() {
        for k in 0..3 {
            let c = |j: usize| shape.corners[(k + j) % 3];
            let apex = (c(0) - seen[0]).norm();
            // The base corners in either order.
            let base = ((c(1) - seen[1]).norm().max((c(2) - seen[2]).norm()))
                .min((c(1) - seen[2]).norm().max((c(2) - seen[1]).norm()));
            let d = apex.max(base);
            if best.is_none_or(|(b, _, _)| d < b) {
                best = Some((d, i, k));
            }
        }
    }
    best.filter(|&(d, _, _)| d <= STILL_FRACTION * axis)
        .map(|(_, i, k)| (i, k))
}

/// Every way to read `pick` as a scene: the hand is any triangle read
/// pointing down (none only when no triangle points down), the target any
/// one pointing up; the pair's cues decide between them, and a roll far
/// from the last one read costs, as does a reading that does not take the
/// `still` target (shape, apex corner) as the target.
fn scene_readings(
    shapes: &[TriangleShape],
    pick: &[Reading],
    combo: usize,
    last: &LastSeen,
    still: Option<(usize, usize)>,
    out: &mut Vec<SceneReading>,
) {
    let own: f64 = pick.iter().map(|r| r.cost).sum();
    // A reading that does not take the still target as the target pays.
    let moved = |t: Option<usize>| match still {
        Some((i, k)) if t == Some(i) && pick[i].apex == k => 0.0,
        Some(_) => W_TARGET_MOVED,
        None => 0.0,
    };
    // The triangles that may take a role.
    let eligible = |want| -> Vec<Option<usize>> {
        let mut of: Vec<usize> = (0..shapes.len())
            .filter(|&i| pick[i].pointing == want)
            .collect();
        // Triangles whole at the detection level before ones cut out of
        // something else at a higher level.
        if of.iter().any(|&i| !shapes[i].higher_level) {
            of.retain(|&i| !shapes[i].higher_level);
        }
        // Largest first: without a pair to decide, it is the one taken.
        of.sort_by_key(|&i| std::cmp::Reverse(shapes[i].area_px));
        if of.is_empty() {
            vec![None]
        } else {
            of.into_iter().map(Some).collect()
        }
    };
    for &hand in &eligible(Pointing::Down) {
        for &target in &eligible(Pointing::Up) {
            let (Some(h), Some(t)) = (hand, target) else {
                let missing = if shapes.len() >= 2 { MISSING_PAIR } else { 0.0 };
                out.push(SceneReading {
                    cost: own + missing + moved(target),
                    combo,
                    hand,
                    target,
                    roll: None,
                });
                continue;
            };
            let (pair, roll) = pair_cost((&shapes[h], &pick[h]), (&shapes[t], &pick[t]));
            let turned = last.roll_deg.map_or(0.0, |last| {
                W_ROLL_PRIOR * ((roll - last).abs() - ROLL_DRIFT_DEG).max(0.0) / 50.0
            });
            out.push(SceneReading {
                cost: own + pair + turned + moved(Some(t)),
                combo,
                hand,
                target,
                roll: Some(roll),
            });
        }
    }
}

/// The outcome of [`orient`].
#[derive(Debug, Clone, PartialEq)]
pub struct Orientation {
    /// Triangles with their apex chosen and tilted no more than allowed.
    pub candidates: Vec<TriangleCandidate>,
    /// Index in `candidates` of the hand's triangle, if the chosen reading
    /// has one within the tilt limit.
    pub hand: Option<usize>,
    /// Index in `candidates` of the target's triangle, likewise.
    pub target: Option<usize>,
    /// Triangles rejected for their tilt.
    pub rejected: Vec<Rejection>,
    /// Common tilt of the hand-target pair (camera roll plus perspective), degrees.
    pub roll_deg: Option<f64>,
    /// Cost gap between the chosen scene reading and the best one that takes
    /// another hand or target triangle or apex; small means a doubtful choice.
    pub margin: Option<f64>,
    /// Whether the choice between doubtful readings went to the one whose
    /// tips are clearly nearest where they were last seen.
    pub tracked: bool,
}

/// Chooses the apex of every shape and which are the hand and the target
/// jointly (see the module documentation), and rejects the triangles tilted
/// more than `params.max_axis_tilt_deg`. `seen` holds the hand's and the
/// target's tips where they were last found: of readings within
/// `params.min_orientation_margin` of the best, the one whose tips are
/// clearly nearest those (less than `NEAREST_RATIO` times the next one's
/// distance) is taken.
pub fn orient(
    shapes: &[TriangleShape],
    params: &TriangleTipParams,
    last: &LastSeen,
) -> Orientation {
    let seen = last.tips;
    let options: Vec<Vec<Reading>> = shapes.iter().map(readings).collect();
    let mut combos: Vec<Vec<Reading>> = Vec::new();
    if shapes.len() <= MAX_JOINT {
        let mut idx = vec![0usize; shapes.len()];
        loop {
            combos.push(idx.iter().zip(&options).map(|(&i, o)| o[i]).collect());
            // Next combination (odometer).
            let mut k = 0;
            while k < idx.len() {
                idx[k] += 1;
                if idx[k] < options[k].len() {
                    break;
                }
                idx[k] = 0;
                k += 1;
            }
            if k == idx.len() {
                break;
            }
        }
    } else {
        combos.push(
            options
                .iter()
                .filter_map(|o| o.iter().copied().min_by(|a, b| a.cost.total_cmp(&b.cost)))
                .collect(),
        );
    }
    let still = last.target.and_then(|seen| still_target(shapes, &seen));
    let mut scored = Vec::new();
    for (c, pick) in combos.iter().enumerate() {
        scene_readings(shapes, pick, c, last, still, &mut scored);
    }
    // Ties (no pair, equal costs) go to the earlier reading.
    let Some(mut best) =
        (0..scored.len()).min_by(|&a, &b| scored[a].cost.total_cmp(&scored[b].cost))
    else {
        return Orientation {
            candidates: Vec::new(),
            hand: None,
            target: None,
            rejected: Vec::new(),
            roll_deg: None,
            margin: None,
            tracked: false,
        };
    };
    // The best reading of each distinct hand and target choice.
    // In the order first met (a map from key to position finds them: up to
    // 3^6 readings times the pair choices in a cluttered scene).
    let mut by_key: Vec<(PairKey, usize)> = Vec::new();
    let mut position: std::collections::BTreeMap<PairKey, usize> = Default::default();
    for (i, s) in scored.iter().enumerate() {
        let key = s.key(&combos);
        match position.get(&key) {
            Some(&at) if scored[by_key[at].1].cost <= s.cost => {}
            Some(&at) => by_key[at].1 = i,
            None => {
                position.insert(key, by_key.len());
                by_key.push((key, i));
            }
        }
    }
    let lowest = scored[best].cost;
    let doubtful: Vec<usize> = by_key
        .iter()
        .map(|&(_, i)| i)
        .filter(|&i| scored[i].cost < lowest + params.min_orientation_margin)
        .collect();
    let mut tracked = false;
    if doubtful.len() >= 2 && seen.iter().any(Option::is_some) {
        let distance = |i: usize| -> f64 {
            let s = &scored[i];
            let pick = &combos[s.combo];
            [s.hand, s.target]
                .iter()
                .zip(&seen)
                .map(|(role, at)| match (role, at) {
                    (Some(k), Some(at)) => (shapes[*k].corners[pick[*k].apex] - at).norm(),
                    (None, Some(_)) => f64::INFINITY,
                    _ => 0.0,
                })
                .sum()
        };
        let mut near: Vec<(f64, usize)> = doubtful.iter().map(|&i| (distance(i), i)).collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        if near[0].0.is_finite() && near[0].0 < NEAREST_RATIO * near[1].0 {
            best = near[0].1;
            tracked = true;
        }
    }
    let key = scored[best].key(&combos);
    let cost = scored[best].cost;
    let runner_up = by_key
        .iter()
        .filter(|(k, _)| *k != key)
        .map(|&(_, i)| scored[i].cost)
        .fold(f64::INFINITY, f64::min);
    let chosen = &scored[best];
    let pick = &combos[chosen.combo];
    let mut out = Orientation {
        candidates: Vec::new(),
        hand: None,
        target: None,
        rejected: Vec::new(),
        roll_deg: chosen.roll,
        margin: runner_up.is_finite().then_some(runner_up - cost),
        tracked,
    };
    for (i, (shape, r)) in shapes.iter().zip(pick).enumerate() {
        let k = r.apex;
        if r.tilt_deg.abs() > params.max_axis_tilt_deg {
            out.rejected.push(Rejection {
                centroid: (shape.centroid.x, shape.centroid.y),
                area_px: shape.area_px,
                reason: format!(
                    "triangle pointing {} with its apex axis tilted {:.0} deg from vertical (max_axis_tilt_deg {})",
                    if r.pointing == Pointing::Down { "down" } else { "up" },
                    r.tilt_deg,
                    params.max_axis_tilt_deg
                ),
            });
            continue;
        }
        if chosen.hand == Some(i) {
            out.hand = Some(out.candidates.len());
        }
        if chosen.target == Some(i) {
            out.target = Some(out.candidates.len());
        }
        out.candidates.push(TriangleCandidate {
            apex: shape.corners[k],
            base: [shape.corners[(k + 1) % 3], shape.corners[(k + 2) % 3]],
            pointing: r.pointing,
            tilt_deg: r.tilt_deg,
            area_px: shape.area_px,
            merged: shape.merged,
            blob: shape.blob,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation2;

    fn p(x: f64, y: f64) -> Point2<f64> {
        Point2::new(x, y)
    }

    /// Isosceles triangle, apex first, `width` x `height`, pointing down
    /// (`down`) or up, rotated by `deg` about the apex and moved to `tip`.
    fn iso(tip: Point2<f64>, width: f64, height: f64, down: bool, deg: f64) -> [Point2<f64>; 3] {
        let h = if down { -height } else { height };
        let r = Rotation2::new(deg.to_radians());
        [
            tip,
            tip + r * Vector2::new(-width / 2.0, h),
            tip + r * Vector2::new(width / 2.0, h),
        ]
    }

    fn shape(corners: [Point2<f64>; 3], area_scale: f64) -> TriangleShape {
        let c = Point2::from((corners[0].coords + corners[1].coords + corners[2].coords) / 3.0);
        TriangleShape {
            // Corners in another order than apex first, as the polygon gives them.
            corners: [corners[1], corners[2], corners[0]],
            area_px: (area_scale
                * crate::polygon::triangle_area(corners[0], corners[1], corners[2]))
                as usize,
            centroid: c,
            merged: false,
            blob: 0,
            higher_level: false,
            waist_corner: None,
        }
    }

    /// The apexes a reading takes for the hand and the target.
    fn apexes(o: &Orientation) -> (Option<Point2<f64>>, Option<Point2<f64>>) {
        let at = |k: Option<usize>| k.map(|k| o.candidates[k].apex);
        (at(o.hand), at(o.target))
    }

    #[test]
    fn a_hand_level_beside_the_target_is_not_read_swapped_when_the_roll_was_upright() {
        // The hand swung out to the edge of the view, level with the
        // target: perspective makes both triangles nearly equilateral (each
        // one's true base is longer than a leg), and the hand beside the
        // target fails the layout cue. On their own the cues read the pair
        // the other way round, as if the camera had rolled 48 degrees. The
        // frames before showed it upright: that reading turns the roll far
        // more than perspective can, and the true one is taken.
        let params = TriangleTipParams::default();
        let target = [p(368.5, 410.4), p(340.8, 457.7), p(399.5, 481.5)];
        let hand = [p(728.5, 412.7), p(704.2, 359.3), p(762.6, 369.4)];
        let shapes = [shape(target, 1.0), shape(hand, 1.0)];
        let alone = orient(&shapes, &params, &LastSeen::default());
        assert_eq!(
            apexes(&alone),
            (Some(target[2]), Some(hand[1])),
            "{alone:?}"
        );
        let upright = LastSeen {
            roll_deg: Some(-0.8),
            ..LastSeen::default()
        };
        let o = orient(&shapes, &params, &upright);
        assert_eq!(apexes(&o), (Some(hand[0]), Some(target[0])), "{o:?}");
        assert!(o.roll_deg.expect("a pair").abs() < 10.0, "{o:?}");
    }

    #[test]
    fn a_hand_flung_below_the_target_is_not_read_as_the_target() {
        // A wild move took the hand down and left of the target, below it
        // in the image. Read the other way round, the target (its apex at
        // its lower left corner) hangs above the hand (its apex at its
        // upper right), as if the camera had rolled 41 degrees: the
        // shape and layout cues prefer that by more than the roll prior
        // weighs. The target has not moved since the last frame; that
        // reading moves its tip 69 px, onto the hand.
        let params = TriangleTipParams::default();
        let target = [p(334.87, 404.54), p(313.63, 467.94), p(355.72, 441.50)];
        let hand = [p(265.13, 504.21), p(287.66, 454.37), p(239.58, 469.51)];
        let shapes = [shape(target, 1.0), shape(hand, 1.0)];
        let swapped = (Some(target[1]), Some(hand[1]));
        let upright = LastSeen {
            roll_deg: Some(-0.75),
            ..LastSeen::default()
        };
        let o = orient(&shapes, &params, &upright);
        assert_eq!(apexes(&o), swapped, "{o:?}");
        // The last frame's corners, the hand then far above.
        let target_seen = LastSeen {
            tips: [Some(p(279.37, 205.12)), Some(p(334.69, 403.18))],
            target: Some([p(334.87, 404.54), p(313.56, 468.18), p(355.69, 441.43)]),
            ..upright
        };
        // The target is read where it stands. The hand below it fails the
        // layout cue by so much that no hand is read at all: a missing
        // view, from which the loop steps back, never a wrong one.
        let o = orient(&shapes, &params, &target_seen);
        assert_eq!(apexes(&o), (None, Some(target[0])), "{o:?}");
        assert!(o.margin.expect("a runner-up") > 1.0, "{o:?}");
        // Seen a little off (a knocked camera), the target is no cue.
        let shifted = target_seen
            .target
            .map(|c| c.map(|q| q + Vector2::new(9.0, -4.0)));
        let knocked = LastSeen {
            target: shifted,
            ..target_seen
        };
        assert_eq!(apexes(&orient(&shapes, &params, &knocked)), swapped);
        // Seen where the hand now is, read as pointing up from its upper
        // right corner, it pulls the reading over.
        let elsewhere = LastSeen {
            target: Some([hand[1], hand[2], hand[0]]),
            ..upright
        };
        assert_eq!(apexes(&orient(&shapes, &params, &elsewhere)), swapped);
    }

    #[test]
    fn tilt_sign_follows_a_rotation() {
        // Rotating the image by +30 deg (x towards y) tilts both ways by +30.
        let r = Rotation2::new(30f64.to_radians());
        let (pd, td) = tilt_of(r * Vector2::new(0.0, 1.0));
        let (pu, tu) = tilt_of(r * Vector2::new(0.0, -1.0));
        assert_eq!((pd, pu), (Pointing::Down, Pointing::Up));
        assert!(
            (td - 30.0).abs() < 1e-9 && (tu - 30.0).abs() < 1e-9,
            "{td} {tu}"
        );
    }

    #[test]
    fn rolled_pairs_are_read_right() {
        let params = TriangleTipParams::default();
        for roll in [-50.0, -30.0, 0.0, 25.0, 50.0] {
            let rot = Rotation2::new(f64::to_radians(roll));
            let c = p(384.0, 288.0);
            let place = |q: Point2<f64>| c + rot * (q - c);
            let hand = iso(p(380.0, 250.0), 40.0, 40.0, true, 0.0).map(place);
            let target = iso(p(384.0, 330.0), 50.0, 50.0, false, 0.0).map(place);
            let o = orient(
                &[shape(hand, 1.0), shape(target, 1.0)],
                &params,
                &LastSeen::default(),
            );
            assert_eq!(o.candidates.len(), 2, "roll {roll}: {o:?}");
            for (cand, truth, want) in [
                (&o.candidates[0], hand, Pointing::Down),
                (&o.candidates[1], target, Pointing::Up),
            ] {
                assert_eq!(cand.pointing, want, "roll {roll}");
                assert!((cand.apex - truth[0]).norm() < 1e-9, "roll {roll}");
                assert!((cand.tilt_deg - roll).abs() < 1e-6, "roll {roll}");
            }
            let r = o.roll_deg.expect("pair");
            assert!((r - roll).abs() < 1e-6, "{r}");
        }
    }

    #[test]
    fn too_tilted_triangles_are_rejected_not_flipped() {
        let params = TriangleTipParams::default();
        // Narrow triangles rolled 70 deg: reading a base corner as the apex
        // would give triangles pointing the other way, tilted about 25 deg.
        let rot = Rotation2::new(70f64.to_radians());
        let c = p(384.0, 288.0);
        let place = |q: Point2<f64>| c + rot * (q - c);
        let hand = iso(p(380.0, 250.0), 30.0, 55.0, true, 0.0).map(place);
        let target = iso(p(384.0, 330.0), 36.0, 65.0, false, 0.0).map(place);
        let o = orient(
            &[shape(hand, 1.0), shape(target, 1.0)],
            &params,
            &LastSeen::default(),
        );
        assert!(o.candidates.is_empty(), "{:?}", o.candidates);
        assert_eq!(o.rejected.len(), 2);
        assert!(
            o.rejected[0].reason.contains("tilted 70"),
            "{:?}",
            o.rejected
        );
    }

    #[test]
    fn merged_parts_point_at_the_waist() {
        let params = TriangleTipParams::default();
        let hand = iso(p(200.0, 200.0), 60.0, 40.0, true, 40.0);
        let target = iso(p(200.0, 201.0), 60.0, 45.0, false, 40.0);
        let mut shapes = [shape(hand, 1.0), shape(target, 1.0)];
        for s in &mut shapes {
            s.merged = true;
            s.waist_corner = Some(2); // apex is last in `shape`'s order
        }
        let o = orient(&shapes, &params, &LastSeen::default());
        assert_eq!(o.candidates.len(), 2);
        assert_eq!(o.candidates[0].pointing, Pointing::Down);
        assert_eq!(o.candidates[1].pointing, Pointing::Up);
        assert!((o.candidates[0].tilt_deg - 40.0).abs() < 1e-6);
    }

    #[test]
    fn symmetric_readings_have_no_margin() {
        // An equilateral triangle tilted 30 deg pointing up is also one
        // tilted -30 deg pointing down.
        let params = TriangleTipParams::default();
        let t = iso(p(300.0, 300.0), 50.0, 50.0 * 0.75f64.sqrt(), false, 30.0);
        let o = orient(&[shape(t, 1.0)], &params, &LastSeen::default());
        let m = o.margin.expect("three readings");
        assert!(m.abs() < 1e-6, "{m}");
    }

    #[test]
    fn a_lone_triangle_takes_its_least_tilted_reading() {
        let params = TriangleTipParams::default();
        // Equilateral: readings 0 and +-60 deg; the upright one wins.
        let t = iso(p(300.0, 300.0), 50.0, 43.3, false, 0.0);
        let o = orient(&[shape(t, 1.0)], &params, &LastSeen::default());
        assert_eq!(o.candidates.len(), 1);
        assert_eq!(o.candidates[0].pointing, Pointing::Up);
        assert!((o.candidates[0].apex - t[0]).norm() < 1e-9);
        assert!(o.roll_deg.is_none());
    }
    #[test]
    fn distractors_do_not_take_the_pair_over() {
        // The plates upright, a larger triangle to the side tilted 60 deg
        // (read as pointing up, it would be the largest target) and a small
        // fragment between the plates.
        let params = TriangleTipParams::default();
        let hand = iso(p(380.0, 160.0), 50.0, 65.0, true, 0.0);
        let target = iso(p(390.0, 420.0), 55.0, 65.0, false, 0.0);
        let big = iso(p(640.0, 300.0), 60.0, 75.0, false, -60.0);
        let fragment = iso(p(420.0, 340.0), 12.0, 10.0, true, -25.0);
        let shapes: Vec<TriangleShape> = [hand, target, big, fragment]
            .into_iter()
            .map(|t| shape(t, 1.0))
            .collect();
        let o = orient(&shapes, &params, &LastSeen::default());
        let (h, t) = (o.hand.expect("hand"), o.target.expect("target"));
        assert!((o.candidates[h].apex - hand[0]).norm() < 1e-9, "{o:?}");
        assert!((o.candidates[t].apex - target[0]).norm() < 1e-9, "{o:?}");
        assert!(o.roll_deg.expect("pair").abs() < 1.0);
        // Cut out at a higher level, the large triangle does not displace
        // the whole one either, however it is read.
        let mut shapes = shapes;
        shapes[2].higher_level = true;
        let o = orient(&shapes, &params, &LastSeen::default());
        let t = o.target.expect("target");
        assert!((o.candidates[t].apex - target[0]).norm() < 1e-9, "{o:?}");
    }
}
