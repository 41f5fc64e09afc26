//! What the stacking task sees: the blocks in each image ([`BlockView`],
//! [`blocks_in`]), the blocks it keeps track of on the table ([`Scene`]),
//! the block in the hand ([`Grasp`]) and the hand point itself, seen,
//! made from a lone fingertip, or coasted on J's prediction ([`Coast`]).

use super::StackBlocks;
use crate::StereoObservation;
use crate::servo;
use crate::stereo_point;
use nalgebra::{DVector, Point2, Vector2, Vector3};
use uvs_vision::{
    FINGERTIP_0, FINGERTIP_1, HAND, HELD_CENTROID, HELD_SILHOUETTE, HELD_VERTICAL, LONE_FINGERTIP,
    Observation,
};

/// One block (or the tower) as one camera sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct BlockView {
    pub(super) centroid: Point2<f64>,
    /// Image of the block's vertical extent, bottom to top, pixels (v down).
    pub(super) vertical: Vector2<f64>,
    /// Image angles of its top edges, degrees in [0, 180).
    pub(super) edges: [Option<f64>; 2],
}

impl BlockView {
    pub(super) fn top(&self) -> Point2<f64> {
        self.centroid + self.vertical / 2.0
    }

    pub(super) fn bottom(&self) -> Point2<f64> {
        self.centroid - self.vertical / 2.0
    }
}

/// The blocks one camera sees, sorted by image x.
pub(super) fn blocks_in(o: &Observation) -> Vec<BlockView> {
    (0..)
        .map_while(|i| {
            let c = o.point(&format!("block_{i}_centroid"))?;
            let v = o.line(&format!("block_{i}_vertical"))?;
            let edge = |k: usize| {
                o.line(&format!("block_{i}_edge_{k}"))
                    .map(|l| line_angle(l.start, l.end))
            };
            Some(BlockView {
                centroid: c.position,
                vertical: v.end - v.start,
                edges: [edge(0), edge(1)],
            })
        })
        .collect()
}

/// The blocks one camera sees standing on the table while the hand is empty,
/// left to right as [`blocks_in`] gives them: with the fingertips merged
/// into its outline, the vision reports a block on the table as held.
pub(super) fn table_blocks_in(o: &Observation) -> Vec<BlockView> {
    let mut views = blocks_in(o);
    if let (Some(c), Some(v)) = (o.point("held_centroid"), o.line("held_vertical")) {
        let edge = |name: &str| o.line(name).map(|l| line_angle(l.start, l.end));
        views.push(BlockView {
            centroid: c.position,
            vertical: v.end - v.start,
            edges: [edge("held_edge_0"), edge("held_edge_1")],
        });
    }
    views.sort_by(|a, b| a.centroid.x.total_cmp(&b.centroid.x));
    views
}

/// Angle of the line through a and b, degrees in [0, 180).
pub(super) fn line_angle(a: Point2<f64>, b: Point2<f64>) -> f64 {
    let d = b - a;
    d.y.atan2(d.x).to_degrees().rem_euclid(180.0)
}

/// `a - b` for line angles (mod 180), in [-90, 90).
pub(super) fn angle_diff(a: f64, b: f64) -> f64 {
    (a - b + 90.0).rem_euclid(180.0) - 90.0
}

/// A block the task keeps track of: where it was last seen in each image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Track {
    pub(super) left: Point2<f64>,
    pub(super) right: Point2<f64>,
}

/// Of a (left, right) pair, the one for the right image or the left.
pub(super) fn in_image<T>((left, right): (T, T), of_right: bool) -> T {
    if of_right { right } else { left }
}

/// Whether image heights `a` and `b` are within a factor `scale` of each other.
pub(super) fn similar_height(a: f64, b: f64, scale: f64) -> bool {
    (1.0 / scale..=scale).contains(&(a / b.max(1e-9)))
}

