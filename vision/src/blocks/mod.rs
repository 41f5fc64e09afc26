//! [`BlockExtractor`]: the features of the paper's second experiment (pick
//! up and stack three blocks): the fingertip pads, the blocks and towers on
//! the table, and the block in the hand.
//!
//! ## Scene
//!
//! White cubes (and towers of stacked cubes) on a dark table, faces shaded:
//! the top face brightest, the side faces darker. The gripper's two
//! fingertip pads are small white cubes at the ends of dark fingers. With
//! the hand empty the pads are two small blobs; holding a block they press
//! on two of its sides and merge with its silhouette, and a finger in front
//! of it cuts a dark notch into it. Blocks set apart on the table can still
//! overlap in an image (one partly behind another, or touching at a
//! corner): one blob, cut apart at its outline's concave points and each
//! part measured as a box ([`split`]); a held block overlapping a block
//! behind it is the part nearest the pads.
//!
//! ## Features (names below; [`block_point`], [`block_line`], [`block_count`])
//!
//! * Fingertips: points [`FINGERTIP_0`], [`FINGERTIP_1`] (left to right in the
//!   image), [`HAND`] (their midpoint) and line [`FINGERS`] (from tip 0 to
//!   tip 1): grey-weighted centroids of the pads. With a block held, only
//!   when both pads stick out of its silhouette. With one free pad only,
//!   [`LONE_FINGERTIP`].
//! * Every block or tower on the table, sorted by image x, `i = 0, 1, ...`:
//!   points `block_{i}_centroid`, `block_{i}_top`, `block_{i}_bottom` (the
//!   images of the centres of the box, its top face and its bottom face),
//!   lines `block_{i}_vertical` (bottom to top: the image of the box's
//!   vertical extent through its centre), `block_{i}_edge_0` and, when it is
//!   visible, `block_{i}_edge_1` (the top face's far edges as the
//!   silhouette shows them, longest first, each from left to right; their
//!   directions are those of the top face's two horizontal edge directions).
//! * The held block (pads or a finger merged with its silhouette):
//!   [`HELD_CENTROID`], [`HELD_TOP`], [`HELD_BOTTOM`], [`HELD_VERTICAL`],
//!   [`HELD_EDGE_0`], [`HELD_EDGE_1`], measured with the pads taken off, and
//!   [`HELD_SILHOUETTE`], the centroid of its silhouette with the pads
//!   (a silhouette too thin anywhere for the pads' opening, a small block
//!   that a finger in front cuts into strips, is measured whole). It
//!   is not among the `block_{i}`. The open hand lowered around a block
//!   looks the same: whether the hand has closed is the task's knowledge.
//!
//! Centroid: for a centrally symmetric box under near-affine projection the
//! silhouette's area centroid is the image of the box's centre; it is
//! computed with grey-level (coverage) weights ([`moments`]). When fingers
//! hide part of the silhouette, the centroid of the polygon of the fitted
//! side lines is used instead. Top and bottom are the centroid plus and
//! minus half the vertical vector, whose direction comes from the two
//! vertical sides' line fits and whose length from the step up into the top
//! face ([`silhouette`]).
//!
//! The `residual_px` of a line, and of top and bottom, is the RMS line-fit
//! residual (combined with half the spread of the height profiles); that of
//! a centroid is the distance between the area centroid and the side-line
//! polygon's centroid (large when something hides part of the block); that
//! of a fingertip is the distance between its weighted centroid and the
//! centroid of its convex hull (large when a finger hides part of the pad).

pub mod held;
pub mod moments;
pub mod params;
pub mod silhouette;
pub mod split;

#[cfg(test)]
mod tests;

pub use params::BlockParams;
pub use silhouette::{BoxShape, CentreSource, HeightSource, Side, SideKind};

use crate::blobs::{Blob, Rect, Run, find_blobs};
use crate::contour::outer_boundary;
use crate::edges::Sampler;
use crate::threshold::levels;
use crate::{
    ExtractorReport, FeatureExtractor, LineFeature, Observation, PointFeature, SearchKind,
    VisionError,
};
use image::GrayImage;
use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use silhouette::ShapeSearch;
use uvs_params::Checked;

/// The left fingertip pad (smaller image x).
pub const FINGERTIP_0: &str = "fingertip_0";
/// The right fingertip pad.
pub const FINGERTIP_1: &str = "fingertip_1";
/// The midpoint of the two fingertip pads: the hand point of the empty hand.
pub const HAND: &str = "hand";
/// Line from [`FINGERTIP_0`] to [`FINGERTIP_1`].
pub const FINGERS: &str = "fingers";
/// The one free fingertip pad seen when the other is not (hidden behind
/// the near finger: the finger line points at the camera); no [`HAND`] then.
pub const LONE_FINGERTIP: &str = "lone_fingertip";
/// Centre of the held block.
pub const HELD_CENTROID: &str = "held_centroid";
/// Centre of the held block's top face.
pub const HELD_TOP: &str = "held_top";
/// Centre of the held block's bottom face.
pub const HELD_BOTTOM: &str = "held_bottom";
/// The held block's vertical, from [`HELD_BOTTOM`] to [`HELD_TOP`].
pub const HELD_VERTICAL: &str = "held_vertical";
/// The held block's longest visible top-face edge, left to right.
pub const HELD_EDGE_0: &str = "held_edge_0";
/// The held block's other top-face edge, when visible.
pub const HELD_EDGE_1: &str = "held_edge_1";
/// Point: the grey-weighted centroid of the held block's whole silhouette,
/// its pads included (merged with it or just beside it). The block, its pads
/// and the notch of the finger in front move rigidly with the hand, so
/// between wrist turns this point keeps a fixed offset from the block's
/// centre however much of the block's outline the pads and fingers hide.
/// Reported whenever a blob is taken for the held block, even where its
/// shape cannot be measured.
pub const HELD_SILHOUETTE: &str = "held_silhouette";
/// Feature name used in errors about the blocks as a whole.
pub const BLOCKS: &str = "blocks";

