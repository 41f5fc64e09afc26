//! [`TriangleTipExtractor`]: finds the hand's and the target's triangle tips.

use crate::blobs::{Blob, Rect, find_blobs};
use crate::edges::{EdgeSearch, Sampler};
use crate::orientation::{LastSeen, Orientation, orient};
use crate::params::TriangleTipParams;
use crate::segment::{at_mid_level, by_levels, overlaps};
use crate::threshold::{
    Levels, background, class_means, detection_levels, histogram_in, pixel_noise,
};
use crate::tip::{TipFit, TipSearch, blur_sigma, fit_tip};
use crate::track::{self, Track};
use crate::triangles::{Pointing, Rejection, TriangleCandidate, find_triangles};
use crate::wedge::{Neighbour, WedgeFit, WedgeStart, fit_wedge, reach_px};
use crate::{
    ExtractorReport, FeatureExtractor, HAND_TIP, Observation, PointFeature, SearchKind, TARGET_TIP,
    VisionError,
};
use image::GrayImage;
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};
use uvs_params::Checked;

/// Refinement passes: each refits both triangles from the previous lines
/// (the first pass starts from the boundary-polygon corners).
const REFINE_PASSES: usize = 2;
/// Profiles of the passes before the last are this many times as far apart.
const EARLY_PASS_SPACING: f64 = 3.0;
/// Blur assumed for a triangle whose edges gave no clean blur profile (px).
const DEFAULT_BLUR_PX: f64 = 1.0;
/// An edge search profile reaches this far plus `PROFILE_BLURS` blur sigmas
/// to either side of the edge: its end levels are then within 2 % of flat,
/// and as both ends are equally far from the edge, their mid level is
/// still the edge's.
const PROFILE_BASE_PX: f64 = 1.0;
/// See `PROFILE_BASE_PX`.
const PROFILE_BLURS: f64 = 2.0;
/// Profiles keep this many blur sigmas clear of other edges.
const CLEARANCE_BLURS: f64 = 1.0;
/// Smallest image side accepted (px).
const MIN_IMAGE_SIDE: u32 = 16;

/// One side line next to a tip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SideReport {
    /// A point on the line (centroid of its edge points).
    pub point: Point2<f64>,
    /// Unit direction of the line.
    pub direction: Vector2<f64>,
    /// Number of edge points used.
    pub edge_points: usize,
    /// RMS distance of the edge points from the line (px).
    pub rms_px: f64,
}

/// Everything found about one triangle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TriangleReport {
    /// Sub-pixel tip (intersection of the two side lines).
    pub tip: Point2<f64>,
    /// Corners of the boundary polygon (pixel accuracy), apex first.
    pub corners: [Point2<f64>; 3],
    /// Signed tilt of the apex axis from the image vertical, degrees (polygon corners).
    #[serde(default)]
    pub tilt_deg: f64,
    /// Whether the triangle was cut out of a merged hourglass blob.
    pub merged: bool,
    /// Number of foreground pixels.
    pub area_px: usize,
    /// RMS line-fit residual over both sides (px).
    pub residual_px: f64,
    /// Number of edge points over both sides.
    pub edge_points: usize,
    /// The two side lines next to the apex.
    pub sides: [SideReport; 2],
    /// When the tip is the blurred-wedge model's ([`crate::wedge`]): that fit.
    #[serde(default)]
    pub model: Option<ModelReport>,
    /// Why a wedge fit that was tried was not used (the tip is the lines').
    #[serde(default)]
    pub model_rejected: Option<String>,
}

/// The blurred-wedge fit behind a triangle's tip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelReport {
    /// The line fit's intersection, when the line fit succeeded.
    pub line_tip: Option<Point2<f64>>,
    /// Fitted blur (Gaussian sigma, px).
    pub blur_px: f64,
    /// Robust RMS grey residual.
    pub rms_grey: f64,
    /// Pixels fitted.
    pub pixels: usize,
    /// Levenberg-Marquardt iterations.
    pub iterations: usize,
}

/// Details of the last call to [`TriangleTipExtractor::extract`], for logging and debugging.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtractionReport {
    /// Binarisation level used (foreground = grey > threshold).
    pub threshold: u8,
    /// Mean background grey level.
    pub background: f64,
    /// Mean foreground grey level.
    pub foreground: f64,
    /// Searched rectangle `[x0, y0, x1, y1)`: the whole image or a region of interest.
    pub search_rect: [u32; 4],
    /// Blobs within the area limits.
    pub blobs: usize,
    /// Blobs that were not triangles (or were tilted too far), and why.
    pub rejected: Vec<Rejection>,
    /// Common tilt of the hand and target triangles (camera roll plus
    /// perspective), degrees, when one triangle pointing each way was found.
    #[serde(default)]
    pub roll_deg: Option<f64>,
    /// How much better (in cost units of [`crate::orientation`]) the chosen
    /// reading of the triangles' apexes is than the next best; small is doubtful.
    #[serde(default)]
    pub orientation_margin: Option<f64>,
    /// The hand's triangle, if found.
    pub hand: Option<TriangleReport>,
    /// The target's triangle, if found.
    pub target: Option<TriangleReport>,
}

/// Finds [`HAND_TIP`] (triangle with apex down) and [`TARGET_TIP`] (apex up)
/// with sub-pixel accuracy; see the crate documentation for the pipeline.
///
/// When `roi_margin_px > 0` the next frame is first searched only around the
/// previous detections (plus the margin); if that fails the whole frame is
/// searched. [`FeatureExtractor::report`] says which ([`SearchKind`]), with
/// the blob counts, the worst tip residual and how many triangles were cut
/// out of a merged blob.
///
/// ```no_run
/// use uvs_vision::{FeatureExtractor, HAND_TIP, ParamGuard, TriangleTipExtractor, TriangleTipParams};
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let image = image::open("frame.png")?.to_luma8();
/// // Parameters are checked once, into `Checked` ones; the defaults are valid.
/// let params = TriangleTipParams::default().check(())?;
/// let mut extractor = TriangleTipExtractor::new(params);
/// let observation = extractor.extract(&image)?;
/// if let Some(tip) = observation.point(HAND_TIP) {
///     println!("hand tip at {} (line-fit residual {:.3} px)", tip.position, tip.residual_px);
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug, Clone)]
pub struct TriangleTipExtractor {
    params: Checked<TriangleTipParams>,
    roi: Option<Rect>,
    /// Both triangles as last fitted, to follow by their edges in the next frame.
    track: Option<Track>,
    /// The tips and the roll last found, for the next frame's orientation.
    seen: LastSeen,
    last: Option<ExtractionReport>,
    summary: ExtractorReport,
}