/// A p-space vector from an image vector in each camera (v down -> y_L up).
pub(super) fn p_vector(left: Vector2<f64>, right: Vector2<f64>) -> Vector3<f64> {
    Vector3::new(left.x, right.x, -left.y)
}

/// The hand feature and its value in p.
pub(super) type Hand = (HandFeature, Vector3<f64>);
/// A block in the left and the right image.
pub(super) type Views = (BlockView, BlockView);

/// Which hand feature a move's image change was measured on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum HandFeature {
    /// The fingertips' midpoint (empty hand).
    Fingertips,
    /// The held block's bottom-face centre.
    HeldBottom,
    /// Not seen: predicted from the last move (never learnt from).
    Predicted,
    /// The fingertips' midpoint, from the one fingertip seen in an image
    /// (see [`StackBlocks::partly_seen_hand`]).
    LoneFingertip,
}

/// The blocks on the table the task keeps track of, and the tower.
#[derive(Debug, Clone, Default)]
pub(super) struct Scene {
    /// Blocks by their index at the start (sorted by image x); `None` once
    /// held or stacked.
    pub(super) tracks: Vec<Option<Track>>,
    /// The tower: the track of the block at its bottom, which follows the
    /// tower's top block once blocks are placed on it.
    pub(super) base: usize,
    /// The tracked blocks as last seen alone (left, right).
    pub(super) last_seen: Vec<Option<Views>>,
    /// The tower as last seen while the held block is carried (left, right).
    pub(super) tower_seen: Option<Views>,
    /// The tower's top block where the last block was set down (left, right).
    pub(super) tower_placed: Option<Views>,
    /// The tower's base as first seen, before anything stood on it (left,
    /// right): where the tower's height is measured from.
    pub(super) tower_base: Option<Views>,
    /// Blocks the tower was last checked to hold (1: the base alone).
    pub(super) tower_checked: usize,
    /// The tower's height in block heights at that check (left, right).
    pub(super) tower_measured: [Option<f64>; 2],
}

/// The block to grasp, then held: measured before the descent onto it
/// (the fingers hide part of it afterwards), and followed while carried.
#[derive(Debug, Clone)]
pub(super) struct Grasp {
    /// The grasped block's vertical extent in p, seen before the descent
    /// (the lift does not need to see it in the fingers).
    pub(super) block_height: Vector3<f64>,
    /// The same, in each image (left, right).
    pub(super) grasped_vertical: (Vector2<f64>, Vector2<f64>),
    /// The held block's vertical as last measured in the hand (left, right).
    pub(super) vertical_seen: (Option<Vector2<f64>>, Option<Vector2<f64>>),
    /// Where the held block was last seen (left, right image), to tell it
    /// from the blocks standing still.
    pub(super) track: Option<Track>,
    /// The held block as last seen (left, right).
    pub(super) last: Option<Views>,
    /// Only the wrist has turned since the held block was last seen (the
    /// turn over the tower): it is still about where `last` has it.
    pub(super) turned_in_place: bool,
    /// The held block's centre less the centroid of its whole silhouette
    /// ([`HELD_SILHOUETTE`]) in each image (left, right): fixed while it is
    /// held and the wrist does not turn, since the block, the pads and the
    /// fingers move as one. Taken at the grasp from the block as seen on the
    /// table before the descent (the grasp centres it between the pads: a
    /// shift no larger than the approach left), and again at each turn over
    /// the tower (which turns the pads about the block's centre).
    pub(super) silhouette_offset: [Option<Vector2<f64>>; 2],
    /// The blind descent onto the block, until the look before the grip.
    pub(super) descent: Option<Descent>,
}

/// A blind descent onto a block: its counts, and where each image (left,
/// right) saw both fingertips cleanly at its start.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Descent {
    /// The position motors' counts of the whole descent.
    pub(super) counts: Vec<f64>,
    /// The fingertips' midpoint at the start, where both were seen cleanly.
    pub(super) start: [Option<Point2<f64>>; 2],
}

