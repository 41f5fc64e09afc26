//! The wrist-yaw loop: turn the hand until the fingertip line matches one
//! of the block's top edges in one image ([`Align`], before the grasp), or
//! the held block's edges match the tower's ([`Turn`], before the
//! lowering). It is a secant (1-D Broyden) loop on the measured image
//! degrees per count ([`Yaw::gain`]), started by one probe ([`YawProbe`]).

use super::view::{Hand, angle_diff, line_angle};
use super::{Phase, StackBlocks};
use crate::{Decision, MoveKind, Outcome, RigState, StereoObservation};

/// A turn smaller than this many counts is not learnt from: its image turn
/// is within the angle fits' noise (a few hundredths of a degree) times
/// the counts it is divided by.
const MIN_SECANT_COUNTS: f64 = 5.0;

/// A gain below this, image degrees per count, is no measured turn: the
/// yaw probe failed (the fingertip line did not turn), or the right image's
/// measure is noise and the left image's stands for it.
const MIN_GAIN_DEG_PER_COUNT: f64 = 1e-4;

/// The yaw's state over a trial.
#[derive(Debug, Clone, Default)]
pub(super) struct Yaw {
    /// The yaw's counts at the start (it is turned back there after each
    /// release).
    pub(super) start: Option<i32>,
    /// Degrees of fingertip-line turn per count in each image (left, right).
    pub(super) gain: [f64; 2],
    /// Yaw moves of the current grasp (the turns before it, and those while
    /// carrying its block, share `max_yaw_moves`).
    pub(super) moves: usize,
    /// The held block's edge angle in the left image when last seen (at
    /// first the fingertip line's as last seen before the grasp), and
    /// `turned_since_grasp` then: where the edge is when nothing shows it.
    pub(super) held_angle: (f64, i32),
    /// Yaw counts turned since the approach to the block held ended.
    pub(super) turned_since_grasp: i32,
}

/// A turn made: the fingertip line's image angles before it (left, right)
/// and its counts.
pub(super) type LastTurn = ([Option<f64>; 2], f64);

/// The yaw probe was sent: measure its turn.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct YawProbe {
    /// The fingertip line's angles before the probe, and the probe's counts.
    pub(super) before: LastTurn,
}

/// Over the block to grasp: turn the hand to one of its top edges.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Align {
    /// The empty hand where the approach (or the zed check made from the
    /// turn) left it: the turn is about the hand point, so it is still
    /// there when the turned fingertips merge with a block in an image.
    pub(super) approached: Option<Hand>,
    /// The zed check before the descent is done: the hand turned above the
    /// block, where the fingertips stand clear of it.
    pub(super) checked_above: bool,
    /// The last turn, to learn the gain from.
    pub(super) last_turn: Option<LastTurn>,
}

/// Over the tower: turn the held block to the tower's top edges (left
/// image) so that the tower stays one box.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Turn {
    /// Yaw moves made before this turn (the turns while carrying one block
    /// share `max_yaw_moves`).
    pub(super) from: usize,
}

impl StackBlocks {
    /// The fingertip line's angle in the left image, degrees in [0, 180).
    pub(super) fn finger_angle(observation: &StereoObservation) -> Result<f64, String> {
        Self::finger_angles(observation)[0].ok_or_else(|| "left camera: no fingertip line".into())
    }

    /// The fingertip line's angle in each image (left, right), where seen.
    pub(super) fn finger_angles(observation: &StereoObservation) -> [Option<f64>; 2] {
        [false, true].map(|right| {
            let line = Self::side(observation, right).ok()?.line("fingers")?;
            Some(line_angle(line.start, line.end))
        })
    }

    /// The yaw probe, after the position probes: the fingertip line must be
    /// seen in the left image.
    pub(super) fn start_yaw_probe(
        &mut self,
        observation: &StereoObservation,
    ) -> Result<Decision, (Outcome, String)> {
        Self::finger_angle(observation).map_err(|e| (Outcome::LostFeatures, e))?;
        let counts = self.params.yaw_probe_counts;
        self.phase = Phase::YawProbe(YawProbe {
            before: (Self::finger_angles(observation), f64::from(counts)),
        });
        let mut delta = vec![0; self.k()];
        if let Some(y) = self.motors.yaw {
            delta[y] = counts;
        }
        Ok(Decision::Move {
            delta,
            kind: MoveKind::Probe,
        })
    }

