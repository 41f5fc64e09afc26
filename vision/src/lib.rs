//! # uvs-vision: pixels to image features
//!
//! This crate turns one 8-bit grey camera image into named image points with
//! sub-pixel accuracy. The scene is a set of bright, flat triangles on a dark
//! background:
//!
//! * [`HAND_TIP`]: the tip of the triangle hanging from the robot hand
//!   (apex pointing **down** in the image);
//! * [`TARGET_TIP`]: the tip of the triangle standing on the table
//!   (apex pointing **up**).
//!
//! ## Pipeline (one module per step)
//!
//! 1. [`threshold`]: grey histogram; the background level and its noise,
//!    and a detection level that noise alone rarely reaches (Otsu's level,
//!    for the blocks, too).
//! 2. [`blobs`]: run-length connected components of the foreground;
//!    [`segment`]: each blob cut again at its own mid level (half-way
//!    between its foreground and the background around it), so its outline
//!    is where its edge is, whatever its contrast and blur.
//! 3. [`contour`]: the outer boundary of a blob.
//! 4. [`polygon`]: Douglas-Peucker approximation and the three dominant
//!    corners of a boundary; [`shape`]: whether the boundary is a triangle,
//!    by straight lines fitted between those corners and tests relative to
//!    the blob's own size and noise (discs, squares, bars and other
//!    polygons fail them).
//! 5. [`triangles`]: which blobs are triangles, and the splitting of a merged
//!    "hourglass" blob (hand tip touching target tip) at any angle;
//!    [`orientation`]: which corner of each is the apex and which way it
//!    points, chosen for all triangles together so that a camera rolled by up
//!    to about 50 degrees is no problem.
//! 6. [`edges`]: sub-pixel edge points (mid-level crossings of intensity
//!    profiles), total-least-squares lines and their intersections;
//!    [`tip`]: the blur of each triangle's edges, measured; the two sides
//!    next to an apex, searched with profiles and clearances as wide as that
//!    blur needs, and their intersection; [`wedge`]: for slivers and
//!    triangles blurred wide against their size, the tip from a fitted model
//!    of the blurred wedge's grey values instead.
//! 7. [`extractor`]: [`TriangleTipExtractor`], which chains the steps and
//!    implements [`FeatureExtractor`].
//!
//! The second experiment (pick up and stack three blocks) has its own
//! extractor, [`BlockExtractor`] in [`blocks`]: fingertip pads, shaded boxes
//! (blocks and towers) with their centroids, verticals and top edges, and the
//! block held in the hand. It reuses steps 1-4 and 6.
//!
//! ## Coordinates
//!
//! Continuous image coordinates `(u, v) = (column, row)`, `v` pointing down.
//! Pixel `(i, j)` covers `[i, i+1) x [j, j+1)`; its centre is at
//! `(i + 0.5, j + 0.5)`. Points are returned as [`nalgebra::Point2`] with
//! `x = u`, `y = v`.

pub mod blobs;
pub mod blocks;
pub mod contour;
pub mod edges;
pub mod extractor;
pub mod orientation;
pub mod params;
pub mod polygon;
pub mod segment;
pub mod shape;
pub mod threshold;
pub mod tip;
mod track;
pub mod triangles;
pub mod wedge;

#[cfg(test)]
mod accuracy_tests;
#[cfg(test)]
mod clutter_tests;
#[cfg(test)]
mod roll_tests;
#[cfg(test)]
mod scale_tests;
#[cfg(test)]
mod sliver_tests;
#[cfg(test)]
mod synth;

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

pub use blocks::{
    BLOCKS, BlockExtractor, BlockParams, BlockReport, FINGERS, FINGERTIP_0, FINGERTIP_1, HAND,
    HELD_BOTTOM, HELD_CENTROID, HELD_EDGE_0, HELD_EDGE_1, HELD_SILHOUETTE, HELD_TOP, HELD_VERTICAL,
    LONE_FINGERTIP, block_count, block_line, block_point,
};
pub use extractor::{ExtractionReport, SideReport, TriangleReport, TriangleTipExtractor};
pub use params::TriangleTipParams;
pub use uvs_params::{Checked, ParamError, ParamGuard};

/// Name of the hand triangle's tip (apex pointing down in the image).
pub const HAND_TIP: &str = "hand_tip";
/// Name of the target triangle's tip (apex pointing up in the image).
pub const TARGET_TIP: &str = "target_tip";

/// A named image point found by an extractor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointFeature {
    /// Feature name, e.g. [`HAND_TIP`].
    pub name: String,
    /// Position in continuous image coordinates (`x = u` column, `y = v` row), px.
    pub position: Point2<f64>,
    /// Quality: RMS distance of the edge points used from their fitted lines, px.
    pub residual_px: f64,
    /// Standard deviation of the position's x and y that the extractor's
    /// own fit explains, px (`None`: the extractor does not estimate it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_px: Option<[f64; 2]>,
}

/// A named image line segment found by an extractor (an edge, or the line
/// between two features), oriented from `start` to `end`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LineFeature {
    /// Feature name, e.g. `"fingers"`.
    pub name: String,
    /// Start point in continuous image coordinates, px.
    pub start: Point2<f64>,
    /// End point in continuous image coordinates, px.
    pub end: Point2<f64>,
    /// Quality: RMS distance of the edge points used from the line, px.
    pub residual_px: f64,
}

/// What an extractor found in one image.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// The points found, in no particular order.
    pub points: Vec<PointFeature>,
    /// The lines found, in no particular order.
    #[serde(default)]
    pub lines: Vec<LineFeature>,
    /// The image of the vertical where the features are, as its tilt from
    /// the image's y axis (degrees, the convention of [`orientation`]:
    /// content rotated by `a` adds `a`), when the extractor measures it (the
    /// triangle extractor: the plates' common axis tilt).
    #[serde(default)]
    pub vertical_tilt_deg: Option<f64>,
}