impl Default for Grasp {
    fn default() -> Self {
        Self {
            block_height: Vector3::zeros(),
            grasped_vertical: (Vector2::zeros(), Vector2::zeros()),
            vertical_seen: (None, None),
            track: None,
            last: None,
            turned_in_place: false,
            silhouette_offset: [None, None],
            descent: None,
        }
    }
}

/// Moves made on a predicted hand feature (not seen: it passed a block).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Coast {
    /// Moves in a row made on a prediction.
    pub(super) moves: usize,
    /// The length of the last coasted move as J predicts it, pixels.
    pub(super) last_px: f64,
}

/// A p vector as the servo loop's column vector.
pub(super) fn column(p: &Vector3<f64>) -> DVector<f64> {
    DVector::from_column_slice(p.as_slice())
}

impl StackBlocks {
    pub(super) fn side(
        observation: &StereoObservation,
        right: bool,
    ) -> Result<&Observation, String> {
        let (side, name) = if right {
            (&observation.right, "right")
        } else {
            (&observation.left, "left")
        };
        side.as_ref().map_err(|e| format!("{name} camera: {e}"))
    }

    /// p of a named point seen in both images.
    fn stereo(observation: &StereoObservation, name: &str) -> Result<Vector3<f64>, String> {
        Ok(stereo_point(
            &servo::point(&observation.left, "left", name)?,
            &servo::point(&observation.right, "right", name)?,
            observation.image_height,
        ))
    }

    /// The hand feature the current phase servos, in p.
    pub(super) fn hand(&self, observation: &StereoObservation) -> Result<Hand, String> {
        if self.holding {
            let (l, r) = self.held_views(observation)?;
            Ok((
                HandFeature::HeldBottom,
                stereo_point(&l.bottom(), &r.bottom(), observation.image_height),
            ))
        } else {
            Self::stereo(observation, HAND)
                .map(|p| (HandFeature::Fingertips, p))
                .or_else(|e| {
                    self.partly_seen_hand(observation)
                        .filter(|&(_, p)| !self.servo.unlike_prediction(&column(&p)))
                        .ok_or(e)
                })
        }
    }

    /// Where J predicts the last position move took the hand feature.
    fn predicted(&self) -> Option<Vector3<f64>> {
        self.servo
            .predicted()
            .map(|(p, _)| Vector3::from_column_slice(p.as_slice()))
    }

    /// The hand feature now, or the empty hand where the approach left it
    /// (`approached`: only turned since then) when the turn has hidden a
    /// fingertip, or the held block where it was last seen when the turn
    /// over the tower has merged a pad flat with one of its faces.
    pub(super) fn hand_over_block(
        &self,
        observation: &StereoObservation,
        approached: Option<Hand>,
    ) -> Result<Hand, String> {
        self.hand(observation).or_else(|e| match approached {
            Some(hand) if !self.holding => Ok(hand),
            _ => self.held_as_last_seen(observation).ok_or(e),
        })
    }

    /// The held block as last seen, while only the wrist has turned since.
    pub(super) fn held_as_last_seen(&self, observation: &StereoObservation) -> Option<Hand> {
        let (l, r) = self
            .grasp
            .last
            .filter(|_| self.holding && self.grasp.turned_in_place)?;
        let bottom = stereo_point(&l.bottom(), &r.bottom(), observation.image_height);
        Some((HandFeature::HeldBottom, bottom))
    }