    /// Measure the yaw probe's turn: the gains, then on to the approach.
    pub(super) fn yaw_probe(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        probe: YawProbe,
    ) -> Result<Decision, (Outcome, String)> {
        let angle = Self::finger_angle(observation).map_err(|e| (Outcome::LostFeatures, e))?;
        let now = Self::finger_angles(observation);
        let (before, counts) = probe.before;
        let turned = angle_diff(angle, before[0].unwrap_or(angle));
        if (turned / counts).abs() < MIN_GAIN_DEG_PER_COUNT {
            return Err((
                Outcome::ProbeFailed,
                format!(
                    "the yaw probe of {counts} counts turned the fingertip line by {turned:.3} degrees"
                ),
            ));
        }
        // The right image's gain, where it saw the line both times,
        // else the left's (the same sense: both look down on the
        // table); the turns in the right image update it anyway.
        let right = now[1]
            .zip(before[1])
            .map(|(a, b)| angle_diff(a, b) / counts);
        self.yaw.gain = [
            turned / counts,
            right
                .filter(|g| g.signum() == turned.signum() && g.abs() >= MIN_GAIN_DEG_PER_COUNT)
                .unwrap_or(turned / counts),
        ];
        self.phase = Phase::Approach;
        self.decide_inner(observation, rig)
    }

    /// Over the block: learn the gain from the last turn, then turn toward
    /// the nearest edge in the first image that shows both the fingertip
    /// line and an edge; aligned, the zed check and the descent. Where both
    /// fingertips merge with the block in both images, no image shows the
    /// line: the zed check is made first, and the hand turns from up there.
    pub(super) fn align(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        align: Align,
    ) -> Result<Decision, (Outcome, String)> {
        let lost = |why: String| (Outcome::LostFeatures, why);
        let block = self.plan.order[self.plan.step];
        let now = Self::finger_angles(observation);
        let last = align.last_turn;
        if let Some((before, counts)) = last {
            for (c, gain) in self.yaw.gain.iter_mut().enumerate() {
                let Some((a, b)) = now[c].zip(before[c]) else {
                    continue;
                };
                let measured = angle_diff(a, b) / counts;
                // Secant update, only from a move big enough to measure
                // that turned the line the gain's way. A turn that does not
                // show (a slipping wrist) is no gain: dividing the next
                // error by it would swing the wrist across its range.
                if counts.abs() >= MIN_SECANT_COUNTS
                    && measured.signum() == gain.signum()
                    && measured.abs() >= MIN_GAIN_DEG_PER_COUNT
                {
                    *gain = measured;
                }
            }
        }
        if let Some(a) = now[0] {
            self.yaw.held_angle = (a, self.yaw.turned_since_grasp);
        }
        // One camera measures the turn: the left, else the right where
        // the turn has hidden a left fingertip (behind its finger, or
        // on a block) or the block's edges.
        let (l, r) = self.find(observation, block).map_err(lost)?;
        let seen = [l, r]
            .iter()
            .zip(now)
            .enumerate()
            .find_map(|(c, (view, angle))| {
                let angle = angle?;
                let errors: Vec<f64> = view
                    .edges
                    .iter()
                    .flatten()
                    .map(|&e| angle_diff(e, angle))
                    .collect();
                (!errors.is_empty()).then_some((c, errors))
            });
        // A last turn of a few tolerances, planned by a measured gain,
        // ends within the tolerance: even unseen, the hand is aligned.
        let small = |(_, counts): LastTurn| {
            (counts * self.yaw.gain[0]).abs()
                <= self.params.small_turn_tolerances * self.params.yaw_tolerance_deg
        };
        let aligned = match seen {
            Some((camera, errors)) => match self.yaw_step(&errors, self.yaw.gain[camera], rig) {
                Some(counts) => {
                    self.phase = Phase::Align(Align {
                        last_turn: Some((now, f64::from(counts))),
                        ..align
                    });
                    return Ok(self.yaw_move(counts));
                }
                None => true,
            },
            None => last.is_some_and(small),
        };
        if aligned && align.checked_above {
            self.start_descent(observation, rig, align.approached)
        } else if aligned {
            self.check_then_descend(observation, rig, align.approached)
        } else {
            // Both fingertips merge with the block in both images:
            // make the zed check now, and turn from up there.
            let above = if align.checked_above {
                None
            } else {
                self.zed_check_move(observation, rig, align.approached, Phase::AlignAbove)?
            };
            above.ok_or_else(|| {
                lost(format!(
                    "neither camera sees the fingertip line and an edge of block {block}"
                ))
            })
        }
    }

