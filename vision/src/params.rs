//! Parameters of the [`TriangleTipExtractor`](crate::TriangleTipExtractor).

use serde::{Deserialize, Serialize};
use uvs_params::{ParamError, ParamGuard};

/// Parameters of the triangle-tip extractor. Every field has a default, so a
/// configuration file only needs to name the fields it changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct TriangleTipParams {
    /// Blobs with fewer foreground pixels than this are ignored as noise specks (px²).
    pub min_area_px: f64,
    /// Blobs with more foreground pixels than this are ignored (px²).
    pub max_area_px: f64,
    /// Fixed binarisation level (foreground = grey > level); `None` detects
    /// blobs above the background noise and cuts each at its own mid level.
    pub fixed_threshold: Option<u8>,
    /// Blobs are detected where the image is brighter than the background by
    /// this many noise standard deviations (both measured in each image), or
    /// by half of `min_contrast`, whichever is more.
    pub detection_sigmas: f64,
    /// Smallest accepted difference between the median bright level and the background level.
    pub min_contrast: f64,
    /// Douglas-Peucker tolerance of the boundary polygon approximation (px).
    pub polygon_epsilon_px: f64,
    /// Smallest accepted ratio blob area / area of the triangle of its side
    /// lines (fitted to the boundary between the corners; the corners' blur
    /// rounding takes a few percent off).
    pub triangle_fill_min: f64,
    /// Largest accepted ratio blob area / area of the triangle of its side lines.
    pub triangle_fill_max: f64,
    /// Largest accepted tilt of a triangle's apex axis (apex minus base midpoint) from the image vertical, degrees: camera roll plus perspective. A triangle whose best reading is tilted more is rejected, not read the other way up.
    pub max_axis_tilt_deg: f64,
    /// The triangles' apexes are reported as ambiguous when reading another triangle or corner as the hand's or the target's costs less than this much more (cost units of the `orientation` module, where 0.6 is a 50 degree tilt preference; 0 disables).
    pub min_orientation_margin: f64,
    /// A blob that is not a triangle is split across its narrowest one-pixel slice (perpendicular to the line through its two halves) when that slice is at most this fraction as wide as the widest slices on either side.
    pub waist_ratio: f64,
    /// Smallest half length of the intensity profile searched across a side
    /// for its edge (px); it grows with the blur measured on each triangle
    /// (1 px + 2 blur sigmas).
    pub edge_search_half_width_px: f64,
    /// Spacing of the edge samples along a side (px).
    pub edge_sample_spacing_px: f64,
    /// Smallest clearance kept between a search profile and any other edge:
    /// corners, the other triangle (px); it grows with the measured blur (1 sigma).
    pub edge_clearance_px: f64,
    /// Smallest number of edge points on each of the two sides next to the apex.
    pub min_edge_points: usize,
    /// Smallest fraction of the profiles along each of those sides that must
    /// give a clean edge point on its line (0: any number above
    /// `min_edge_points`; a side partly hidden by something behind it still
    /// gives a good line from the stretch that is clean, and the tip's own
    /// sigma says how good).
    pub min_edge_fraction: f64,
    /// Edge points farther than this many robust standard deviations from their line are dropped.
    pub outlier_sigma: f64,
    /// A tip whose RMS line-fit residual exceeds this, plus 1.5 times the
    /// edge points' scatter that the measured noise, blur and contrast
    /// explain, is rejected (px).
    pub max_residual_px: f64,
    /// A tip whose own fit places it no better than this (the length of its
    /// x and y standard deviations, px) is reported not found: a side or the
    /// corner is hidden or merged with something, and a reading that loose
    /// cannot steer to sub-pixel tolerances (clean tips are within about
    /// 0.02-0.2 px).
    pub max_tip_sigma_px: f64,
    /// Margin around the previous detections searched first in the next frame (px); 0 disables the region of interest.
    pub roi_margin_px: f64,
    /// Before any search, the next frame's triangles are first followed by
    /// their edges alone, from where the last frame had them, when each has
    /// moved at most this far (px): profiles across the sides as wide as
    /// this find them, and a tip that moved farther is searched for. Costs
    /// a few hundredths of a search; 0 disables it.
    pub track_window_px: f64,
    /// Spacing along each side of a tracked frame's tip profiles (px): a
    /// followed tip is fitted from every this many pixels of its sides
    /// instead of every `edge_sample_spacing_px` (the larger of the two
    /// counts), for a tip sigma larger by about the square root of their
    /// ratio at a fraction of the cost.
    pub track_spacing_px: f64,
}