    /// The empty hand's point when an image sees one fingertip only (the
    /// other merged with a block, or hidden behind its finger). Since the
    /// last turn or grip the fingertips keep their offsets from the midpoint
    /// in each image (but for perspective, a pixel or two), so the midpoint is
    /// the lone fingertip less its offset as last seen; of the two
    /// fingertips it is the one that puts the midpoint nearer J's prediction
    /// (or, with none, that was nearer where this one is). With no offsets on
    /// record, the right image's lone fingertip stands for the midpoint: the
    /// other is hidden straight behind the near finger, which hangs along
    /// the image of the vertical, so both have about the same image x, and
    /// p takes only x from the right image.
    pub(super) fn partly_seen_hand(&self, observation: &StereoObservation) -> Option<Hand> {
        let height = observation.image_height;
        let predicted = self.predicted();
        let view = |right: bool| -> Option<Point2<f64>> {
            let seen = Self::side(observation, right).ok()?;
            if let Some(hand) = seen.point(HAND) {
                return Some(hand.position);
            }
            let lone = seen.point(LONE_FINGERTIP)?.position;
            let Some([a, b, mid]) = self.pads_seen[usize::from(right)] else {
                return right.then_some(lone);
            };
            let miss = |pad: Point2<f64>| {
                let hand = lone + (mid - pad);
                let p = stereo_point(&hand, &hand, height);
                match predicted {
                    Some(q) if right => (p.y - q.y).abs(),
                    Some(q) => (p.x - q.x).hypot(p.z - q.z),
                    None => (lone - pad).norm(),
                }
            };
            let pad = if miss(a) <= miss(b) { a } else { b };
            Some(lone + (mid - pad))
        };
        Some((
            HandFeature::LoneFingertip,
            stereo_point(&view(false)?, &view(true)?, height),
        ))
    }

    /// Record each image's fingertips and midpoint where both are seen.
    pub(super) fn remember_pads(&mut self, observation: &StereoObservation) {
        for right in [false, true] {
            let Ok(seen) = Self::side(observation, right) else {
                continue;
            };
            if let (Some(a), Some(b), Some(mid)) = (
                seen.point(FINGERTIP_0),
                seen.point(FINGERTIP_1),
                seen.point(HAND),
            ) {
                self.pads_seen[usize::from(right)] = Some([a.position, b.position, mid.position]);
            }
        }
    }

    /// One held block's height straight up over the tower, in p: the
    /// direction of the tower's vertical (a block standing still, its sides
    /// fitted along their whole length) with the length of the held block's.
    /// The held block's own direction comes from sides the fingers cut short
    /// and swings by degrees from frame to frame; the goal above the tower,
    /// a block and a half up it, would swing by pixels with it.
    pub(super) fn block_up(held: Views, tower: Views) -> Vector3<f64> {
        let along = |h: BlockView, t: BlockView| match t.vertical.try_normalize(1e-9) {
            Some(dir) => dir * h.vertical.norm(),
            None => h.vertical,
        };
        p_vector(along(held.0, tower.0), along(held.1, tower.1))
    }

    /// The held block's vertical in one image as last measured in the hand,
    /// else as seen on the table before the grasp (farther from the
    /// cameras, so a little shorter).
    fn held_vertical(&self, right: bool) -> Vector2<f64> {
        in_image(self.grasp.vertical_seen, right)
            .unwrap_or(in_image(self.grasp.grasped_vertical, right))
    }

    /// The held block's centre less its silhouette's centroid in image
    /// `right`, with the centre at `centre`.
    fn silhouette_offset(
        observation: &StereoObservation,
        right: bool,
        centre: Point2<f64>,
    ) -> Option<Vector2<f64>> {
        let o = Self::side(observation, right).ok()?;
        Some(centre - o.point(HELD_SILHOUETTE)?.position)
    }

    /// Record, in each image where it is seen, the held block's centre less
    /// its silhouette's centroid, with the centre at `centres` (left,
    /// right). An offset longer than half the block's image height is a
    /// silhouette merged with something else, and is not recorded.
    pub(super) fn anchor_silhouette(
        &mut self,
        observation: &StereoObservation,
        centres: (Option<Point2<f64>>, Option<Point2<f64>>),
    ) {
        for right in [false, true] {
            let centre = in_image(centres, right);
            let max_px = self.held_vertical(right).norm() / 2.0;
            if let Some(offset) = centre
                .and_then(|c| Self::silhouette_offset(observation, right, c))
                .filter(|o| o.norm() <= max_px)
            {
                self.grasp.silhouette_offset[usize::from(right)] = Some(offset);
            }
        }
    }