/// Point parts of a block: `"centroid"`, `"top"`, `"bottom"`.
pub const BLOCK_POINT_PARTS: [&str; 3] = ["centroid", "top", "bottom"];
/// Line parts of a block: `"vertical"`, `"edge_0"`, `"edge_1"`.
pub const BLOCK_LINE_PARTS: [&str; 3] = ["vertical", "edge_0", "edge_1"];

/// Name of point `part` (`"centroid"`, `"top"` or `"bottom"`) of block `i`:
/// `block_point(1, "top")` is `"block_1_top"`.
pub fn block_point(i: usize, part: &str) -> String {
    format!("block_{i}_{part}")
}

/// Name of line `part` (`"vertical"`, `"edge_0"` or `"edge_1"`) of block `i`.
pub fn block_line(i: usize, part: &str) -> String {
    format!("block_{i}_{part}")
}

/// Number of blocks (and towers) on the table in `observation`: the blocks
/// `0..n` all have a centroid.
pub fn block_count(observation: &Observation) -> usize {
    (0..)
        .take_while(|&i| observation.point(&block_point(i, "centroid")).is_some())
        .count()
}

/// A blob that was not used, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlobRejection {
    /// Number of foreground pixels.
    pub area_px: usize,
    /// Centroid of the blob's pixels.
    pub centroid: Point2<f64>,
    /// Why it was not used.
    pub reason: String,
}

/// Everything measured about one block, tower or held block.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxReport {
    /// The reported centroid: the image of the box's centre ([`BoxShape::centre`]).
    pub centroid: Point2<f64>,
    /// Grey-weighted area centroid (of the silhouette without the pads).
    pub area_centroid: Point2<f64>,
    /// Grey-weighted area (px²).
    pub area_px: f64,
    /// Largest dark notch in the silhouette (px²): a finger in front of it.
    pub notch_px: usize,
    /// Fingertip pads taken off the silhouette.
    pub pads_removed: usize,
    /// The silhouette's geometry.
    pub shape: BoxShape,
}

impl PadReport {
    /// How much smaller this pad is than `other` (0 when it is as large or larger).
    pub fn hidden_fraction_of(&self, other: &PadReport) -> f64 {
        (1.0 - self.area_px / other.area_px.max(1.0))
            .max(1.0 - other.area_px / self.area_px.max(1.0))
            .max(0.0)
    }

    /// The fingertip point: the diagonals' centre, else the weighted centroid.
    pub fn point(&self) -> Point2<f64> {
        self.centre.unwrap_or(self.centroid)
    }

    /// Quality of [`point`](Self::point) (px): the line-fit residual, else
    /// the hull offset; plus, for a pad partly hidden (more than
    /// [`HIDDEN_PAD_FRACTION`] smaller than the other), half its size
    /// times the hidden fraction.
    pub fn residual_px(&self) -> f64 {
        let fit = if self.centre.is_some() {
            self.centre_residual_px
        } else {
            self.hull_offset_px
        };
        if self.hidden_fraction > HIDDEN_PAD_FRACTION {
            let full_area = self.area_px / (1.0 - self.hidden_fraction).max(0.05);
            fit + self.hidden_fraction * full_area.sqrt() / 2.0
        } else {
            fit
        }
    }
}

impl BoxReport {
    /// Vector from the bottom face's centre to the top face's centre (px).
    pub fn vertical(&self) -> nalgebra::Vector2<f64> {
        self.shape.up * self.shape.height_px
    }

    /// Image of the top face's centre.
    pub fn top(&self) -> Point2<f64> {
        self.centroid + self.shape.up * self.shape.half_up_px
    }

    /// Image of the bottom face's centre.
    pub fn bottom(&self) -> Point2<f64> {
        self.centroid - self.shape.up * self.shape.half_down_px
    }
}

/// A fingertip pad found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PadReport {
    /// Where the images of the pad's space diagonals meet (the image of its
    /// centre, not moved by the finger hiding part of its top), when its
    /// sides could be fitted.
    pub centre: Option<Point2<f64>>,
    /// RMS line-fit residual of the sides behind `centre` (px).
    pub centre_residual_px: f64,
    /// Grey-weighted centroid.
    pub centroid: Point2<f64>,
    /// Grey-weighted area (px²).
    pub area_px: f64,
    /// Distance from the centroid of its convex hull (px).
    pub hull_offset_px: f64,
    /// Whether it was taken off a block's silhouette (else a blob of its own).
    pub merged: bool,
    /// How much smaller it is than the other pad (0 = as large): a pad
    /// partly hidden behind the other finger.
    pub hidden_fraction: f64,
}