impl Default for TriangleTipParams {
    fn default() -> Self {
        Self {
            min_area_px: 30.0,
            max_area_px: 60_000.0,
            fixed_threshold: None,
            detection_sigmas: 5.0,
            min_contrast: 25.0,
            polygon_epsilon_px: 2.0,
            triangle_fill_min: 0.8,
            triangle_fill_max: 1.15,
            max_axis_tilt_deg: 55.0,
            min_orientation_margin: 0.25,
            waist_ratio: 0.35,
            edge_search_half_width_px: 2.5,
            edge_sample_spacing_px: 1.0,
            edge_clearance_px: 1.0,
            min_edge_points: 3,
            min_edge_fraction: 0.0,
            outlier_sigma: 3.0,
            max_residual_px: 0.6,
            max_tip_sigma_px: 1.0,
            roi_margin_px: 40.0,
            track_window_px: 6.0,
            track_spacing_px: 3.0,
        }
    }
}

/// The widest tracking window: an edge profile holds at most 128 samples
/// half a pixel apart, some of them for the blur.
pub const MAX_TRACK_WINDOW_PX: f64 = 20.0;

/// `Ok` if `ok`, else the error for `field` with `reason`.
pub(crate) fn check(
    ok: bool,
    field: &'static str,
    reason: impl FnOnce() -> String,
) -> Result<(), ParamError> {
    if ok {
        Ok(())
    } else {
        Err(ParamError::new(field, reason()))
    }
}

/// `Ok` if `value` is finite and positive.
pub(crate) fn positive(value: f64, field: &'static str) -> Result<(), ParamError> {
    check(value.is_finite() && value > 0.0, field, || {
        format!("must be finite and > 0, got {value}")
    })
}

impl ParamGuard for TriangleTipParams {
    type Context = ();