    /// The extractor's reading of the held block in image `right`, when its
    /// height is like the block's (far taller or shorter than the block was
    /// on the table, it is not the held block alone: it touches the tower in
    /// this image).
    pub(super) fn held_reading(&self, o: &Observation, right: bool) -> Option<BlockView> {
        let c = o.point(HELD_CENTROID)?;
        let grasped = self.held_vertical(right);
        // Without a vertical of its own (a finger hides too much of it), that.
        let vertical = o.line(HELD_VERTICAL).map_or(grasped, |v| v.end - v.start);
        similar_height(vertical.norm(), grasped.norm(), self.params.max_held_scale).then_some(
            BlockView {
                centroid: c.position,
                vertical,
                edges: [None, None],
            },
        )
    }

    /// The held block in both images. In each image, by the first of these
    /// that is there: the extractor's `held_*` reading, when its height is
    /// like the block's; its silhouette's centroid plus the offset last
    /// recorded (the block, the pads and the fingers move as one, so this
    /// carries on where the pads and fingers hide too much of its outline
    /// for a reading); the one block that is not standing where a block on
    /// the table was seen (the fingertips pressed flat against the faces can
    /// hide in the block's outline). A silhouette is not the held block's
    /// where it puts the block within a standing block's track radius (the
    /// extractor took that block for the held one in this image), nor where
    /// it puts the block farther from where J says the last move took it
    /// than that move is long, plus the servo's gate (merged with another).
    pub(super) fn held_views(&self, observation: &StereoObservation) -> Result<Views, String> {
        let mut rigid = false;
        let mut one = |right: bool| -> Result<BlockView, String> {
            let o = Self::side(observation, right)?;
            let camera = if right { "right" } else { "left" };
            if let Some(m) = self.held_reading(o, right) {
                return Ok(m);
            }
            let standing: Vec<(Point2<f64>, f64)> = (0..self.scene.tracks.len())
                .filter_map(|i| {
                    let t = self.scene.tracks[i]?;
                    Some((
                        in_image((t.left, t.right), right),
                        self.track_radius(i, right),
                    ))
                })
                .collect();
            let apart = |c: Point2<f64>| standing.iter().all(|(s, r)| (c - s).norm() > *r);
            let offset = self.grasp.silhouette_offset[usize::from(right)];
            if let (Some(s), Some(offset)) = (o.point(HELD_SILHOUETTE), offset) {
                // Within a standing block's track radius, the silhouette is
                // that block's (taken for the held one in this image).
                let centroid = s.position + offset;
                if apart(centroid) {
                    rigid = true;
                    return Ok(BlockView {
                        centroid,
                        vertical: self.held_vertical(right),
                        edges: [None, None],
                    });
                }
            }
            let moving: Vec<BlockView> = blocks_in(o)
                .into_iter()
                .filter(|b| apart(b.centroid))
                .collect();
            match moving.as_slice() {
                [b] => Ok(*b),
                [] => Err(format!("{camera} camera: no held block")),
                _ => {
                    // Several candidates: the one nearest where the held block was.
                    let last = self
                        .grasp
                        .track
                        .map(|t| if right { t.right } else { t.left })
                        .ok_or_else(|| {
                            format!(
                                "{camera} camera: {} candidates for the held block",
                                moving.len()
                            )
                        })?;
                    moving
                        .into_iter()
                        .min_by(|a, b| {
                            (a.centroid - last)
                                .norm()
                                .total_cmp(&(b.centroid - last).norm())
                        })
                        .ok_or_else(|| format!("{camera} camera: no held block"))
                }
            }
        };
        let views = (one(false)?, one(true)?);
        let bottom = stereo_point(
            &views.0.bottom(),
            &views.1.bottom(),
            observation.image_height,
        );
        if rigid && self.servo.unlike_prediction(&column(&bottom)) {
            return Err(
                "the held block's silhouette is far from where the last move took it".into(),
            );
        }
        Ok(views)
    }