/// Details of the last call to [`BlockExtractor::extract`], for logging and debugging.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlockReport {
    /// Binarisation level used (foreground = grey > threshold).
    pub threshold: u8,
    /// Mean background grey level.
    pub background: f64,
    /// Mean foreground grey level.
    pub foreground: f64,
    /// Blobs within the area limits.
    pub blobs: usize,
    /// Blobs not used, and why.
    pub rejected: Vec<BlobRejection>,
    /// The blocks and towers on the table, sorted by image x (`block_{i}`).
    pub blocks: Vec<BoxReport>,
    /// The held block, if any.
    pub held: Option<BoxReport>,
    /// Grey-weighted centroid of the silhouette taken for the held block,
    /// pads included ([`HELD_SILHOUETTE`]), even where `held` is `None`.
    pub held_silhouette: Option<Point2<f64>>,
    /// The fingertip pads found (free blobs and pads taken off a block).
    pub pads: Vec<PadReport>,
    /// The two pads reported as the fingertips, left to right.
    pub fingertips: Vec<PadReport>,
    /// Why the fingertips were not reported, if they were not.
    pub fingertips_missing: Option<String>,
}

/// Finds the blocks, towers, held block and fingertips; see the
/// [module documentation](self) for the features.
///
/// ```no_run
/// use uvs_vision::{
///     BlockExtractor, BlockParams, FeatureExtractor, ParamGuard, block_count, block_point,
/// };
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let image = image::open("frame.png")?.to_luma8();
/// // Parameters are checked once, into `Checked` ones; the defaults are valid.
/// let params = BlockParams::default().check(())?;
/// let mut extractor = BlockExtractor::new(params);
/// let observation = extractor.extract(&image)?;
/// for i in 0..block_count(&observation) {
///     if let Some(top) = observation.point(&block_point(i, "top")) {
///         println!("block {i}: top face centre at {}", top.position);
///     }
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug, Clone)]
pub struct BlockExtractor {
    params: Checked<BlockParams>,
    last: Option<BlockReport>,
    summary: ExtractorReport,
}

/// A fingertip pad this much smaller than the other counts as partly hidden.
pub const HIDDEN_PAD_FRACTION: f64 = 0.25;

/// Smallest image side accepted (px).
const MIN_IMAGE_SIDE: u32 = 16;

impl Default for BlockExtractor {
    /// An extractor with the default parameters (which its tests show are valid).
    fn default() -> Self {
        Self::new(Checked::defaults())
    }
}