impl Default for TriangleTipExtractor {
    /// An extractor with the default parameters (which its tests show are valid).
    fn default() -> Self {
        Self::new(Checked::defaults())
    }
}

impl TriangleTipExtractor {
    /// An extractor with `params`, checked once (by [`ParamGuard::check`](uvs_params::ParamGuard::check)).
    pub fn new(params: Checked<TriangleTipParams>) -> Self {
        Self {
            params,
            roi: None,
            track: None,
            seen: LastSeen::default(),
            last: None,
            summary: ExtractorReport::default(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &TriangleTipParams {
        &self.params
    }

    /// Details of the last extraction (also after a failure), if any.
    pub fn last_report(&self) -> Option<&ExtractionReport> {
        self.last.as_ref()
    }

    /// Whether every tip of `obs` lies within the region's margin of where
    /// it was last seen. A region is the last triangles plus the margin, so
    /// a tip found farther off is something else: the feature itself moved
    /// out of the region (cut by its border, so rejected) and a distractor
    /// inside took its place.
    fn moved_within_margin(&self, obs: &Observation) -> bool {
        [HAND_TIP, TARGET_TIP]
            .iter()
            .zip(&self.seen.tips)
            .all(|(name, seen)| match (obs.point(name), seen) {
                (Some(p), Some(at)) => (p.position - at).norm() <= self.params.roi_margin_px,
                _ => true,
            })
    }

    /// Forgets the region of interest, so the next frame is searched whole.
    pub fn reset(&mut self) {
        self.roi = None;
        self.track = None;
        self.seen = LastSeen::default();
    }

    fn search(&mut self, image: &GrayImage, rect: Rect) -> Result<Observation, VisionError> {
        // No report from an earlier search may stand for this one.
        self.last = None;
        let p = &self.params;
        let rect_arr = [rect.x0, rect.y0, rect.x1, rect.y1];
        let hist = histogram_in(image, rect);
        let noise = background(&hist).map_or(0.5, |b| b.noise_sigma);
        let detected = match p.fixed_threshold {
            Some(t) => class_means(&hist, t).map(|(background, foreground)| {
                let lv = Levels {
                    threshold: t,
                    background,
                    foreground,
                };
                (lv, false)
            }),
            None => detection_levels(&hist, p.detection_sigmas, p.min_contrast)
                .map(|(lv, _)| (lv, true)),
        };
        let (lv, recut_blobs) = detected.ok_or_else(|| VisionError::NotFound {
            feature: HAND_TIP,
            reason: "no bright objects: the searched area has a single grey level class".into(),
        })?;
        let mut report = ExtractionReport {
            threshold: lv.threshold,
            background: lv.background,
            foreground: lv.foreground,
            search_rect: rect_arr,
            blobs: 0,
            rejected: Vec::new(),
            roll_deg: None,
            orientation_margin: None,
            hand: None,
            target: None,
        };
        if lv.contrast() < p.min_contrast {
            self.last = Some(report);
            return Err(VisionError::NotFound {
                feature: HAND_TIP,
                reason: format!(
                    "no bright objects: contrast {:.0} grey levels (foreground {:.0}, background {:.0}) below min_contrast {}",
                    lv.contrast(),
                    lv.foreground,
                    lv.background,
                    p.min_contrast
                ),
            });
        }
        let (min_area, max_area) = (
            p.min_area_px.ceil() as usize,
            p.max_area_px.floor() as usize,
        );
        // Blobs too large for a triangle may be one merged with something
        // bright behind it: kept aside to be cut apart at higher levels.
        let (mut blobs, large): (Vec<Blob>, Vec<Blob>) =
            find_blobs(image, lv.threshold, rect, min_area, usize::MAX)
                .into_iter()
                .partition(|b| b.area <= max_area);
        if recut_blobs {
            blobs = recut(image, &blobs, rect, noise, min_area, max_area);
        }
        let (mut shapes, mut rejected) = find_triangles(&blobs, rect, p);
        let unread: Vec<&Blob> = (0..blobs.len())
            .filter(|&i| !shapes.iter().any(|s| s.blob == i))
            .map(|i| &blobs[i])
            .chain(&large)
            .collect();
        let parts = apart_at_higher_levels(image, &unread, rect, lv.threshold, noise, p);
        if !parts.is_empty() {
            let (more, _) = find_triangles(&parts, rect, p);
            let offset = blobs.len();
            shapes.extend(more.into_iter().map(|mut s| {
                s.blob += offset;
                s.higher_level = true;
                s
            }));
            blobs.extend(parts);
        }
        let oriented = orient(&shapes, p, &self.seen);
        rejected.extend(oriented.rejected.iter().cloned());
        report.blobs = blobs.len();
        report.rejected = rejected;
        report.roll_deg = oriented.roll_deg;
        report.orientation_margin = oriented.margin;
        let mut track = None;
        let mut result = self.refine(image, &lv, noise, &oriented, &mut report, &mut track);
        let doubtful = (!oriented.tracked)
            .then_some(oriented.margin)
            .flatten()
            .filter(|&m| m < p.min_orientation_margin);
        if let (Some(m), true) = (doubtful, result.is_ok()) {
            // A missing triangle is the more basic error; the refined tips
            // stay in the report, for inspection.
            result = Err(VisionError::Ambiguous {
                feature: HAND_TIP,
                candidates: 2,
                reason: format!(
                    "the triangles read with other apexes (or hand and target swapped) fit nearly as well: orientation margin {m:.2} < min_orientation_margin {}",
                    p.min_orientation_margin
                ),
            });
        }
        self.track = track.filter(|_| result.is_ok());
        self.last = Some(report);
        result
    }

    fn refine(
        &self,
        image: &GrayImage,
        lv: &Levels,
        noise: f64,
        oriented: &Orientation,
        report: &mut ExtractionReport,
        track: &mut Option<Track>,
    ) -> Result<Observation, VisionError> {
        let p = &self.params;
        let names = [HAND_TIP, TARGET_TIP];
        let cands = &oriented.candidates;
        let selected = [
            chosen(cands, oriented.hand, Pointing::Down, HAND_TIP, report),
            chosen(cands, oriented.target, Pointing::Up, TARGET_TIP, report),
        ];
        let s = Sampler::new(image);
        let edge_contrast = 0.5 * lv.contrast();
        // Profiles and clearances as wide as each triangle's measured blur needs.
        let blurs = [0, 1].map(|k| {
            selected[k]
                .as_ref()
                .ok()
                .and_then(|c| blur_sigma(&s, &c.corners(), edge_contrast))
                .unwrap_or(DEFAULT_BLUR_PX)
        });
        // The sensor noise next to each triangle, which a textured or shaded
        // background does not inflate as it does the histogram's spread.
        let pixels = [0, 1].map(|k| {
            selected[k]
                .as_ref()
                .ok()
                .and_then(|c| {
                    let (w, h) = image.dimensions();
                    rect_around(&c.corners(), NOISE_BOX_PX, w, h)
                })
                .and_then(|r| pixel_noise(image, r))
                .unwrap_or(noise)
        });
        let cfgs = [0, 1].map(|k| TipSearch {
            edge: EdgeSearch::new(
                p.edge_search_half_width_px
                    .max(PROFILE_BASE_PX + PROFILE_BLURS * blurs[k]),
                edge_contrast,
            ),
            spacing: p.edge_sample_spacing_px,
            max_profiles: usize::MAX,
            clearance: p.edge_clearance_px.max(CLEARANCE_BLURS * blurs[k]),
            min_points: p.min_edge_points,
            min_fraction: p.min_edge_fraction,
            outlier_sigma: p.outlier_sigma,
        });
        // Current estimates [apex, base0, base1] of each triangle found; each
        // pass refits both, keeping clear of the other's previous estimate.
        let mut geo: [Option<[Point2<f64>; 3]>; 2] = [0, 1].map(|k| {
            selected[k]
                .as_ref()
                .ok()
                .map(|c: &&TriangleCandidate| c.corners())
        });
        let mut fits: [Result<TipFit, String>; 2] = [0, 1].map(|_| Err("not fitted".to_string()));
        for pass in 0..REFINE_PASSES {
            let prev = geo;
            for k in 0..2 {
                let Some([apex, b0, b1]) = prev[k] else {
                    continue;
                };
                let fit = |cfg: &TipSearch| fit_tip(&s, apex, [b0, b1], prev[1 - k].as_ref(), cfg);
                // Only the last pass's lines are the result: the earlier
                // ones only place its profiles, for which a sparser set does.
                let coarse = TipSearch {
                    spacing: cfgs[k].spacing * EARLY_PASS_SPACING,
                    ..cfgs[k]
                };
                fits[k] = if pass + 1 < REFINE_PASSES {
                    fit(&coarse).or_else(|_| fit(&cfgs[k]))
                } else {
                    fit(&cfgs[k])
                };
                if let Ok(f) = &fits[k] {
                    geo[k] = Some([
                        f.tip,
                        f.sides[0].line.project(b0),
                        f.sides[1].line.project(b1),
                    ]);
                }
            }
        }
        // Tips whose blurred images overlap (the last moves of an
        // alignment): each is in the other's wedge model, so each is first
        // fitted alone against the other's polygon, and that fit, nearer
        // the truth than the polygon, stands for it in the other's model.
        let start = |k: usize| {
            geo[k].map(|[apex, b0, b1]| WedgeStart {
                apex,
                base: [b0, b1],
                blur: blurs[k],
                noise,
            })
        };
        let polygon = |k: usize| {
            geo[k].map(|corners| Neighbour {
                corners,
                blur: blurs[k],
            })
        };
        // Triangle k's neighbour, the other one: fitted only for a tip
        // whose model is fitted (most tips are the lines').
        let neighbour = |k: usize| {
            let other = 1 - k;
            let overlaps = geo[other].zip(geo[k]).is_some_and(|(g, o)| {
                crate::polygon::distance_to_triangle(g[0], &o) < reach_px(blurs[other])
            });
            let first = start(other)
                .filter(|_| overlaps)
                .and_then(|s| fit_wedge(image, &s, polygon(k).as_ref()).ok());
            match (first, geo[other]) {
                (Some(w), Some(corners)) => Some(Neighbour::from_fit(&w, &corners)),
                _ => polygon(other),
            }
        };
        let mut points = Vec::new();
        let mut first_err = None;
        let scatters = [0, 1].map(|k| edge_scatter_px(pixels[k], blurs[k], lv.contrast()));
        for (k, (sel, fit)) in selected.into_iter().zip(fits).enumerate() {
            let outcome = sel.and_then(|cand| {
                let pixel = pixels[k];
                let scatter = scatters[k];
                let fit = fit
                    .map_err(|e| format!("tip fit failed: {e}"))
                    .and_then(|f| straighten(f, scatter, p));
                let lines = fit.and_then(|f| check_fit(&f, cand, scatter, p).map(|()| f));
                let model = start(k)
                    .filter(|_| geo[k].is_some_and(|g| lines.is_err() || needs_model(&g, blurs[k])))
                    .map(|start| {
                        fit_wedge(image, &start, neighbour(k).as_ref())
                            .and_then(|w| check_wedge(&w, cand, pixel).map(|()| w))
                            .and_then(|w| {
                                let line = lines.as_ref().ok().map(|f| (f, f.sigma_px(scatter)));
                                check_against_lines(&w, line).map(|()| w)
                            })
                    });
                match (model, lines) {
                    (Some(Ok(w)), lines) => {
                        let slope = lv.contrast().max(1.0)
                            / (w.blur_px * (2.0 * std::f64::consts::PI).sqrt());
                        Ok((
                            wedge_report(&w, lines.as_ref().ok(), cand, w.rms_grey / slope),
                            w.sigma_px,
                        ))
                    }
                    (model, Ok(f)) => {
                        let mut r = triangle_report(&f, cand);
                        r.model_rejected = model.and_then(Result::err);
                        Ok((r, f.sigma_px(scatter)))
                    }
                    (Some(Err(m)), Err(l)) => Err(format!("{l}; tip model: {m}")),
                    (None, Err(l)) => Err(l),
                }
                .and_then(|(r, sigma)| {
                    let spread = sigma[0].hypot(sigma[1]);
                    if spread > p.max_tip_sigma_px {
                        return Err(format!(
                            "the tip is not localised: its fit's sigma is {spread:.2} px, over max_tip_sigma_px {}",
                            p.max_tip_sigma_px
                        ));
                    }
                    Ok((r, sigma))
                })
                .map_err(|reason| VisionError::NotFound {
                    feature: names[k],
                    reason,
                })
            });
            match outcome {
                Ok((r, sigma)) => {
                    points.push(PointFeature {
                        name: names[k].to_string(),
                        position: r.tip,
                        residual_px: r.residual_px,
                        sigma_px: Some(sigma),
                    });
                    if k == 0 {
                        report.hand = Some(r);
                    } else {
                        report.target = Some(r);
                    }
                }
                Err(e) => {
                    first_err.get_or_insert(e);
                }
            }
        }
        // Line-fitted tips can be followed into the next frame; a wedge
        // model's (a blur wide for the triangle) is searched for again.
        *track = match (&report.hand, &report.target, geo) {
            (Some(h), Some(t), [Some(gh), Some(gt)])
                if first_err.is_none() && h.model.is_none() && t.model.is_none() =>
            {
                Some(Track {
                    geo: [gh, gt],
                    search: cfgs,
                    scatter: scatters,
                    reports: [h.clone(), t.clone()],
                    roll_deg: report.roll_deg,
                })
            }
            _ => None,
        };
        match first_err {
            Some(e) => Err(e),
            None => Ok(Observation {
                points,
                lines: Vec::new(),
                vertical_tilt_deg: report.roll_deg,
            }),
        }
    }

    /// Both triangles followed from the last frame by their edges
    /// ([`crate::track`]), when `track_window_px` allows and they moved
    /// little enough; `None` sends the frame to the search.
    fn follow(&mut self, image: &GrayImage) -> Option<Observation> {
        let track = self.track.take()?;
        if self.params.track_window_px <= 0.0 {
            return None;
        }
        let (obs, [hand, target], next) = track::follow(image, &track, &self.params).ok()?;
        let (w, h) = image.dimensions();
        let corners: Vec<Point2<f64>> = next.geo.iter().flatten().copied().collect();
        let rect = rect_around(&corners, 0.0, w, h)?;
        let mut report = self.last.take().unwrap_or_else(|| ExtractionReport {
            threshold: 0,
            background: 0.0,
            foreground: 0.0,
            search_rect: [0; 4],
            blobs: 0,
            rejected: Vec::new(),
            roll_deg: next.roll_deg,
            orientation_margin: None,
            hand: None,
            target: None,
        });
        report.search_rect = [rect.x0, rect.y0, rect.x1, rect.y1];
        report.blobs = 0;
        report.rejected.clear();
        report.hand = Some(hand);
        report.target = Some(target);
        self.last = Some(report);
        self.track = Some(next);
        Some(obs)
    }
}

/// Every blob cut again at its own mid level ([`at_mid_level`]); a part
/// that two blobs share (they merged at the lower level) is kept once.
fn recut(
    image: &GrayImage,
    blobs: &[Blob],
    rect: Rect,
    noise_sigma: f64,
    min_area: usize,
    max_area: usize,
) -> Vec<Blob> {
    let mut out: Vec<Blob> = Vec::new();
    for seed in blobs {
        for part in at_mid_level(image, seed, rect, noise_sigma, min_area, max_area) {
            if !out.iter().any(|b| b.runs == part.runs) {
                out.push(part);
            }
        }
    }
    out.sort_by_key(|b| std::cmp::Reverse(b.area));
    out
}

/// The triangles that `unread` blobs (no triangle at the detection level
/// `level`) come apart into at higher levels ([`by_levels`]): from each
/// seed, every part that reads as a triangle at the lowest rung where it
/// does (the closest to its own edge), and nothing that overlaps a part
/// already taken.
fn apart_at_higher_levels(
    image: &GrayImage,
    unread: &[&Blob],
    rect: Rect,
    level: u8,
    noise_sigma: f64,
    p: &TriangleTipParams,
) -> Vec<Blob> {
    let (min_area, max_area) = (
        p.min_area_px.ceil() as usize,
        p.max_area_px.floor() as usize,
    );
    let mut taken: Vec<Blob> = Vec::new();
    for seed in unread {
        // Parts already searched on a ladder of their own.
        let mut laddered: Vec<Blob> = Vec::new();
        for (rung_level, rung) in
            by_levels(image, seed, rect, level, noise_sigma, min_area, max_area)
        {
            take_triangles(&rung, rect, p, &mut taken);
            // A part standing free of the border that is no triangle yet may
            // be one whose sides still show where its neighbours differ:
            // next to a dimmer bright thing its outline at this level lies
            // nearer its true edge than next to the table, a step along the
            // side of about a blur width, which shrinks towards its own top.
            // It gets a ladder of its own, as fine as the noise allows.
            for part in &rung {
                let skip = part.touches(rect)
                    || part.runs == seed.runs
                    || laddered.iter().any(|l| overlaps(&l.runs, &part.runs))
                    || taken.iter().any(|t| overlaps(&t.runs, &part.runs));
                if skip {
                    continue;
                }
                laddered.push(part.clone());
                for (_, finer) in by_levels(
                    image,
                    part,
                    rect,
                    rung_level,
                    noise_sigma,
                    min_area,
                    max_area,
                ) {
                    take_triangles(&finer, rect, p, &mut taken);
                }
            }
        }
    }
    taken
}

/// Adds to `taken` the blobs of `blobs` that are triangles and overlap none taken yet.
fn take_triangles(blobs: &[Blob], rect: Rect, p: &TriangleTipParams, taken: &mut Vec<Blob>) {
    let fresh: Vec<Blob> = blobs
        .iter()
        .filter(|b| !taken.iter().any(|t| overlaps(&t.runs, &b.runs)))
        .cloned()
        .collect();
    let (shapes, _) = find_triangles(&fresh, rect, p);
    for s in shapes {
        if !taken.iter().any(|t| t.runs == fresh[s.blob].runs) {
            taken.push(fresh[s.blob].clone());
        }
    }
}

/// The standard deviation of an edge point's position that image noise
/// `noise` (grey levels) explains on an edge of `contrast` blurred by
/// `blur` px: the noise over the edge's steepest slope.
fn edge_scatter_px(noise: f64, blur: f64, contrast: f64) -> f64 {
    let slope = contrast.max(1.0) / (blur * (2.0 * std::f64::consts::PI).sqrt());
    noise / slope
}

/// Residuals up to this many times the scatter that noise explains are
/// accepted on top of `max_residual_px`.
const RESIDUAL_SCATTERS: f64 = 1.5;

/// The largest RMS residual of a tip's side lines accepted when the noise
/// explains `scatter` px of their points' scatter.
pub(crate) fn allowed_residual(scatter: f64, p: &TriangleTipParams) -> f64 {
    p.max_residual_px + RESIDUAL_SCATTERS * scatter
}

/// Plausibility of a fitted tip against the polygon corners it started
/// from; `scatter` is the edge points' expected scatter (px).
fn check_fit(
    f: &TipFit,
    cand: &TriangleCandidate,
    scatter: f64,
    p: &TriangleTipParams,
) -> Result<(), String> {
    let residual = f.residual_px();
    let allowed = allowed_residual(scatter, p);
    if residual > allowed {
        return Err(format!(
            "side lines fit badly: RMS residual {residual:.2} px > {allowed:.2} (max_residual_px {} + what the noise explains)",
            p.max_residual_px
        ));
    }
    near_corner(f.tip, cand, "line intersection")
}

/// `f` with each side's points as scattered as the noise or the other side
/// explain. The two sides share the triangle's contrast, blur and noise; a
/// side scattered far more than that is not one straight edge (a band or a
/// distractor touches part of it, and the robust fit kept some of its
/// points): it is refitted to its longest straight stretch, or, if none is
/// clean, the tip is refused. `scatter` is the expected scatter (px).
pub(crate) fn straighten(
    mut f: TipFit,
    scatter: f64,
    p: &TriangleTipParams,
) -> Result<TipFit, String> {
    for _ in 0..2 {
        let explained = |f: &TipFit, k: usize| scatter.max(f.sides[1 - k].rms);
        let Some(k) = (0..2).find(|&k| f.sides[k].rms > SIDE_SCATTER_RATIO * explained(&f, k))
        else {
            return Ok(f);
        };
        let inlier = CONSENSUS_SCATTERS * explained(&f, k);
        let rms = f.sides[k].rms;
        f = f
            .with_side_refitted(k, inlier, p.outlier_sigma, p.min_edge_points)
            .filter(|g| g.sides[k].rms <= SIDE_SCATTER_RATIO * explained(g, k))
            .ok_or_else(|| {
                format!(
                    "tip fit failed: side {k} is not one straight edge: its points scatter {rms:.3} px, over {SIDE_SCATTER_RATIO} x the {:.3} px that the noise or the other side explain, and no straight stretch of it is clean",
                    explained(&f, k)
                )
            })?;
    }
    Ok(f)
}

/// A side's edge points may scatter this many times more than the noise or
/// the triangle's other side explain. Clean sides of rendered triangles over
/// varied scenes (blur 0.5-2 px, noise 1-6, contrast 60-205, sizes 20-250
/// px, textured and plain tables) stay under about 2.3; a side that a band
/// or a distractor touches reaches 4-20.
const SIDE_SCATTER_RATIO: f64 = 3.0;
/// A touched side is refitted to the points within this many times the
/// explained scatter of its straightest stretch.
const CONSENSUS_SCATTERS: f64 = 3.0;

/// The sensor noise is measured this far around a triangle's corners (px).
const NOISE_BOX_PX: f64 = 8.0;

/// A fitted tip may lie this far (px, plus a quarter of the shortest side)
/// from the boundary polygon's apex it started from.
const CORNER_SLACK_PX: f64 = 3.0;

/// Whether a fitted tip (`what`) is plausibly near the polygon's apex.
fn near_corner(tip: Point2<f64>, cand: &TriangleCandidate, what: &str) -> Result<(), String> {
    let shortest = (cand.base[0] - cand.apex)
        .norm()
        .min((cand.base[1] - cand.apex).norm());
    let moved = (tip - cand.apex).norm();
    let limit = CORNER_SLACK_PX + 0.25 * shortest;
    if moved > limit {
        return Err(format!(
            "{what} is {moved:.1} px from the polygon corner (limit {limit:.1})"
        ));
    }
    Ok(())
}

/// A triangle needs the wedge model when its blur is wide against its
/// width: `blur / (shortest side x sin(apex angle))` above this. Measured on
/// the rendered slivers of `vision/src/sliver_tests.rs`: below it the line
/// fit's tips are within about 0.1 px, above it they run out beyond the apex
/// by up to several pixels, where the model stays within a few tenths.
const MODEL_BLUR_RATIO: f64 = 0.03;

/// Whether the triangle `[apex, base0, base1]` blurred by `blur` needs [`fit_wedge`].
fn needs_model(g: &[Point2<f64>; 3], blur: f64) -> bool {
    let [a, b0, b1] = *g;
    let shortest = (b0 - a).norm().min((b1 - a).norm());
    blur / (shortest * crate::tip::sin_angle(a, b0, b1)).max(1e-9) > MODEL_BLUR_RATIO
}

/// A wedge fit's grey residual may reach this many noise sigmas.
const MODEL_RMS_NOISES: f64 = 2.5;

/// Plausibility of a fitted wedge against the polygon it started from.
/// `noise` is the sensor noise next to the triangle (pixel to pixel: the
/// model has no room for anything else).
fn check_wedge(w: &WedgeFit, cand: &TriangleCandidate, noise: f64) -> Result<(), String> {
    let allowed = MODEL_RMS_NOISES * noise.max(1.0);
    if w.rms_grey > allowed {
        return Err(format!(
            "the blurred wedge fits badly: RMS residual {:.1} grey levels > {allowed:.1} ({MODEL_RMS_NOISES} x the noise)",
            w.rms_grey
        ));
    }
    near_corner(w.tip, cand, "the wedge's apex")
}

/// The model's apex may lie this many combined sigmas (of the model's and
/// the line fit's tips) outside a side line.
const MODEL_AGREE_SIGMAS: f64 = 3.0;

/// Whether the wedge's apex lies where the line fit's tip could have come
/// from. Blur leaking from the other side pushes each side's edge points
/// outward, never inward, so the line tip lies outside both sides of the
/// true wedge (beyond the apex): the model's apex must not lie outside
/// either fitted side line. It does when the model does not hold, e.g.
/// where the tip lies over something dimmer than the plate but brighter
/// than the table (a third grey level the two-level model cannot fit).
fn check_against_lines(w: &WedgeFit, lines: Option<(&TipFit, [f64; 2])>) -> Result<(), String> {
    let Some((f, line_sigma)) = lines else {
        return Ok(());
    };
    let norm = |s: [f64; 2]| s[0].hypot(s[1]);
    let allowed = MODEL_AGREE_SIGMAS * norm(w.sigma_px).hypot(norm(line_sigma));
    for (k, side) in f.sides.iter().enumerate() {
        // Inside is towards the other side's points.
        let inside = f.sides[1 - k].line.point - f.tip;
        let n = crate::edges::outward_normal(side.line.dir, inside);
        let outside = n.dot(&(w.tip - f.tip));
        if outside > allowed {
            return Err(format!(
                "the wedge's apex lies {outside:.2} px outside side {k} of the line fit (allowed {allowed:.2}: {MODEL_AGREE_SIGMAS} x the tips' sigmas)"
            ));
        }
    }
    Ok(())
}

/// The report of a triangle whose tip is the wedge model's; its sides are
/// the line fit's when that succeeded, else the model's.
fn wedge_report(
    w: &WedgeFit,
    lines: Option<&TipFit>,
    cand: &TriangleCandidate,
    residual_px: f64,
) -> TriangleReport {
    let side = |k: usize| match lines {
        Some(f) => SideReport {
            point: f.sides[k].line.point,
            direction: f.sides[k].line.dir,
            edge_points: f.sides[k].points.len(),
            rms_px: f.sides[k].rms,
        },
        None => SideReport {
            point: w.tip,
            direction: w.dirs[k],
            edge_points: 0,
            rms_px: 0.0,
        },
    };
    TriangleReport {
        tip: w.tip,
        corners: cand.corners(),
        tilt_deg: cand.tilt_deg,
        merged: cand.merged,
        area_px: cand.area_px,
        residual_px,
        edge_points: lines.map_or(0, TipFit::edge_points),
        sides: [side(0), side(1)],
        model: Some(ModelReport {
            line_tip: lines.map(|f| f.tip),
            blur_px: w.blur_px,
            rms_grey: w.rms_grey,
            pixels: w.pixels,
            iterations: w.iterations,
        }),
        model_rejected: None,
    }
}

fn triangle_report(f: &TipFit, cand: &TriangleCandidate) -> TriangleReport {
    let side = |k: usize| SideReport {
        point: f.sides[k].line.point,
        direction: f.sides[k].line.dir,
        edge_points: f.sides[k].points.len(),
        rms_px: f.sides[k].rms,
    };
    TriangleReport {
        tip: f.tip,
        corners: cand.corners(),
        tilt_deg: cand.tilt_deg,
        merged: cand.merged,
        area_px: cand.area_px,
        residual_px: f.residual_px(),
        edge_points: f.edge_points(),
        sides: [side(0), side(1)],
        model: None,
        model_rejected: None,
    }
}

/// The candidate the orientation chose for `feature`, or why there is none.
fn chosen<'a>(
    cands: &'a [TriangleCandidate],
    index: Option<usize>,
    want: Pointing,
    feature: &'static str,
    report: &ExtractionReport,
) -> Result<&'a TriangleCandidate, VisionError> {
    index.map(|i| &cands[i]).ok_or_else(|| {
        let mut reason = format!(
            "no triangle pointing {} among {} blob(s)",
            if want == Pointing::Down { "down" } else { "up" },
            report.blobs
        );
        for r in report.rejected.iter().take(3) {
            reason.push_str(&format!(
                "; blob of {} px at ({:.0}, {:.0}): {}",
                r.area_px, r.centroid.0, r.centroid.1, r.reason
            ));
        }
        VisionError::NotFound { feature, reason }
    })
}

/// Bounding box of the report's triangles, grown by `margin` and clipped to the image.
fn roi_around(report: &ExtractionReport, margin: f64, width: u32, height: u32) -> Option<Rect> {
    let corners: Vec<Point2<f64>> = [&report.hand, &report.target]
        .into_iter()
        .flatten()
        .flat_map(|t| t.corners.into_iter().chain(std::iter::once(t.tip)))
        .collect();
    rect_around(&corners, margin, width, height)
}

/// The rectangle around `points` grown by `margin`, within a `width` x
/// `height` image (`None` for no points).
fn rect_around(points: &[Point2<f64>], margin: f64, width: u32, height: u32) -> Option<Rect> {
    if points.is_empty() {
        return None;
    }
    let lo =
        |f: fn(&Point2<f64>) -> f64| points.iter().map(f).fold(f64::INFINITY, f64::min) - margin;
    let hi = |f: fn(&Point2<f64>) -> f64| {
        points.iter().map(f).fold(f64::NEG_INFINITY, f64::max) + margin
    };
    let clip = |x: f64, max: u32| x.clamp(0.0, f64::from(max)) as u32;
    Some(Rect {
        x0: clip(lo(|p| p.x).floor(), width),
        y0: clip(lo(|p| p.y).floor(), height),
        x1: clip(hi(|p| p.x).ceil(), width),
        y1: clip(hi(|p| p.y).ceil(), height),
    })
}

/// The summary of a search that ended in `result`, with `last` its report.
fn summarise(
    last: Option<&ExtractionReport>,
    search: SearchKind,
    result: &Result<Observation, VisionError>,
) -> ExtractorReport {
    ExtractorReport {
        search: Some(search),
        blobs: last.map_or(0, |r| r.blobs),
        rejected_blobs: last.map_or(0, |r| r.rejected.len()),
        max_residual_px: result.as_ref().ok().and_then(ExtractorReport::max_residual),
        split_merged: last.map_or(0, |r| {
            [&r.hand, &r.target]
                .into_iter()
                .flatten()
                .filter(|t| t.merged)
                .count()
        }),
        centre_fallbacks: 0,
    }
}

impl FeatureExtractor for TriangleTipExtractor {
    fn extract(&mut self, image: &GrayImage) -> Result<Observation, VisionError> {
        self.summary = ExtractorReport::default();
        let (w, h) = image.dimensions();
        if w < MIN_IMAGE_SIDE || h < MIN_IMAGE_SIDE {
            self.last = None;
            return Err(VisionError::InvalidImage {
                reason: format!("{w} x {h} px is smaller than {MIN_IMAGE_SIDE} x {MIN_IMAGE_SIDE}"),
            });
        }
        let full = Rect::full(w, h);
        let use_roi = self.params.roi_margin_px > 0.0;
        let followed = self.follow(image);
        let (result, search) = match (followed, self.roi.take()) {
            (Some(obs), _) => (Ok(obs), SearchKind::Tracked),
            (None, Some(roi)) if use_roi && roi != full => match self.search(image, roi) {
                Ok(obs) if self.moved_within_margin(&obs) => (Ok(obs), SearchKind::Roi),
                _ => (self.search(image, full), SearchKind::RoiThenFull),
            },
            (None, _) => (self.search(image, full), SearchKind::Full),
        };
        if let Ok(obs) = &result {
            self.seen = LastSeen {
                tips: [HAND_TIP, TARGET_TIP].map(|name| obs.point(name).map(|p| p.position)),
                roll_deg: self
                    .last
                    .as_ref()
                    .and_then(|r| r.roll_deg)
                    .or(self.seen.roll_deg),
                target: self
                    .last
                    .as_ref()
                    .and_then(|r| r.target.as_ref())
                    .map(|t| t.corners)
                    .or(self.seen.target),
            };
        }
        if use_roi && result.is_ok() {
            self.roi = self
                .last
                .as_ref()
                .and_then(|r| roi_around(r, self.params.roi_margin_px, w, h));
        }
        self.summary = summarise(self.last.as_ref(), search, &result);
        result
    }