impl Observation {
    /// The point called `name`, if it was found.
    pub fn point(&self, name: &str) -> Option<&PointFeature> {
        self.points.iter().find(|p| p.name == name)
    }

    /// The line called `name`, if it was found.
    pub fn line(&self, name: &str) -> Option<&LineFeature> {
        self.lines.iter().find(|l| l.name == name)
    }
}

/// Why an extractor could not deliver its features.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VisionError {
    /// A feature was not found in the image.
    #[error("{feature} not found: {reason}")]
    NotFound {
        /// The feature that is missing, e.g. [`HAND_TIP`].
        feature: &'static str,
        /// What was seen instead.
        reason: String,
    },
    /// Several image structures could be the feature and none clearly wins.
    #[error("{feature} is ambiguous ({candidates} candidates): {reason}")]
    Ambiguous {
        /// The feature concerned.
        feature: &'static str,
        /// How many candidates were found.
        candidates: usize,
        /// Details of the candidates.
        reason: String,
    },
    /// The image cannot be processed at all (too small). An image without
    /// bright objects gives [`VisionError::NotFound`].
    #[error("unusable image: {reason}")]
    InvalidImage {
        /// What is wrong with it.
        reason: String,
    },
}

impl VisionError {
    /// Every [`kind`](Self::kind) name, in the order of the variants.
    pub const KINDS: [&'static str; 3] = ["not-found", "ambiguous", "invalid-image"];

    /// The variant's kebab-case name, without its details: `"not-found"`,
    /// `"ambiguous"` or `"invalid-image"`; a key for
    /// counting failed frames by kind.
    pub fn kind(&self) -> &'static str {
        match self {
            VisionError::NotFound { .. } => "not-found",
            VisionError::Ambiguous { .. } => "ambiguous",
            VisionError::InvalidImage { .. } => "invalid-image",
        }
    }
}

/// How an extractor searched its last image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SearchKind {
    /// The whole image was searched (no region of interest to try).
    Full,
    /// Only the region of interest around the previous detections was
    /// searched, and that was enough.
    Roi,
    /// The region of interest was searched and failed, then the whole image
    /// (the fallback path; the outcome is the whole image's).
    RoiThenFull,
    /// Nothing was searched: the features were followed by their edges from
    /// where the last image had them (the triangle extractor's
    /// `track_window_px`).
    Tracked,
}

impl SearchKind {
    /// The kebab-case name (as serialised), e.g. `"roi-then-full"`: a key in summaries.
    pub fn as_str(&self) -> &'static str {
        match self {
            SearchKind::Full => "full",
            SearchKind::Roi => "roi",
            SearchKind::RoiThenFull => "roi-then-full",
            SearchKind::Tracked => "tracked",
        }
    }
}

/// A small summary of an extractor's last [`extract`](FeatureExtractor::extract),
/// for the trial record to count per frame; success or failure and its kind
/// come with the result itself ([`VisionError::kind`]). Only what the
/// extractors compute anyway: the full details are in their own reports
/// ([`TriangleTipExtractor::last_report`], [`BlockExtractor::last_report`]).
///
/// The [`Default`] (`search: None`, all counts 0) means nothing is known: no
/// image yet, an image or parameters that could not be used, or an
/// extractor that does not report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ExtractorReport {
    /// How the image was searched; `None` when it was not searched.
    pub search: Option<SearchKind>,
    /// Foreground blobs within the area limits (in the area searched last).
    pub blobs: usize,
    /// Of those, the blobs not used: not a triangle (or tilted too far), not
    /// a box or pad.
    pub rejected_blobs: usize,
    /// The largest quality figure ([`PointFeature::residual_px`],
    /// [`LineFeature::residual_px`]) among the features delivered, px;
    /// `None` when the extraction failed or delivered none.
    pub max_residual_px: Option<f64>,
    /// Triangles cut out of a merged "hourglass" blob (the hand's tip touching
    /// the target's); always 0 from the block extractor.
    pub split_merged: usize,
    /// Boxes (blocks, towers, the held block) whose centre could not be found
    /// from the diagonals and came from a fallback construction
    /// ([`blocks::CentreSource`] other than `Diagonals`); always 0 from the
    /// triangle extractor.
    pub centre_fallbacks: usize,
}

impl ExtractorReport {
    /// The largest residual among the points and lines of `observation`, if any.
    pub fn max_residual(observation: &Observation) -> Option<f64> {
        observation
            .points
            .iter()
            .map(|p| p.residual_px)
            .chain(observation.lines.iter().map(|l| l.residual_px))
            .reduce(f64::max)
    }
}

/// The extractor trait: one image in, an observation out.
///
/// `extract` takes `&mut self` so that implementations may keep state between
/// frames (e.g. regions of interest around previous detections).
pub trait FeatureExtractor: Send {
    /// Finds the features in `image`.
    fn extract(&mut self, image: &image::GrayImage) -> Result<Observation, VisionError>;

    /// A summary of the last [`extract`](Self::extract) (also after a
    /// failure). The default, for extractors that keep none, is
    /// [`ExtractorReport::default`]: nothing known.
    fn report(&self) -> ExtractorReport {
        ExtractorReport::default()
    }

    /// Forget what earlier frames told (a region of interest, where the
    /// features were), so the next frame is searched afresh. The default,
    /// for extractors that keep nothing between frames, does nothing.
    fn forget(&mut self) {}
}