impl BlockExtractor {
    /// An extractor with `params`, checked once (by [`ParamGuard::check`](uvs_params::ParamGuard::check)).
    pub fn new(params: Checked<BlockParams>) -> Self {
        Self {
            params,
            last: None,
            summary: ExtractorReport::default(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &BlockParams {
        &self.params
    }

    /// Details of the last extraction (also after a failure), if any.
    pub fn last_report(&self) -> Option<&BlockReport> {
        self.last.as_ref()
    }

    fn search(&mut self, image: &GrayImage) -> Result<Observation, VisionError> {
        // No report from an earlier frame may stand for this one.
        self.last = None;
        let p = BlockParams::clone(&self.params);
        let (w, h) = image.dimensions();
        let full = Rect::full(w, h);
        let lv = levels(image, full, p.fixed_threshold).ok_or_else(|| VisionError::NotFound {
            feature: BLOCKS,
            reason: "no bright objects: the image has a single grey level class".into(),
        })?;
        let mut report = BlockReport {
            threshold: lv.threshold,
            background: lv.background,
            foreground: lv.foreground,
            blobs: 0,
            rejected: Vec::new(),
            blocks: Vec::new(),
            held: None,
            held_silhouette: None,
            pads: Vec::new(),
            fingertips: Vec::new(),
            fingertips_missing: None,
        };
        if lv.contrast() < p.min_contrast {
            let reason = format!(
                "no bright objects: contrast {:.0} grey levels (foreground {:.0}, background {:.0}) below min_contrast {}",
                lv.contrast(),
                lv.foreground,
                lv.background,
                p.min_contrast
            );
            self.last = Some(report);
            return Err(VisionError::NotFound {
                feature: BLOCKS,
                reason,
            });
        }
        let blobs = find_blobs(
            image,
            lv.threshold,
            full,
            p.min_area_px.ceil() as usize,
            p.max_area_px.floor() as usize,
        );
        report.blobs = blobs.len();
        let reject = |report: &mut BlockReport, b: &Blob, reason: String| {
            let (u, v) = b.centroid();
            report.rejected.push(BlobRejection {
                area_px: b.area,
                centroid: Point2::new(u, v),
                reason,
            });
        };
        let mut pad_blobs = Vec::new();
        let mut box_blobs = Vec::new();
        for b in &blobs {
            if b.touches(full) {
                reject(&mut report, b, "touches the image border".into());
            } else if b.area as f64 <= p.pad_max_area_px {
                pad_blobs.push(b);
            } else if b.area as f64 >= p.block_min_area_px {
                box_blobs.push(b);
            } else {
                reject(
                    &mut report,
                    b,
                    format!(
                        "{} px: between pad_max_area_px {} and block_min_area_px {}",
                        b.area, p.pad_max_area_px, p.block_min_area_px
                    ),
                );
            }
        }
        let sampler = Sampler::new(image);
        let search_cut = |avoid: &dyn Fn(Point2<f64>) -> bool,
                          cut: &dyn Fn(Point2<f64>) -> bool,
                          occluded: bool,
                          runs: &[Run]|
         -> Result<BoxShape, String> {
            let s = ShapeSearch {
                params: &p,
                threshold: lv.threshold,
                contrast: lv.contrast(),
                avoid,
                cut,
                occluded,
                background: lv.background,
            };
            silhouette::analyse(&sampler, runs, &s)
        };
        let search = |avoid: &dyn Fn(Point2<f64>) -> bool, occluded: bool, runs: &[Run]| {
            search_cut(avoid, &|_| false, occluded, runs)
        };

        // Free pads, largest first.
        let pad_params = BlockParams {
            edge_search_half_width_px: p.pad_edge_search_half_width_px,
            edge_sample_spacing_px: p.edge_sample_spacing_px / 2.0,
            min_edge_points: p.pad_min_edge_points,
            polygon_epsilon_px: p.polygon_epsilon_px.min(0.8),
            min_corner_depth_px: p.min_corner_depth_px.min(1.0),
            ..p.clone()
        };
        let pad_centre = |runs: &[Run]| {
            let s = ShapeSearch {
                params: &pad_params,
                threshold: lv.threshold,
                contrast: lv.contrast(),
                avoid: &|_| false,
                cut: &|_| false,
                occluded: false,
                background: lv.background,
            };
            silhouette::cube_centre(&sampler, runs, &s)
        };
        let mut free_pads: Vec<PadReport> = pad_blobs
            .iter()
            .filter_map(|b| {
                let mut r = pad_report(image, &b.runs, lv.threshold, lv.background, false)?;
                if let Ok((c, rms)) = pad_centre(&b.runs) {
                    r.centre = Some(c);
                    r.centre_residual_px = rms;
                }
                Some(r)
            })
            .collect();
        free_pads.sort_by(|a, b| b.area_px.total_cmp(&a.area_px));

        // Blobs of several boxes overlapping in this image, each part measured.
        let part = |runs: &[Run], cuts: &[Cut]| {
            // No edge is searched along a cut: both sides of it are bright.
            let margin = p.edge_search_half_width_px + p.edge_clearance_px;
            let off_cuts = |q: Point2<f64>| {
                cuts.iter()
                    .any(|&(a, b)| crate::polygon::distance_to_segment(q, a, b) <= margin)
            };
            // A cube whose lower part the box in front hides shows its top
            // face; one in front of a box has its top face's far edges inside
            // the other's silhouette, but its lower half.
            let top_face = |e: String| {
                let s = ShapeSearch {
                    params: &p,
                    threshold: lv.threshold,
                    contrast: lv.contrast(),
                    avoid: &off_cuts,
                    cut: &off_cuts,
                    occluded: true,
                    background: lv.background,
                };
                silhouette::top_face_cube(&sampler, runs, &s)
                    .map_err(|e2| format!("{e}; from its top face: {e2}"))
                    .or_else(|e| {
                        silhouette::bottom_face_cube(&sampler, runs, &s)
                            .map_err(|e2| format!("{e}; from its lower half: {e2}"))
                    })
            };
            search_cut(&off_cuts, &off_cuts, false, runs)
                .or_else(top_face)
                .and_then(|shape| {
                    let notch = held::notch_area(runs).0;
                    box_report(image, runs, lv.threshold, lv.background, shape, notch, 0)
                })
        };
        let min_area = p.block_min_area_px.ceil() as usize;
        let several_boxes = |runs: &[Run]| {
            let min_depth = CONCAVE_DEPTH_FRACTION * (split::area(runs) as f64).sqrt();
            split_boxes(runs, &[], min_depth, min_area, 1, &part)
        };
        let mut several: Vec<Option<Vec<BoxReport>>> =
            box_blobs.iter().map(|b| several_boxes(&b.runs)).collect();

        // Notches, and (with fewer than two free pads) the pads merged with a box.
        let notches: Vec<(usize, usize)> = box_blobs
            .iter()
            .map(|b| held::notch_area(&b.runs))
            .collect();
        let keep_off = (p.edge_search_half_width_px.ceil() as u8)
            .saturating_sub(1)
            .max(1);
        // The held block's blob, how its pads come off, and its whole
        // silhouette with them.
        let mut held_pick: Option<(usize, held::PadSplit, Vec<Run>)> = None;
        if free_pads.len() < 2 {
            let mut best: Option<((usize, usize), usize, held::PadSplit)> = None;
            for (k, b) in box_blobs.iter().enumerate() {
                let notch = notches[k].0;
                let fingered = notch as f64 >= p.min_notch_area_px;
                let Some(split) = held::split_pads(
                    &b.runs,
                    p.opening_radius_px,
                    p.min_protrusion_area_px,
                    keep_off,
                )
                .or_else(|| fingered.then(|| held::PadSplit::whole(&b.runs))) else {
                    continue;
                };
                // Boxes overlapping in the image are not a held one (a
                // sliver of the one behind can pass for a pad).
                if several[k].is_some() || split.pads.is_empty() && !fingered {
                    continue;
                }
                let score = (split.pads.len(), notch);
                if best.as_ref().is_none_or(|(s, _, _)| score > *s) {
                    best = Some((score, k, split));
                }
            }
            held_pick = best.map(|(_, k, split)| (k, split, box_blobs[k].runs.clone()));
        } else if let [a, b] = two_pads(&pad_blobs, &free_pads).as_slice() {
            // Pads pressed on a block's sides seen edge on stay blobs of their
            // own, a blurred gap from it: a block touching both is held.
            for (k, bx) in box_blobs.iter().enumerate() {
                if held::gap(&bx.runs, a) <= p.max_pad_gap_px
                    && held::gap(&bx.runs, b) <= p.max_pad_gap_px
                {
                    let whole = [bx.runs.as_slice(), a, b].concat();
                    held_pick =
                        held::PadSplit::beside(&bx.runs, &[a, b], keep_off).map(|s| (k, s, whole));
                    break;
                }
            }
        }

        // The boxes on the table.
        let mut blocks = Vec::new();
        for (k, b) in box_blobs.iter().enumerate() {
            if held_pick.as_ref().is_some_and(|(hk, ..)| *hk == k) {
                continue;
            }
            if let Some(parts) = several[k].take() {
                blocks.extend(parts);
                continue;
            }
            let (notch, missed) = notches[k];
            let fraction = missed as f64 / (b.area + missed) as f64;
            if fraction > p.max_notch_fraction {
                reject(
                    &mut report,
                    b,
                    format!(
                        "{:.0} % of its convex hull is missing (occluded or not one box), more than max_notch_fraction {}",
                        100.0 * fraction,
                        p.max_notch_fraction
                    ),
                );
                continue;
            }
            // A notch is a finger's, so that part of the box may be hidden,
            // where the finger's grey fills it; the table between two
            // boxes' silhouettes is no finger.
            let occluded = notch as f64 >= p.min_notch_area_px
                && held::notch_grey(image, &b.runs)
                    .is_some_and(|g| g > lv.background + p.occluder_grey_margin);
            match search(&|_| false, occluded, &b.runs).and_then(|shape| {
                box_report(image, &b.runs, lv.threshold, lv.background, shape, notch, 0)
            }) {
                Ok(r) => blocks.push(r),
                Err(e) => reject(&mut report, b, format!("not a box silhouette: {e}")),
            }
        }
        blocks.sort_by(|a, b| a.centroid.x.total_cmp(&b.centroid.x));

        // The held block, measured without its pads.
        let mut merged_pads = Vec::new();
        if let Some((k, split, whole)) = &held_pick {
            let b = box_blobs[*k];
            report.held_silhouette =
                moments::weighted_area(image, whole, lv.threshold, lv.background)
                    .map(|w| w.centroid);
            let avoid = |q: Point2<f64>| split.near_pad(q);
            let held_report = |shape| {
                box_report(
                    image,
                    &split.block,
                    lv.threshold,
                    lv.background,
                    shape,
                    notches[*k].0,
                    split.pads.len(),
                )
            };
            merged_pads = split
                .pads
                .iter()
                .filter_map(|runs| pad_report(image, runs, lv.threshold, lv.background, true))
                .collect();
            // The held block overlapping blocks behind or below it in this
            // image: of the boxes the silhouette cuts into, the one nearest
            // the pads is held, the others stand on the table.
            let parts = several_boxes(&split.block);
            let pads_at: Vec<Point2<f64>> = (free_pads.iter().take(2).chain(&merged_pads))
                .map(PadReport::point)
                .collect();
            let result = match (parts, pads_at.is_empty()) {
                (Some(mut parts), false) => {
                    let to_pads = |r: &BoxReport| -> f64 {
                        pads_at.iter().map(|q| (r.centroid - q).norm()).sum()
                    };
                    let k = (0..parts.len())
                        .min_by(|&i, &j| to_pads(&parts[i]).total_cmp(&to_pads(&parts[j])))
                        .unwrap_or(0);
                    let held = parts.remove(k);
                    blocks.extend(parts);
                    blocks.sort_by(|a, b| a.centroid.x.total_cmp(&b.centroid.x));
                    Ok(BoxReport {
                        pads_removed: split.pads.len(),
                        ..held
                    })
                }
                _ => search(&avoid, true, &split.block).and_then(held_report),
            };
            // Fingers along the vertical sides: the block is centred between
            // the pads across (not always along the vertical: a grasp may
            // hold it high); its vertical from the other blocks'.
            let pads_seen: Vec<&PadReport> = if free_pads.len() >= 2 {
                free_pads.iter().take(2).collect()
            } else {
                free_pads.iter().chain(&merged_pads).collect()
            };
            let result = match (result, pads_seen.as_slice()) {
                (Err(e), [a, c]) if a.hidden_fraction_of(c) < HIDDEN_PAD_FRACTION => {
                    // A point on the block's vertical axis: without a finger in
                    // front the silhouette's own centroid (the pads taken
                    // off); else the pads' midpoint.
                    let area =
                        moments::weighted_area(image, &split.block, lv.threshold, lv.background);
                    let on_axis = match area {
                        Some(w)
                            if (held::notch_area(&split.block).0 as f64) < p.min_notch_area_px =>
                        {
                            w.centroid
                        }
                        _ => midpoint_3d(a.point(), a.area_px, c.point(), c.area_px),
                    };
                    let up = mean_up(&blocks);
                    let s = ShapeSearch {
                        params: &p,
                        threshold: lv.threshold,
                        contrast: lv.contrast(),
                        avoid: &|_| false,
                        cut: &|_| false,
                        occluded: true,
                        background: lv.background,
                    };
                    silhouette::column_box(&sampler, on_axis, up, &s)
                        .map_err(|e2| format!("{e}; between the pads: {e2}"))
                        .and_then(held_report)
                }
                (r, _) => r,
            };
            // Last, the hull's centroid: the centre without a vertical.
            let result = result.or_else(|e| {
                silhouette::hull_box(&held::hull(&b.runs))
                    .ok_or(e)
                    .and_then(held_report)
            });
            match result {
                Ok(r) => report.held = Some(r),
                Err(e) => reject(&mut report, b, format!("held block: {e}")),
            }
        }

        // Fingertips: two free pads, else the free and merged ones together.
        let mut pads: Vec<PadReport> = if free_pads.len() >= 2 {
            free_pads.iter().take(2).cloned().collect()
        } else {
            let mut v: Vec<PadReport> = free_pads
                .iter()
                .chain(merged_pads.iter())
                .cloned()
                .collect();
            v.sort_by(|a, b| b.area_px.total_cmp(&a.area_px));
            v.truncate(2);
            v
        };
        pads.sort_by(|a, b| a.point().x.total_cmp(&b.point().x));
        // A pad much smaller than the other is partly hidden (behind the
        // other finger when the finger line points at the camera).
        let biggest = pads.iter().map(|q| q.area_px).fold(0.0, f64::max);
        for q in &mut pads {
            q.hidden_fraction = (1.0 - q.area_px / biggest).max(0.0);
        }
        if pads.len() < 2 {
            report.fingertips_missing = Some(format!(
                "{} free pad blob(s), {} pad(s) taken off a held block",
                free_pads.len(),
                merged_pads.len()
            ));
        }
        for extra in free_pads.iter().skip(2) {
            report.rejected.push(BlobRejection {
                area_px: extra.area_px.round() as usize,
                centroid: extra.centroid,
                reason: "a third pad-sized blob (the two largest are the fingertips)".into(),
            });
        }

        let mut obs = Observation::default();
        if let [a, b] = pads.as_slice() {
            let point = |name: &str, position: Point2<f64>, residual_px: f64| PointFeature {
                name: name.to_string(),
                position,
                residual_px,
                sigma_px: None,
            };
            let (pa, pb) = (a.point(), b.point());
            let residual = a.residual_px().max(b.residual_px());
            let mid = midpoint_3d(pa, a.area_px, pb, b.area_px);
            obs.points.push(point(FINGERTIP_0, pa, a.residual_px()));
            obs.points.push(point(FINGERTIP_1, pb, b.residual_px()));
            obs.points.push(point(HAND, mid, residual));
            obs.lines.push(LineFeature {
                name: FINGERS.to_string(),
                start: pa,
                end: pb,
                residual_px: residual,
            });
        }
        if let ([lone], []) = (pads.as_slice(), merged_pads.as_slice()) {
            obs.points.push(PointFeature {
                name: LONE_FINGERTIP.into(),
                position: lone.point(),
                residual_px: lone.residual_px(),
                sigma_px: None,
            });
        }
        for (i, r) in blocks.iter().enumerate() {
            let names = [
                block_point(i, "centroid"),
                block_point(i, "top"),
                block_point(i, "bottom"),
                block_line(i, "vertical"),
                block_line(i, "edge_0"),
                block_line(i, "edge_1"),
            ];
            push_box(&mut obs, r, &names);
        }
        if let Some(position) = report.held_silhouette {
            obs.points.push(PointFeature {
                name: HELD_SILHOUETTE.into(),
                position,
                residual_px: 0.0,
                sigma_px: None,
            });
        }
        if let Some(r) = &report.held {
            let names = [
                HELD_CENTROID,
                HELD_TOP,
                HELD_BOTTOM,
                HELD_VERTICAL,
                HELD_EDGE_0,
                HELD_EDGE_1,
            ]
            .map(String::from);
            if r.shape.centre_source == CentreSource::Hull {
                obs.points.push(PointFeature {
                    name: HELD_CENTROID.into(),
                    position: r.centroid,
                    residual_px: (r.area_centroid - r.centroid).norm(),
                    sigma_px: None,
                });
            } else {
                push_box(&mut obs, r, &names);
            }
        }
        report.blocks = blocks;
        report.pads = free_pads.into_iter().chain(merged_pads).collect();
        if pads.len() == 2 {
            report.fingertips = pads;
        }
        let empty = obs.points.is_empty();
        let summary = if empty {
            let mut reason = format!("no blocks and no fingertips among {} blob(s)", report.blobs);
            for r in report.rejected.iter().take(3) {
                reason.push_str(&format!(
                    "; blob of {} px at ({:.0}, {:.0}): {}",
                    r.area_px, r.centroid.x, r.centroid.y, r.reason
                ));
            }
            Some(reason)
        } else {
            None
        };
        self.last = Some(report);
        match summary {
            Some(reason) => Err(VisionError::NotFound {
                feature: BLOCKS,
                reason,
            }),
            None => Ok(obs),
        }
    }
}

/// The mean image direction of the blocks' verticals (straight up with none).
fn mean_up(blocks: &[BoxReport]) -> nalgebra::Vector2<f64> {
    let sum: nalgebra::Vector2<f64> = blocks.iter().map(|b| b.shape.up).sum();
    if sum.norm() > 0.5 {
        sum / sum.norm()
    } else {
        nalgebra::Vector2::new(0.0, -1.0)
    }
}

/// The image of the 3-D midpoint between two equal cubes seen at `pa` and
/// `pb` with image areas `area_a` and `area_b`. Under perspective the image
/// of the midpoint is the average of the images weighted by depth, and a
/// cube's image scale (the square root of its area) is inversely
/// proportional to its depth. The plain image midpoint is off by up to a
/// pixel for pads 80 mm apart 1.2 m away.
fn midpoint_3d(pa: Point2<f64>, area_a: f64, pb: Point2<f64>, area_b: f64) -> Point2<f64> {
    let (wa, wb) = (1.0 / area_a.max(1.0).sqrt(), 1.0 / area_b.max(1.0).sqrt());
    Point2::from((pa.coords * wa + pb.coords * wb) / (wa + wb))
}

/// The runs of the two largest free pads (`free` is sorted largest first
/// and made from `blobs` in order of their areas).
fn two_pads<'a>(blobs: &[&'a Blob], free: &[PadReport]) -> Vec<&'a [Run]> {
    if free.len() < 2 {
        return Vec::new();
    }
    let mut by_area: Vec<&&Blob> = blobs.iter().collect();
    by_area.sort_by_key(|b| std::cmp::Reverse(b.area));
    by_area.iter().take(2).map(|b| b.runs.as_slice()).collect()
}