    /// Over the tower: turn the held block's edge to the tower's; turned,
    /// servo over the tower again (turning moves a block not grasped at
    /// its centre) or, if nothing turned, the zed check and the lowering.
    pub(super) fn turn(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        turn: Turn,
    ) -> Result<Decision, (Outcome, String)> {
        let lost = |why: String| (Outcome::LostFeatures, why);
        // A turn leaves the held block's centre where it was last seen and
        // turns the pads about it.
        if let Some((l, r)) = self.grasp.last {
            self.anchor_silhouette(observation, (Some(l.centroid), Some(r.centroid)));
        }
        // The held block's edge: its own top edges when they are
        // seen, else the fingertip line (the grasp squared the block
        // to the fingers), else where the turns since either was
        // last seen have taken it. The gain is the one the grasp's
        // turn measured: these sources differ by a degree or two.
        let left = Self::side(observation, false).map_err(lost)?;
        let held_edges: Vec<f64> = ["held_edge_0", "held_edge_1"]
            .iter()
            .filter_map(|n| left.line(n).map(|l| line_angle(l.start, l.end)))
            .collect();
        let (anchor, at) = self.yaw.held_angle;
        let predicted = anchor + self.yaw.gain[0] * f64::from(self.yaw.turned_since_grasp - at);
        let nearest = held_edges.iter().copied().min_by(|a, b| {
            angle_diff(*a, predicted)
                .abs()
                .total_cmp(&angle_diff(*b, predicted).abs())
        });
        let measured = nearest.or_else(|| Self::finger_angle(observation).ok());
        if let Some(m) = measured {
            self.yaw.held_angle = (m, self.yaw.turned_since_grasp);
        }
        let angle = measured.unwrap_or(predicted);
        let candidates = if held_edges.is_empty() {
            vec![angle]
        } else {
            held_edges
        };
        let (l, _) = self.tower(observation).map_err(lost)?;
        let errors: Vec<f64> = l
            .edges
            .iter()
            .flatten()
            .flat_map(|&e| candidates.iter().map(move |&h| angle_diff(e, h)))
            .collect();
        let gain = self.yaw.gain[0];
        match self.yaw_step(&errors, gain, rig) {
            Some(counts) => Ok(self.yaw_move(counts)),
            // Turning moves the block a little if it was not
            // grasped at its centre: servo over the tower again.
            None if self.yaw.moves > turn.from => {
                self.grasp.turned_in_place = true;
                self.phase = Phase::Carry;
                self.decide_inner(observation, rig)
            }
            None => {
                self.grasp.turned_in_place = true;
                self.check_then_lower(observation, rig)
            }
        }
    }

    /// The counts of one yaw move turning toward the nearest of `errors`
    /// (image degrees, one per pair of lines that may be made parallel: a
    /// cube's faces are alike) that the wrist can reach within its limits,
    /// at `gain` degrees per count, or `None` when the turn is done: within
    /// tolerance, out of moves, or below one count. Near a limit the
    /// nearest alignment can be out of reach, and another edge, a quarter
    /// turn away, is not. The move is counted against `max_yaw_moves`.
    pub(super) fn yaw_step(&mut self, errors: &[f64], gain: f64, rig: RigState<'_>) -> Option<i32> {
        let y = self.motors.yaw?;
        let (m, p) = (&rig.motors[y], rig.positions[y]);
        let smallest = |e: &&f64, f: &&f64| e.abs().total_cmp(&f.abs());
        let nearest = *errors.iter().min_by(smallest)?;
        let reachable = |e: &&f64| {
            (f64::from(m.min)..=f64::from(m.max)).contains(&(f64::from(p) + **e / gain).round())
        };
        let error = errors
            .iter()
            .filter(reachable)
            .min_by(smallest)
            .copied()
            .unwrap_or(nearest);
        if nearest.abs() < self.params.yaw_tolerance_deg
            || self.yaw.moves >= self.params.max_yaw_moves
        {
            return None;
        }
        let counts = (error / gain).round().clamp(
            f64::from((m.min - p).max(-m.max_step)),
            f64::from((m.max - p).min(m.max_step)),
        ) as i32;
        if counts == 0 {
            return None;
        }
        self.yaw.moves += 1;
        self.yaw.turned_since_grasp += counts;
        Some(counts)
    }

    /// A yaw move of `counts`, counted against the current block.
    fn yaw_move(&mut self, counts: i32) -> Decision {
        let mut delta = vec![0; self.k()];
        if let Some(y) = self.motors.yaw {
            delta[y] = counts;
        }
        self.servo_move(delta)
    }
}