    /// How the frame was searched (the region of interest, the whole frame,
    /// or the region then the whole frame), the blobs found and rejected in
    /// the area searched last, the worst tip residual and the triangles split
    /// out of a merged blob.
    fn report(&self) -> ExtractorReport {
        self.summary.clone()
    }

    fn forget(&mut self) {
        self.reset();
    }
}

#[cfg(test)]
mod report_tests {
    use super::*;
    use crate::synth::{Rng, render, triangle};
    use uvs_params::ParamGuard;

    const SIZE: (u32, u32) = (768, 576);

    fn scene(hand_tip: (f64, f64), target_tip: (f64, f64), rng: &mut Rng) -> GrayImage {
        let hand = triangle(
            Point2::new(hand_tip.0, hand_tip.1),
            48.0,
            55.0,
            8.0,
            0.05,
            2.0,
            true,
        );
        let target = triangle(
            Point2::new(target_tip.0, target_tip.1),
            62.0,
            66.0,
            -12.0,
            -0.04,
            -1.0,
            false,
        );
        render(SIZE, &[hand, target], &[], (25.0, 230.0), 0.7, 2.0, rng)
    }

    #[test]
    fn the_report_says_how_each_frame_was_searched() {
        let mut rng = Rng::new(12);
        // The region of interest: tracking by the edges would take the
        // second frame, a copy of the first.
        let mut ex = TriangleTipExtractor::new(
            TriangleTipParams {
                track_window_px: 0.0,
                ..TriangleTipParams::default()
            }
            .check(())
            .expect("valid parameters"),
        );
        assert!(ex.params().roi_margin_px > 0.0);
        assert_eq!(ex.report(), ExtractorReport::default());
        let img = scene((350.3, 300.6), (380.7, 380.2), &mut rng);
        let mut kinds = Vec::new();
        for frame in [&img, &img, &scene((600.0, 150.0), (120.0, 450.0), &mut rng)] {
            let obs = ex.extract(frame).expect("both tips");
            let (r, last) = (ex.report(), ex.last_report().expect("report"));
            assert_eq!(r.blobs, last.blobs);
            assert_eq!(r.rejected_blobs, last.rejected.len());
            assert_eq!(r.split_merged, 0);
            assert_eq!(r.centre_fallbacks, 0);
            let worst = [HAND_TIP, TARGET_TIP]
                .map(|n| obs.point(n).expect("tip").residual_px)
                .into_iter()
                .reduce(f64::max);
            assert_eq!(r.max_residual_px, worst);
            kinds.push(r.search);
        }
        // First the whole frame, then the region of interest; the triangles
        // jump away and the region fails: the whole frame again.
        assert_eq!(
            kinds,
            [SearchKind::Full, SearchKind::Roi, SearchKind::RoiThenFull].map(Some)
        );
        // Nothing bright: both searches fail, and the error has a kind.
        let flat = GrayImage::from_pixel(SIZE.0, SIZE.1, image::Luma([25]));
        let err = ex.extract(&flat).expect_err("no triangles");
        assert_eq!(err.kind(), "not-found");
        let r = ex.report();
        assert_eq!(r.search, Some(SearchKind::RoiThenFull));
        assert_eq!((r.blobs, r.max_residual_px), (0, None));
        // The report is this frame's: nothing found in it.
        let last = ex.last_report();
        assert!(
            last.is_none_or(|r| r.blobs == 0 && r.hand.is_none() && r.target.is_none()),
            "no stale report: {last:?}"
        );
        // Not searched at all: nothing known.
        let err = ex.extract(&GrayImage::new(8, 8)).expect_err("too small");
        assert_eq!(err.kind(), "invalid-image");
        assert_eq!(ex.report(), ExtractorReport::default());
    }