    /// Find tracked block `index` in both images (nearest to where it was last
    /// seen), update the track, and return the two views. A block on the
    /// table stands still: where an image shows it merged with another
    /// tracked block (the view found is nearer that one's track, or, but for
    /// the tower, which grows, far taller or shorter than it was), or not at
    /// all (hidden behind it), it is as it was last seen alone.
    pub(super) fn find(
        &mut self,
        observation: &StereoObservation,
        index: usize,
    ) -> Result<Views, String> {
        let track =
            self.scene.tracks[index].ok_or_else(|| format!("block {index} is not on the table"))?;
        let scale = self.params.max_held_scale;
        let others: Vec<Track> = (self.scene.tracks.iter().enumerate())
            .filter(|&(i, _)| i != index)
            .filter_map(|(_, t)| *t)
            .collect();
        let at = |t: &Track, right: bool| if right { t.right } else { t.left };
        let last = self.scene.last_seen[index];
        let size = |right: bool| {
            let v = last.filter(|_| index != self.scene.base)?;
            Some(if right { v.1 } else { v.0 }.vertical.norm())
        };
        let alone = |right: bool| -> Result<Option<BlockView>, String> {
            let o = Self::side(observation, right)?;
            let views = if self.holding {
                blocks_in(o)
            } else {
                table_blocks_in(o)
            };
            let here = at(&track, right);
            let radius = self.track_radius(index, right);
            Ok(views
                .into_iter()
                .map(|v| ((v.centroid - here).norm(), v))
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .filter(|(d, v)| {
                    *d <= radius
                        && others
                            .iter()
                            .all(|t| (v.centroid - at(t, right)).norm() >= *d)
                        && size(right).is_none_or(|h| similar_height(v.vertical.norm(), h, scale))
                })
                .map(|(_, v)| v))
        };
        let (left, right) = (alone(false)?, alone(true)?);
        let pick = |seen: Option<BlockView>, stored: Option<BlockView>, camera: &str| {
            seen.or(stored)
                .ok_or_else(|| format!("{camera} camera: block {index} is no longer where it was"))
        };
        let views = (
            pick(left, last.map(|v| v.0), "left")?,
            pick(right, last.map(|v| v.1), "right")?,
        );
        self.scene.tracks[index] = Some(Track {
            left: views.0.centroid,
            right: views.1.centroid,
        });
        self.scene.last_seen[index] = Some(views);
        Ok(views)
    }

    /// The tower's top block in both images. The tower stands still, so
    /// where the held block hides it or merges with it in an image, it is
    /// where it was last seen while this block is carried, or else where the
    /// last block was set down.
    pub(super) fn tower(&mut self, observation: &StereoObservation) -> Result<Views, String> {
        match self.find(observation, self.scene.base) {
            Ok(views) => {
                self.scene.tower_seen = Some(views);
                Ok(views)
            }
            Err(e) => self.scene.tower_seen.or(self.scene.tower_placed).ok_or(e),
        }
    }

    /// How many block heights the tower stands in each image (left, right):
    /// the highest top, along the tower's vertical, of the boxes standing on
    /// the base's footprint (within a block height of its axis), over the
    /// base's own height. One box for the whole tower or a box per block
    /// read alike; a block that fell lies beside the tower, no higher than
    /// one block. `None` in an image without a reading.
    pub(super) fn tower_blocks(&self, observation: &StereoObservation) -> [Option<f64>; 2] {
        let Some(base) = self.scene.tower_base else {
            return [None; 2];
        };
        [false, true].map(|right| {
            let b = in_image(base, right);
            let o = Self::side(observation, right).ok()?;
            let h = b.vertical.norm();
            let up = b.vertical.try_normalize(1e-9)?;
            let bottom = b.bottom();
            blocks_in(o)
                .iter()
                .filter(|v| {
                    let d = v.centroid - bottom;
                    (d - up * d.dot(&up)).norm() <= h
                })
                .map(|v| (v.top() - bottom).dot(&up) / h)
                .reduce(f64::max)
        })
    }