    /// Checks that every value is in its range; the error names the first bad field.
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        positive(self.min_area_px, "min_area_px")?;
        positive(self.max_area_px, "max_area_px")?;
        check(self.max_area_px > self.min_area_px, "max_area_px", || {
            format!(
                "must exceed min_area_px ({}), got {}",
                self.min_area_px, self.max_area_px
            )
        })?;
        check(
            self.detection_sigmas.is_finite() && self.detection_sigmas >= 1.0,
            "detection_sigmas",
            || format!("must be finite and >= 1, got {}", self.detection_sigmas),
        )?;
        check(
            self.min_contrast.is_finite() && (0.0..=255.0).contains(&self.min_contrast),
            "min_contrast",
            || format!("must be in [0, 255], got {}", self.min_contrast),
        )?;
        positive(self.polygon_epsilon_px, "polygon_epsilon_px")?;
        positive(self.triangle_fill_min, "triangle_fill_min")?;
        positive(self.triangle_fill_max, "triangle_fill_max")?;
        check(
            self.triangle_fill_min < 1.0 && self.triangle_fill_max > 1.0,
            "triangle_fill_min",
            || {
                format!(
                    "need triangle_fill_min < 1 < triangle_fill_max, got {} and {}",
                    self.triangle_fill_min, self.triangle_fill_max
                )
            },
        )?;
        check(
            self.max_axis_tilt_deg.is_finite()
                && self.max_axis_tilt_deg > 0.0
                && self.max_axis_tilt_deg < 90.0,
            "max_axis_tilt_deg",
            || format!("must be in (0, 90), got {}", self.max_axis_tilt_deg),
        )?;
        check(
            self.min_orientation_margin.is_finite() && self.min_orientation_margin >= 0.0,
            "min_orientation_margin",
            || {
                format!(
                    "must be finite and >= 0, got {}",
                    self.min_orientation_margin
                )
            },
        )?;
        check(
            self.waist_ratio.is_finite() && self.waist_ratio > 0.0 && self.waist_ratio < 1.0,
            "waist_ratio",
            || format!("must be in (0, 1), got {}", self.waist_ratio),
        )?;
        check(
            self.edge_search_half_width_px.is_finite() && self.edge_search_half_width_px >= 1.5,
            "edge_search_half_width_px",
            || format!("must be >= 1.5, got {}", self.edge_search_half_width_px),
        )?;
        check(
            self.edge_sample_spacing_px.is_finite() && self.edge_sample_spacing_px >= 0.1,
            "edge_sample_spacing_px",
            || format!("must be >= 0.1, got {}", self.edge_sample_spacing_px),
        )?;
        check(
            self.edge_clearance_px.is_finite() && self.edge_clearance_px >= 0.0,
            "edge_clearance_px",
            || format!("must be finite and >= 0, got {}", self.edge_clearance_px),
        )?;
        check(self.min_edge_points >= 2, "min_edge_points", || {
            format!("must be >= 2, got {}", self.min_edge_points)
        })?;
        check(
            self.min_edge_fraction.is_finite() && (0.0..=1.0).contains(&self.min_edge_fraction),
            "min_edge_fraction",
            || format!("must be in [0, 1], got {}", self.min_edge_fraction),
        )?;
        positive(self.outlier_sigma, "outlier_sigma")?;
        positive(self.max_residual_px, "max_residual_px")?;
        positive(self.max_tip_sigma_px, "max_tip_sigma_px")?;
        check(
            self.roi_margin_px.is_finite() && self.roi_margin_px >= 0.0,
            "roi_margin_px",
            || format!("must be finite and >= 0, got {}", self.roi_margin_px),
        )?;
        check(
            self.track_window_px.is_finite()
                && (0.0..=MAX_TRACK_WINDOW_PX).contains(&self.track_window_px),
            "track_window_px",
            || {
                format!(
                    "must be in [0, {MAX_TRACK_WINDOW_PX}], got {}",
                    self.track_window_px
                )
            },
        )?;
        check(
            self.track_spacing_px.is_finite() && self.track_spacing_px >= 0.1,
            "track_spacing_px",
            || format!("must be >= 0.1, got {}", self.track_spacing_px),
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert!(TriangleTipParams::default().check(()).is_ok());
    }

    #[test]
    fn bad_values_name_their_field() {
        let p = TriangleTipParams {
            min_area_px: -1.0,
            ..Default::default()
        };
        assert_eq!(
            p.check_ref(()).map_err(|e| e.key().to_string()),
            Err("min_area_px".into())
        );
        let p = TriangleTipParams {
            waist_ratio: 1.5,
            ..Default::default()
        };
        assert_eq!(
            p.check_ref(()).map_err(|e| e.key().to_string()),
            Err("waist_ratio".into())
        );
        let p = TriangleTipParams {
            edge_search_half_width_px: f64::NAN,
            ..Default::default()
        };
        assert_eq!(
            p.check_ref(()).map_err(|e| e.key().to_string()),
            Err("edge_search_half_width_px".into())
        );
    }

    #[test]
    fn serde_defaults_and_unknown_fields() {
        let p: TriangleTipParams =
            serde_json::from_str(r#"{"min_area_px": 50.0}"#).expect("partial config must parse");
        assert_eq!(p.min_area_px, 50.0);
        assert_eq!(p.waist_ratio, TriangleTipParams::default().waist_ratio);
        let bad = serde_json::from_str::<TriangleTipParams>(r#"{"min_area": 50.0}"#);
        assert!(bad.is_err(), "unknown field must be rejected");
        let text = serde_json::to_string(&TriangleTipParams::default()).expect("serialise");
        let back: TriangleTipParams = serde_json::from_str(&text).expect("round trip");
        assert_eq!(back, TriangleTipParams::default());
    }
}