    #[test]
    fn a_still_scene_captured_over_and_over_stays_tracked_with_its_corners_in_place() {
        // The hand held still while the loop confirms readings: every frame
        // is the same pose with new noise. Each is followed from the last
        // one, and the base corners, which tracking measures again rather
        // than carrying over, do not wander along the sides.
        let mut rng = Rng::new(47);
        let (hand, target) = ((350.3, 300.6), (380.7, 380.2));
        let mut ex = TriangleTipExtractor::default();
        ex.extract(&scene(hand, target, &mut rng))
            .expect("both tips");
        let corners = |ex: &TriangleTipExtractor| {
            let r = ex.last_report().expect("report");
            [&r.hand, &r.target].map(|t| t.as_ref().expect("triangle").corners)
        };
        let mut first = None;
        for frame in 0..150 {
            ex.extract(&scene(hand, target, &mut rng))
                .expect("both tips");
            assert_eq!(
                ex.report().search,
                Some(SearchKind::Tracked),
                "frame {frame}"
            );
            first = first.or(Some(corners(&ex)));
        }
        let first = first.expect("tracked frames");
        for (now, then) in corners(&ex).iter().zip(&first) {
            for (a, b) in now.iter().zip(then) {
                assert!((a - b).norm() < 0.5, "corner {b} went to {a}");
            }
        }
    }