    /// How far from its track block `index` may be seen in one image and
    /// still be that block: `track_radius` of its image heights as last
    /// seen alone (else the tower base's, else the held block's).
    pub(super) fn track_radius(&self, index: usize, right: bool) -> f64 {
        let seen = self.scene.last_seen.get(index).copied().flatten();
        let height = seen
            .or(self.scene.tower_base)
            .map_or(self.held_vertical(right).norm(), |v| {
                in_image(v, right).vertical.norm()
            });
        self.params.track_radius * height
    }

    /// The first capture: the blocks, the tower's base (the middle one) and
    /// the order. The hand is empty: a block the open fingertips touch in an
    /// image, which the vision reports as held, is one of them.
    pub(super) fn plan_blocks(&mut self, observation: &StereoObservation) -> Result<(), String> {
        let left = table_blocks_in(Self::side(observation, false)?);
        let right = table_blocks_in(Self::side(observation, true)?);
        if left.len() != right.len() || left.len() < 2 {
            return Err(format!(
                "need the same number (at least 2) of blocks in both images, saw {} left and {} right",
                left.len(),
                right.len()
            ));
        }
        // The blocks lie in a line across both views: the same left-to-right order.
        self.scene.tracks = left
            .iter()
            .zip(&right)
            .map(|(l, r)| {
                Some(Track {
                    left: l.centroid,
                    right: r.centroid,
                })
            })
            .collect();
        self.scene.last_seen = left
            .iter()
            .zip(&right)
            .map(|(l, r)| Some((*l, *r)))
            .collect();
        let n = self.scene.tracks.len();
        self.scene.base = n / 2;
        self.scene.tower_base = Some((left[n / 2], right[n / 2]));
        self.scene.tower_checked = 1;
        let mut plan: Vec<usize> = (0..n).filter(|&i| i != self.scene.base).collect();
        plan.sort_by_key(|&i| i.abs_diff(self.scene.base));
        self.plan.moves_per_block = vec![0; plan.len()];
        self.plan.order = plan;
        Ok(())
    }

    /// The hand feature where the last move should have taken it (by J),
    /// while it is not seen, at most `max_coast_moves` moves in a row: passing
    /// a block, the hand (or the held block) can merge with it in an image
    /// for a move or two. Nothing is learnt from these moves.
    pub(super) fn coast(&mut self) -> Option<Hand> {
        if self.coast.moves >= self.params.max_coast_moves {
            return None;
        }
        let (predicted, motion) = self.servo.predicted()?;
        self.servo.forget_move();
        self.coast.moves += 1;
        self.coast.last_px = motion.norm();
        Some((
            HandFeature::Predicted,
            Vector3::from_column_slice(predicted.as_slice()),
        ))
    }

    /// The hand feature seen now (J learns from the last move), else coasted.
    pub(super) fn seen_or_coasted(
        &mut self,
        observation: &StereoObservation,
    ) -> Result<Hand, String> {
        match self.hand(observation) {
            Ok(hand) => {
                self.learn(Some(hand));
                self.coast.moves = 0;
                Ok(hand)
            }
            Err(e) => self.coast().ok_or(e),
        }
    }

    /// Learn J from the last position move, if its effect was measured on the
    /// same hand feature. With the hand unseen (`None`) the move is kept: the
    /// next phase may coast on J's prediction of where it went (the first
    /// carry move after the blind lift, when a pad merged flat with a face
    /// hides the held block in an image).
    pub(super) fn learn(&mut self, now: Option<Hand>) {
        if let Some((feature, p)) = now {
            self.servo.learn(feature, &column(&p));
        }
    }
}
