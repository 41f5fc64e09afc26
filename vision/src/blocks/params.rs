//! Parameters of the [`BlockExtractor`](crate::BlockExtractor).

use crate::params::{check, positive};
use serde::{Deserialize, Serialize};
use uvs_params::{ParamError, ParamGuard};

/// Parameters of the block extractor. Every field has a default, so a
/// configuration file only needs to name the fields it changes. The size
/// limits suit the default scene: blocks 55-75 px across, fingertip pads
/// about 15 px, in a 768 x 576 image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct BlockParams {
    /// Fixed binarisation level (foreground = grey > level); `None` uses the Otsu level of each image.
    pub fixed_threshold: Option<u8>,
    /// Smallest accepted difference between mean foreground and background grey levels.
    pub min_contrast: f64,
    /// Blobs with fewer foreground pixels than this are ignored as noise specks (px²).
    pub min_area_px: f64,
    /// Blobs up to this many pixels are fingertip pad candidates (px²).
    pub pad_max_area_px: f64,
    /// Blobs with at least this many pixels are block (or tower) candidates (px²).
    pub block_min_area_px: f64,
    /// Blobs with more pixels than this are ignored (px²).
    pub max_area_px: f64,
    /// Douglas-Peucker tolerance of the silhouette polygon that finds a box's sides (px).
    pub polygon_epsilon_px: f64,
    /// Largest tilt from the image vertical of a box's vertical sides, degrees (camera roll plus perspective).
    pub max_vertical_tilt_deg: f64,
    /// A bend of the silhouette above the vertical sides (or below them) shallower than this is read as a single side, as in a face-on view (px).
    pub min_corner_depth_px: f64,
    /// Half length of the intensity profile searched across a side for its edge (px).
    pub edge_search_half_width_px: f64,
    /// Spacing of the edge samples along a side (px).
    pub edge_sample_spacing_px: f64,
    /// Clearance kept between a search profile and a corner of the silhouette (px).
    pub edge_clearance_px: f64,
    /// Smallest number of edge points on a line of a side.
    pub min_edge_points: usize,
    /// Edge points farther than this from the best line through a side are not on it (px).
    pub line_inlier_px: f64,
    /// Edge points farther than this many robust standard deviations from their line are dropped.
    pub outlier_sigma: f64,
    /// A side whose RMS line-fit residual exceeds this is not used (px).
    pub max_residual_px: f64,
    /// An edge whose dark side is brighter than the background by more than this is the edge of a dark finger in front of the object, not the object's silhouette (grey levels; the fingers are about 10 above the table).
    pub occluder_grey_margin: f64,
    /// Smallest grey-level step from a side face up into the (brighter) top face that is measured as the top face's edge.
    pub min_face_contrast: f64,
    /// Spacing of the profiles along the vertical that measure a box's height (px).
    pub scan_spacing_px: f64,
    /// Smallest number of good height profiles; with fewer the height comes from the silhouette's corners.
    pub min_scans: usize,
    /// Half length of the edge profiles across a fingertip pad's sides (px; pads are small).
    pub pad_edge_search_half_width_px: f64,
    /// Smallest number of edge points on a line of a fingertip pad's side.
    pub pad_min_edge_points: usize,
    /// Radius of the morphological opening that takes the fingertip pads off a held block's silhouette: more than half a pad, less than half a block (px).
    pub opening_radius_px: u8,
    /// Smallest part of a silhouette removed by the opening that counts as a fingertip pad (px²).
    pub min_protrusion_area_px: f64,
    /// Two pad blobs within this distance of a block's silhouette (pads pressed on its sides, seen edge on) make it the held block (px).
    pub max_pad_gap_px: f64,
    /// Smallest dark notch in a box silhouette (convex hull minus silhouette) that counts as a finger in front of it (px²).
    pub min_notch_area_px: f64,
    /// Largest fraction of its convex hull a box silhouette may miss (occluded by fingers) and still be measured.
    pub max_notch_fraction: f64,
}

impl Default for BlockParams {
    fn default() -> Self {
        Self {
            fixed_threshold: None,
            min_contrast: 40.0,
            min_area_px: 40.0,
            pad_max_area_px: 900.0,
            block_min_area_px: 1200.0,
            max_area_px: 100_000.0,
            polygon_epsilon_px: 1.2,
            max_vertical_tilt_deg: 20.0,
            min_corner_depth_px: 1.5,
            edge_search_half_width_px: 4.0,
            edge_sample_spacing_px: 1.0,
            edge_clearance_px: 2.0,
            min_edge_points: 6,
            line_inlier_px: 0.3,
            outlier_sigma: 3.0,
            max_residual_px: 0.6,
            occluder_grey_margin: 5.0,
            min_face_contrast: 12.0,
            scan_spacing_px: 1.5,
            min_scans: 4,
            pad_edge_search_half_width_px: 3.0,
            pad_min_edge_points: 4,
            opening_radius_px: 10,
            min_protrusion_area_px: 30.0,
            max_pad_gap_px: 3.0,
            min_notch_area_px: 60.0,
            max_notch_fraction: 0.3,
        }
    }
}

fn in_range(value: f64, lo: f64, hi: f64, field: &'static str) -> Result<(), ParamError> {
    check(
        value.is_finite() && (lo..=hi).contains(&value),
        field,
        || format!("must be in [{lo}, {hi}], got {value}"),
    )
}

impl ParamGuard for BlockParams {
    type Context = ();