/// The weighted centroid of a pad and its offset from its hull's centroid.
fn pad_report(
    image: &GrayImage,
    runs: &[Run],
    threshold: u8,
    background: f64,
    merged: bool,
) -> Option<PadReport> {
    let w = moments::weighted_area(image, runs, threshold, background)?;
    let boundary = outer_boundary(runs);
    let pts: Vec<imageproc::point::Point<f64>> = boundary
        .iter()
        .map(|q| imageproc::point::Point::new(q.x, q.y))
        .collect();
    let hull: Vec<Point2<f64>> = imageproc::geometry::convex_hull(pts)
        .into_iter()
        .map(|q| Point2::new(q.x, q.y))
        .collect();
    let offset = hull_centroid(&hull).map_or(0.0, |c| (c - w.centroid).norm());
    Some(PadReport {
        centre: None,
        centre_residual_px: 0.0,
        centroid: w.centroid,
        area_px: w.area,
        hull_offset_px: offset,
        merged,
        hidden_fraction: 0.0,
    })
}

fn hull_centroid(poly: &[Point2<f64>]) -> Option<Point2<f64>> {
    let n = poly.len();
    if n < 3 {
        return None;
    }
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

/// A concave point of a silhouette at least this fraction of its size
/// (the square root of its area) deep is where two boxes' silhouettes cross
/// (see [`split`]). A lone box has none; a tower whose cubes do not line up
/// has steps of a few percent of its size.
const CONCAVE_DEPTH_FRACTION: f64 = 0.1;

/// A cut through a silhouette of several boxes, between two concave points.
type Cut = (Point2<f64>, Point2<f64>);

/// Measures one part of a silhouette cut apart (its runs, the cuts) as a box.
type MeasurePart<'a> = dyn Fn(&[Run], &[Cut]) -> Result<BoxReport, String> + 'a;

/// Concave points tried as the ends of a cut, deepest first.
const MAX_CONCAVE_POINTS: usize = 4;

/// `runs` as several boxes: cut between two of its concave points (nearest
/// pairs first), each part at least `min_area` pixels and measured as a
/// box by `measure`, or cut again (`cuts_left` more times); `None` where no
/// cut gives boxes only (see [`split`]).
fn split_boxes(
    runs: &[Run],
    cuts: &[Cut],
    min_depth: f64,
    min_area: usize,
    cuts_left: usize,
    measure: &MeasurePart<'_>,
) -> Option<Vec<BoxReport>> {
    let points = split::concave_points(runs, min_depth);
    let points = &points[..points.len().min(MAX_CONCAVE_POINTS)];
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for i in 0..points.len() {
        for j in i + 1..points.len() {
            pairs.push(((points[i].0 - points[j].0).norm(), i, j));
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    pairs.into_iter().find_map(|(_, i, j)| {
        let (a, b) = (points[i].0, points[j].0);
        let parts = split::cut(runs, a, b);
        if parts.iter().any(|part| split::area(part) < min_area) {
            return None;
        }
        let cuts: Vec<Cut> = cuts.iter().copied().chain([(a, b)]).collect();
        let mut boxes = Vec::new();
        for part in &parts {
            let again = (cuts_left > 0)
                .then(|| split_boxes(part, &cuts, min_depth, min_area, cuts_left - 1, measure))
                .flatten();
            boxes.extend(again.or_else(|| measure(part, &cuts).ok().map(|b| vec![b]))?);
        }
        Some(boxes)
    })
}

fn box_report(
    image: &GrayImage,
    runs: &[Run],
    threshold: u8,
    background: f64,
    shape: BoxShape,
    notch_px: usize,
    pads_removed: usize,
) -> Result<BoxReport, String> {
    let w = moments::weighted_area(image, runs, threshold, background)
        .ok_or_else(|| "empty silhouette".to_string())?;
    Ok(BoxReport {
        centroid: shape.centre,
        area_centroid: w.centroid,
        area_px: w.area,
        notch_px,
        pads_removed,
        shape,
    })
}

fn push_box(obs: &mut Observation, r: &BoxReport, names: &[String; 6]) {
    let s = &r.shape;
    let vertical_residual = (s.residual_px.powi(2) + (s.height_spread_px / 2.0).powi(2)).sqrt();
    let centroid_residual = (r.area_centroid - s.polygon_centroid).norm();
    let (top, bottom) = (r.top(), r.bottom());
    for (name, position, residual_px) in [
        (&names[0], r.centroid, centroid_residual),
        (&names[1], top, vertical_residual),
        (&names[2], bottom, vertical_residual),
    ] {
        obs.points.push(PointFeature {
            name: name.clone(),
            position,
            residual_px,
            sigma_px: None,
        });
    }
    obs.lines.push(LineFeature {
        name: names[3].clone(),
        start: bottom,
        end: top,
        residual_px: vertical_residual,
    });
    for (k, side) in s.top_edges().into_iter().take(2).enumerate() {
        obs.lines.push(LineFeature {
            name: names[4 + k].clone(),
            start: side.start,
            end: side.end,
            residual_px: side.rms_px,
        });
    }
}

impl FeatureExtractor for BlockExtractor {
    fn extract(&mut self, image: &GrayImage) -> Result<Observation, VisionError> {
        self.summary = ExtractorReport::default();
        let (w, h) = image.dimensions();
        if w < MIN_IMAGE_SIDE || h < MIN_IMAGE_SIDE {
            self.last = None;
            return Err(VisionError::InvalidImage {
                reason: format!("{w} x {h} px is smaller than {MIN_IMAGE_SIDE} x {MIN_IMAGE_SIDE}"),
            });
        }
        let result = self.search(image);
        let last = self.last.as_ref();
        self.summary = ExtractorReport {
            search: Some(SearchKind::Full),
            blobs: last.map_or(0, |r| r.blobs),
            rejected_blobs: last.map_or(0, |r| r.rejected.len()),
            max_residual_px: result.as_ref().ok().and_then(ExtractorReport::max_residual),
            split_merged: 0,
            centre_fallbacks: last.map_or(0, |r| {
                r.blocks
                    .iter()
                    .chain(&r.held)
                    .filter(|b| b.shape.centre_source != CentreSource::Diagonals)
                    .count()
            }),
        };
        result
    }

    /// The whole image is always searched; the blobs found and rejected, the
    /// worst residual among the features delivered, and the boxes whose
    /// centre came from a fallback construction rather than the diagonals.
    fn report(&self) -> ExtractorReport {
        self.summary.clone()
    }
}

#[cfg(test)]
mod report_tests {
    use super::*;
    use crate::synth::{Cam, Cuboid, Rng, render_faces, scene_faces};
    use nalgebra::Point3;

    #[test]
    fn the_report_summarises_the_last_extraction() {
        let cam = Cam::looking_at(
            Point3::new(0.0, 0.0, 20.0),
            1200.0,
            30.0,
            10.0,
            0.0,
            1930.0,
            (384.0, 288.0),
        );
        let groups: Vec<Vec<Cuboid>> = [-90.0, 0.0, 90.0]
            .iter()
            .map(|&x| vec![Cuboid::cube(x, 0.0, 40.0, 20.0)])
            .collect();
        let mut rng = Rng::new(3);
        let img = render_faces(
            (768, 576),
            &scene_faces(&cam, &groups),
            25.0,
            0.7,
            2.0,
            &mut rng,
        );
        let mut ex = BlockExtractor::default();
        assert_eq!(ex.report(), ExtractorReport::default());
        let obs = ex.extract(&img).expect("three blocks");
        assert_eq!(block_count(&obs), 3);
        let (r, last) = (ex.report(), ex.last_report().expect("report"));
        assert_eq!(r.search, Some(SearchKind::Full));
        assert!(r.blobs >= 3 && r.blobs == last.blobs);
        assert_eq!(r.rejected_blobs, last.rejected.len());
        assert_eq!(r.max_residual_px, ExtractorReport::max_residual(&obs));
        assert!(r.max_residual_px.is_some());
        let fallbacks = last
            .blocks
            .iter()
            .filter(|b| b.shape.centre_source != CentreSource::Diagonals)
            .count();
        assert_eq!(r.centre_fallbacks, fallbacks);
        assert_eq!(r.split_merged, 0);
        // Nothing bright: searched, nothing found, no stale report.
        let flat = GrayImage::from_pixel(64, 48, image::Luma([25]));
        assert_eq!(ex.extract(&flat).map_err(|e| e.kind()), Err("not-found"));
        let r = ex.report();
        assert_eq!(
            (r.search, r.blobs, r.max_residual_px),
            (Some(SearchKind::Full), 0, None)
        );
        assert!(ex.last_report().is_none());
        // Not searched at all: nothing known.
        let tiny = GrayImage::new(8, 8);
        assert_eq!(
            ex.extract(&tiny).map_err(|e| e.kind()),
            Err("invalid-image")
        );
        assert_eq!(ex.report(), ExtractorReport::default());
    }
}