    #[test]
    fn triangles_that_moved_a_little_are_followed_by_their_edges_as_a_search_reads_them() {
        let mut rng = Rng::new(31);
        let mut ex = TriangleTipExtractor::default();
        let p = ex.params().clone();
        let window = p.track_window_px;
        let target = (380.7, 380.2);
        let mut hand = (350.3, 300.6);
        ex.extract(&scene(hand, target, &mut rng))
            .expect("both tips");
        let at = |p: (f64, f64)| Point2::new(p.0, p.1);
        // A second capture of the same pose, then moves within the window.
        for (dx, dy) in [(0.0, 0.0), (2.5, -1.5), (-3.0, 4.0), (0.4, 0.3)] {
            hand = (hand.0 + dx, hand.1 + dy);
            let img = scene(hand, target, &mut rng);
            let obs = ex.extract(&img).expect("both tips");
            assert_eq!(ex.report().search, Some(SearchKind::Tracked));
            assert_eq!(ex.report().blobs, 0, "nothing searched");
            let searched = TriangleTipExtractor::default()
                .extract(&img)
                .expect("both tips");
            for (name, truth) in [(HAND_TIP, hand), (TARGET_TIP, target)] {
                let (tracked, fresh) = (
                    obs.point(name).expect("tip"),
                    searched.point(name).expect("tip"),
                );
                let (tip, other) = (tracked.position, fresh.position);
                let sigma = |p: &PointFeature| p.sigma_px.map(|[x, y]| x.hypot(y)).expect("sigma");
                // The tracked fit reads every `track_spacing_px` of the sides,
                // the search every `edge_sample_spacing_px`: its sigma is
                // larger by about the root of their ratio, and the two
                // readings of one image agree within their sigmas.
                let ratio = (p.track_spacing_px / p.edge_sample_spacing_px).sqrt();
                assert!(
                    sigma(tracked) < 1.25 * ratio * sigma(fresh),
                    "{name}: sigma {} vs {}",
                    sigma(tracked),
                    sigma(fresh)
                );
                let both = sigma(tracked).hypot(sigma(fresh));
                assert!(
                    (tip - other).norm() < 4.0 * both,
                    "{name}: {tip} vs {other}, sigmas {both}"
                );
                assert!(
                    (tip - at(truth)).norm() < 0.15,
                    "{name}: {tip} vs {truth:?}"
                );
            }
        }
        // Farther than the window: searched for, and found where it went.
        hand = (hand.0 + 2.0 * window, hand.1 - window);
        let obs = ex
            .extract(&scene(hand, target, &mut rng))
            .expect("both tips");
        assert_eq!(ex.report().search, Some(SearchKind::Roi));
        let tip = obs.point(HAND_TIP).expect("tip").position;
        assert!((tip - at(hand)).norm() < 0.15, "{tip} vs {hand:?}");
        // The hand gone from the view: not made up from its last edges.
        let err = ex
            .extract(&scene((-400.0, -400.0), target, &mut rng))
            .expect_err("no hand");
        assert_eq!(err.kind(), "not-found");
        assert_ne!(ex.report().search, Some(SearchKind::Tracked));
    }