    /// Checks that every value is in its range; the error names the first bad field.
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        in_range(self.min_contrast, 0.0, 255.0, "min_contrast")?;
        positive(self.min_area_px, "min_area_px")?;
        check(
            self.pad_max_area_px.is_finite() && self.pad_max_area_px >= self.min_area_px,
            "pad_max_area_px",
            || {
                format!(
                    "must be finite and >= min_area_px ({}), got {}",
                    self.min_area_px, self.pad_max_area_px
                )
            },
        )?;
        check(
            self.block_min_area_px.is_finite() && self.block_min_area_px > self.pad_max_area_px,
            "block_min_area_px",
            || {
                format!(
                    "must be finite and > pad_max_area_px ({}), got {}",
                    self.pad_max_area_px, self.block_min_area_px
                )
            },
        )?;
        check(
            self.max_area_px.is_finite() && self.max_area_px > self.block_min_area_px,
            "max_area_px",
            || {
                format!(
                    "must be finite and > block_min_area_px ({}), got {}",
                    self.block_min_area_px, self.max_area_px
                )
            },
        )?;
        positive(self.polygon_epsilon_px, "polygon_epsilon_px")?;
        check(
            self.max_vertical_tilt_deg.is_finite()
                && self.max_vertical_tilt_deg > 0.0
                && self.max_vertical_tilt_deg < 45.0,
            "max_vertical_tilt_deg",
            || {
                format!(
                    "must be in (0, 45) degrees, got {}",
                    self.max_vertical_tilt_deg
                )
            },
        )?;
        positive(self.min_corner_depth_px, "min_corner_depth_px")?;
        check(
            self.edge_search_half_width_px.is_finite()
                && (1.5..=30.0).contains(&self.edge_search_half_width_px),
            "edge_search_half_width_px",
            || {
                format!(
                    "must be in [1.5, 30] px, got {}",
                    self.edge_search_half_width_px
                )
            },
        )?;
        positive(self.edge_sample_spacing_px, "edge_sample_spacing_px")?;
        check(
            self.edge_clearance_px.is_finite() && self.edge_clearance_px >= 0.0,
            "edge_clearance_px",
            || format!("must be finite and >= 0, got {}", self.edge_clearance_px),
        )?;
        check(self.min_edge_points >= 2, "min_edge_points", || {
            format!("must be at least 2, got {}", self.min_edge_points)
        })?;
        positive(self.line_inlier_px, "line_inlier_px")?;
        positive(self.outlier_sigma, "outlier_sigma")?;
        positive(self.max_residual_px, "max_residual_px")?;
        in_range(
            self.occluder_grey_margin,
            0.0,
            255.0,
            "occluder_grey_margin",
        )?;
        in_range(self.min_face_contrast, 1.0, 255.0, "min_face_contrast")?;
        positive(self.scan_spacing_px, "scan_spacing_px")?;
        check(self.min_scans >= 1, "min_scans", || {
            format!("must be at least 1, got {}", self.min_scans)
        })?;
        check(
            self.pad_edge_search_half_width_px.is_finite()
                && (1.5..=30.0).contains(&self.pad_edge_search_half_width_px),
            "pad_edge_search_half_width_px",
            || {
                format!(
                    "must be in [1.5, 30] px, got {}",
                    self.pad_edge_search_half_width_px
                )
            },
        )?;
        check(self.pad_min_edge_points >= 2, "pad_min_edge_points", || {
            format!("must be at least 2, got {}", self.pad_min_edge_points)
        })?;
        check(self.opening_radius_px >= 1, "opening_radius_px", || {
            format!("must be at least 1, got {}", self.opening_radius_px)
        })?;
        positive(self.min_protrusion_area_px, "min_protrusion_area_px")?;
        check(
            self.max_pad_gap_px.is_finite() && self.max_pad_gap_px >= 0.0,
            "max_pad_gap_px",
            || format!("must be finite and >= 0, got {}", self.max_pad_gap_px),
        )?;
        positive(self.min_notch_area_px, "min_notch_area_px")?;
        check(
            self.max_notch_fraction.is_finite()
                && self.max_notch_fraction > 0.0
                && self.max_notch_fraction < 1.0,
            "max_notch_fraction",
            || format!("must be in (0, 1), got {}", self.max_notch_fraction),
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert!(BlockParams::default().check(()).is_ok());
    }

    #[test]
    fn bad_values_name_their_field() {
        let cases: Vec<(BlockParams, &str)> = vec![
            (
                BlockParams {
                    min_area_px: 0.0,
                    ..Default::default()
                },
                "min_area_px",
            ),
            (
                BlockParams {
                    block_min_area_px: 500.0,
                    ..Default::default()
                },
                "block_min_area_px",
            ),
            (
                BlockParams {
                    max_vertical_tilt_deg: f64::NAN,
                    ..Default::default()
                },
                "max_vertical_tilt_deg",
            ),
            (
                BlockParams {
                    opening_radius_px: 0,
                    ..Default::default()
                },
                "opening_radius_px",
            ),
            (
                BlockParams {
                    max_notch_fraction: 1.0,
                    ..Default::default()
                },
                "max_notch_fraction",
            ),
        ];
        for (p, field) in cases {
            assert_eq!(
                p.check_ref(()).map_err(|e| e.key().to_string()),
                Err(field.to_string())
            );
        }
    }

    #[test]
    fn serde_defaults_and_unknown_fields() {
        let p: BlockParams =
            serde_json::from_str(r#"{"min_scans": 7}"#).expect("partial config must parse");
        assert_eq!(p.min_scans, 7);
        assert_eq!(
            p.opening_radius_px,
            BlockParams::default().opening_radius_px
        );
        let bad = serde_json::from_str::<BlockParams>(r#"{"min_scan": 7}"#);
        assert!(bad.is_err(), "unknown field must be rejected");
        let text = serde_json::to_string(&BlockParams::default()).expect("serialise");
        let back: BlockParams = serde_json::from_str(&text).expect("round trip");
        assert_eq!(back, BlockParams::default());
    }
}