    #[test]
    fn a_hand_that_leaves_the_region_is_not_replaced_by_a_distractor_inside_it() {
        // A smaller triangle pointing down lies between the hand and the
        // target. The hand then moves farther than the region's margin: cut
        // by the region's border, it is rejected there, and the distractor
        // would be the only hand left in the region.
        let mut rng = Rng::new(42);
        let mut ex = TriangleTipExtractor::default();
        let margin = ex.params().roi_margin_px;
        let target = triangle(Point2::new(380.0, 420.0), 62.0, 66.0, 0.0, 0.0, 0.0, false);
        let distractor = triangle(Point2::new(300.0, 330.0), 26.0, 28.0, 0.0, 0.0, 0.0, true);
        let hand_at = |x: f64| triangle(Point2::new(x, 180.0), 48.0, 55.0, 0.0, 0.0, 0.0, true);
        let levels = (25.0, 230.0);
        for (k, x) in [360.0, 360.0 + 1.5 * margin].into_iter().enumerate() {
            let hand = hand_at(x);
            let img = render(
                SIZE,
                &[hand, target, distractor],
                &[],
                levels,
                0.7,
                2.0,
                &mut rng,
            );
            let obs = ex.extract(&img).expect("both tips");
            let found = obs.point(HAND_TIP).expect("hand").position;
            assert!((found - hand[0]).norm() < 0.3, "frame {k}: hand at {found}");
            let searched = if k == 0 {
                SearchKind::Full
            } else {
                SearchKind::RoiThenFull
            };
            assert_eq!(ex.report().search, Some(searched));
        }
    }

    #[test]
    fn every_error_has_its_kind() {
        let errors = [
            VisionError::NotFound {
                feature: HAND_TIP,
                reason: String::new(),
            },
            VisionError::Ambiguous {
                feature: HAND_TIP,
                candidates: 2,
                reason: String::new(),
            },
            VisionError::InvalidImage {
                reason: String::new(),
            },
        ];
        assert_eq!(errors.map(|e| e.kind()), VisionError::KINDS);
        // as_str is the serde name.
        for k in [SearchKind::Full, SearchKind::Roi, SearchKind::RoiThenFull] {
            use serde::de::IntoDeserializer;
            use serde::de::value::{Error, StrDeserializer};
            let de: StrDeserializer<'_, Error> = k.as_str().into_deserializer();
            assert_eq!(SearchKind::deserialize(de), Ok(k));
        }
        assert_eq!(SearchKind::RoiThenFull.as_str(), "roi-then-full");
    }
}
