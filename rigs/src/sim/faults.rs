//! Faults the simulated rig injects (TOML `[rig.faults]`), each with its rate
//! or size; all off by default, and then nothing here draws a number, so a
//! config without faults gives the same trials bit for bit.
//!
//! Image faults are applied to each rendered image, after the sensor noise:
//! a dropped frame (the frame grabber's empty buffer), spurious bright blobs
//! (reflections, glints), a bar across part of a feature (occlusion), a
//! lighting change (gain, offset and a shadow edge). Motion faults change
//! what the arm does: motor noise (a move ends off its target), backlash
//! (reversing a motor takes up slack before the joint follows). Encoder
//! glitches change what the encoders report, not where the arm is. Feature
//! outliers act on what the vision reports, so they are applied by the trial
//! loop (`uvs-experiments`), which holds the extractors; their parameters
//! live here with the others.
//!
//! Faults draw from their own generator (seeded from the trial's noise seed),
//! so turning one on does not change the sensor noise of the images.

use image::GrayImage;
use nalgebra::Point2;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};
use uvs_params::{ParamError, ParamGuard};

/// The faults to inject; every field's default is "none".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    /// Probability that an image is lost: the camera delivers a black frame.
    pub dropped_frames: f64,
    /// Spurious bright blobs (reflections) in every image: this many, each at
    /// a random place, 2-8 px in radius, saturated.
    pub spurious_blobs: u32,
    /// Probability that an image has a feature partly occluded: a bar of the
    /// table's grey, 3-8 px wide and 40 px long at a random angle, through a
    /// random point within 25 px of the hand's or the target's tip.
    pub occlusion: f64,
    /// Size of the lighting's change from image to image, as a fraction: each
    /// image's gain is drawn within 1 +- this, its offset within +- this
    /// times 100 grey levels, and half the images get a shadow edge (one side
    /// of a random line darkened by this fraction).
    pub lighting_change: f64,
    /// Probability that an encoder reading is wrong: one motor's count is off
    /// by `glitch_counts` (either sign) in what the rig reports; the arm is
    /// where it was.
    pub encoder_glitches: f64,
    /// How far a glitched encoder count is off, counts.
    pub glitch_counts: i32,
    /// Standard deviation of where a move ends around its target, per motor,
    /// counts (the encoders report where it ended).
    pub motor_noise_counts: f64,
    /// Backlash per motor, counts: after a motor reverses, the joint follows
    /// only once this much slack is taken up (the encoders, on the motor,
    /// do not see it).
    pub backlash_counts: u32,
    /// Outliers in the features the vision reports.
    pub feature_outliers: OutlierConfig,
}

impl Default for FaultConfig {
    fn default() -> Self {
        Self {
            dropped_frames: 0.0,
            spurious_blobs: 0,
            occlusion: 0.0,
            lighting_change: 0.0,
            encoder_glitches: 0.0,
            glitch_counts: 300,
            motor_noise_counts: 0.0,
            backlash_counts: 0,
            feature_outliers: OutlierConfig::default(),
        }
    }
}

/// Outlier feature measurements: with probability `probability` a capture's
/// reading is an outlier, and then one of its points, in one view (both
/// chosen at random), is displaced by an offset drawn from `model`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct OutlierConfig {
    /// Probability that a capture's reading is an outlier.
    pub probability: f64,
    /// The offsets' distribution.
    pub model: OutlierModel,
    /// The offsets' scale, pixels: the outlier component's standard deviation
    /// per axis (Gaussian mixture), or the stable law's scale.
    pub scale_px: f64,
    /// The stable law's index alpha, in (0, 2] (2: Gaussian, 1: Cauchy).
    pub alpha: f64,
}

impl Default for OutlierConfig {
    fn default() -> Self {
        Self {
            probability: 0.0,
            model: OutlierModel::GaussianMixture,
            scale_px: 10.0,
            alpha: 1.5,
        }
    }
}

/// The distribution of an outlier's offset, per axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "kebab-case")]
pub enum OutlierModel {
    /// The wide component of a two-Gaussian mixture: normal with standard
    /// deviation `scale_px`.
    GaussianMixture,
    /// Symmetric alpha-stable with index `alpha` and scale `scale_px`
    /// (heavy tails: a few offsets far out).
    AlphaStable,
}

impl ParamGuard for FaultConfig {
    type Context = ();

    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        for (key, p) in [
            ("dropped_frames", self.dropped_frames),
            ("occlusion", self.occlusion),
            ("encoder_glitches", self.encoder_glitches),
            (
                "feature_outliers.probability",
                self.feature_outliers.probability,
            ),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(ParamError::new(
                    key,
                    format!("must be a probability in [0, 1], got {p}"),
                ));
            }
        }
        if !(0.0..1.0).contains(&self.lighting_change) {
            return Err(ParamError::new(
                "lighting_change",
                format!("must be a fraction in [0, 1), got {}", self.lighting_change),
            ));
        }
        if !(self.motor_noise_counts.is_finite() && self.motor_noise_counts >= 0.0) {
            return Err(ParamError::new(
                "motor_noise_counts",
                format!("must be zero or positive, got {}", self.motor_noise_counts),
            ));
        }
        if self.glitch_counts <= 0 {
            return Err(ParamError::new("glitch_counts", "must be positive"));
        }
        let o = &self.feature_outliers;
        if !(o.scale_px.is_finite() && o.scale_px > 0.0) {
            return Err(ParamError::new(
                "feature_outliers.scale_px",
                format!("must be a positive number, got {}", o.scale_px),
            ));
        }
        if !(o.alpha > 0.0 && o.alpha <= 2.0) {
            return Err(ParamError::new(
                "feature_outliers.alpha",
                format!("must be in (0, 2], got {}", o.alpha),
            ));
        }
        Ok(())
    }
}

impl FaultConfig {
    /// Whether any image fault is on (else images are left as rendered).
    fn touches_images(&self) -> bool {
        self.dropped_frames > 0.0
            || self.spurious_blobs > 0
            || self.occlusion > 0.0
            || self.lighting_change > 0.0
    }

    /// Apply the image faults to one rendered image; `tips` are the true
    /// tips in it (hand, target) for the occluder, `table` the table's grey.
    pub(super) fn apply<R: Rng>(
        &self,
        image: &mut GrayImage,
        tips: [Option<Point2<f64>>; 2],
        table: f64,
        rng: &mut R,
    ) {
        if !self.touches_images() {
            return;
        }
        if self.dropped_frames > 0.0 && rng.random_bool(self.dropped_frames) {
            image.fill(0);
            return;
        }
        let (w, h) = (f64::from(image.width()), f64::from(image.height()));
        if self.lighting_change > 0.0 {
            let l = self.lighting_change;
            let gain = rng.random_range(1.0 - l..=1.0 + l);
            let offset = rng.random_range(-l..=l) * 100.0;
            // A shadow edge: the points on one side of a line through a
            // random point, at a random angle.
            let shadow = rng.random_bool(0.5).then(|| {
                let (cx, cy) = (rng.random_range(0.0..w), rng.random_range(0.0..h));
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                (cx, cy, a.cos(), a.sin())
            });
            for (x, y, px) in image.enumerate_pixels_mut() {
                let mut v = f64::from(px.0[0]) * gain + offset;
                if let Some((cx, cy, nx, ny)) = shadow
                    && (f64::from(x) - cx) * nx + (f64::from(y) - cy) * ny > 0.0
                {
                    v *= 1.0 - l;
                }
                px.0[0] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
        for _ in 0..self.spurious_blobs {
            let centre = Point2::new(rng.random_range(0.0..w), rng.random_range(0.0..h));
            let radius = rng.random_range(2.0..=8.0);
            paint(
                image,
                (centre, radius + 1.0),
                |p| radius + 0.5 - (p - centre).norm(),
                255.0,
            );
        }
        if self.occlusion > 0.0 && rng.random_bool(self.occlusion) {
            let known: Vec<Point2<f64>> = tips.into_iter().flatten().collect();
            if !known.is_empty() {
                let tip = known[rng.random_range(0..known.len())];
                let (r, a) = (
                    rng.random_range(0.0..=25.0),
                    rng.random_range(0.0..std::f64::consts::TAU),
                );
                let through = tip + nalgebra::Vector2::new(a.cos(), a.sin()) * r;
                let angle = rng.random_range(0.0..std::f64::consts::PI);
                let along = nalgebra::Vector2::new(angle.cos(), angle.sin());
                let across = nalgebra::Vector2::new(-along.y, along.x);
                let half_width = rng.random_range(1.5..=4.0);
                paint(
                    image,
                    (through, 22.0),
                    |p| {
                        let d = p - through;
                        let inside_length = 20.0 - d.dot(&along).abs();
                        let inside_width = half_width - d.dot(&across).abs();
                        inside_length.min(inside_width) + 0.5
                    },
                    table,
                );
            }
        }
    }
}

/// Paint `grey` over the pixels where `inside` (a signed distance, pixels,
/// positive inside) is positive, anti-aliased over one pixel, within the
/// image, scanning only the square of half-side `reach` about `centre`.
fn paint(
    image: &mut GrayImage,
    (centre, reach): (Point2<f64>, f64),
    inside: impl Fn(Point2<f64>) -> f64,
    grey: f64,
) {
    let span = |c: f64, n: u32| {
        let lo = (c - reach).floor().max(0.0) as u32;
        let hi = ((c + reach).ceil().max(0.0) as u32).min(n);
        lo..hi
    };
    for y in span(centre.y, image.height()) {
        for x in span(centre.x, image.width()) {
            let p = Point2::new(f64::from(x) + 0.5, f64::from(y) + 0.5);
            let cover = inside(p).clamp(0.0, 1.0);
            if cover > 0.0 {
                let px = &mut image.get_pixel_mut(x, y).0[0];
                *px = (f64::from(*px) * (1.0 - cover) + grey * cover).round() as u8;
            }
        }
    }
}

/// The faults' generator for a trial whose sensor noise is seeded by
/// `noise_seed` (a stream of its own).
pub(super) fn rng(noise_seed: u64) -> rand_chacha::ChaCha8Rng {
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(noise_seed);
    rng.set_stream(0xFA_017);
    rng
}

/// What the motion faults leave of the arm's state between moves.
#[derive(Debug, Clone, Default)]
pub(super) struct MotorState {
    /// Per joint (zed, shoulder, elbow, yaw): how far the joint lags the
    /// motor, counts, within +- backlash / 2.
    pub slack: [f64; 4],
    /// The encoder glitch of the current reading: (joint, counts off).
    pub glitch: Option<(usize, i32)>,
}

impl FaultConfig {
    /// Where a move to `to` ends (motor noise), for the joints in `moved`.
    pub(super) fn landing<R: Rng>(&self, to: [i32; 4], moved: &[usize], rng: &mut R) -> [i32; 4] {
        if self.motor_noise_counts <= 0.0 {
            return to;
        }
        let mut out = to;
        for &j in moved {
            out[j] += (self.motor_noise_counts * standard_normal(rng)).round() as i32;
        }
        out
    }

    /// Take up the backlash of a motor move from `from` to `to`: the new
    /// slack per joint (the joint is at motor counts minus slack).
    pub(super) fn take_up(&self, state: &mut MotorState, from: [i32; 4], to: [i32; 4]) {
        let half = f64::from(self.backlash_counts) / 2.0;
        if half == 0.0 {
            return;
        }
        for j in 0..4 {
            let d = f64::from(to[j] - from[j]);
            // The motor moves d; the joint stays until the slack reaches
            // its end on the side of the motion.
            state.slack[j] = (state.slack[j] + d).clamp(-half, half);
        }
    }

    /// Draw the encoder glitch of the next reading over the joints `commanded`.
    pub(super) fn glitch<R: Rng>(&self, commanded: &[usize], rng: &mut R) -> Option<(usize, i32)> {
        if self.encoder_glitches <= 0.0 || commanded.is_empty() {
            return None;
        }
        rng.random_bool(self.encoder_glitches).then(|| {
            let j = commanded[rng.random_range(0..commanded.len())];
            let sign = if rng.random_bool(0.5) { 1 } else { -1 };
            (j, sign * self.glitch_counts)
        })
    }
}

/// One capture's outlier: which view, which of its points (`pick` in
/// [0, 1): the point at that fraction of the list) and by how much.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureOutlier {
    /// 0 left, 1 right.
    pub view: usize,
    /// Where in the view's list of points the displaced one is, in [0, 1).
    pub pick: f64,
    /// The displacement (x, y), pixels.
    pub offset: [f64; 2],
}

impl OutlierConfig {
    /// Whether this capture's reading is an outlier, and if so which point
    /// is displaced and by how much.
    pub fn draw_outlier<R: Rng>(&self, rng: &mut R) -> Option<FeatureOutlier> {
        let offset = self.draw(rng)?;
        Some(FeatureOutlier {
            view: usize::from(rng.random_bool(0.5)),
            pick: rng.random(),
            offset,
        })
    }

    /// Whether this capture's reading is an outlier; if so, the offset (x, y)
    /// of its displaced point, pixels.
    pub fn draw<R: Rng>(&self, rng: &mut R) -> Option<[f64; 2]> {
        if self.probability <= 0.0 || !rng.random_bool(self.probability) {
            return None;
        }
        let mut axis = || match self.model {
            OutlierModel::GaussianMixture => self.scale_px * standard_normal(rng),
            OutlierModel::AlphaStable => self.scale_px * symmetric_stable(self.alpha, rng),
        };
        Some([axis(), axis()])
    }
}

/// A standard normal draw (Box-Muller: two uniforms, one normal kept; the
/// sampler runs a few times a capture, so the second is not worth keeping).
pub fn standard_normal<R: Rng>(rng: &mut R) -> f64 {
    let u: f64 = 1.0 - rng.random::<f64>();
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// A standard symmetric alpha-stable draw by Chambers, Mallows and Stuck
/// (1976). Written here: rand_distr has the Cauchy (alpha 1) but no stable
/// law, and the formula is a few lines.
pub fn symmetric_stable<R: Rng>(alpha: f64, rng: &mut R) -> f64 {
    let half_pi = std::f64::consts::FRAC_PI_2;
    let v = rng.random_range(-half_pi..half_pi);
    let w = -(1.0 - rng.random::<f64>()).ln();
    if (alpha - 1.0).abs() < 1e-9 {
        return v.tan();
    }
    (alpha * v).sin() / v.cos().powf(1.0 / alpha)
        * ((v * (1.0 - alpha)).cos() / w).powf((1.0 - alpha) / alpha)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn no_faults_leave_the_image_and_the_generator_untouched() {
        let mut image = GrayImage::from_pixel(40, 30, image::Luma([100]));
        let before = image.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        FaultConfig::default().apply(&mut image, [None, None], 25.0, &mut rng);
        assert_eq!(image, before);
        let mut fresh = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(rng.random::<u64>(), fresh.random::<u64>());
    }

    #[test]
    fn a_dropped_frame_is_black() {
        let mut image = GrayImage::from_pixel(40, 30, image::Luma([100]));
        let faults = FaultConfig {
            dropped_frames: 1.0,
            ..FaultConfig::default()
        };
        faults.apply(
            &mut image,
            [None, None],
            25.0,
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        assert!(image.pixels().all(|p| p.0[0] == 0));
    }

    #[test]
    fn blobs_are_saturated_and_an_occluder_paints_the_table_grey_near_a_tip() {
        let mut image = GrayImage::from_pixel(200, 150, image::Luma([100]));
        let faults = FaultConfig {
            spurious_blobs: 2,
            occlusion: 1.0,
            ..FaultConfig::default()
        };
        let tip = Point2::new(100.0, 75.0);
        faults.apply(
            &mut image,
            [Some(tip), None],
            25.0,
            &mut ChaCha8Rng::seed_from_u64(3),
        );
        assert!(image.pixels().filter(|p| p.0[0] == 255).count() >= 2 * 12);
        let grey: Vec<(u32, u32)> = image
            .enumerate_pixels()
            .filter(|(_, _, p)| p.0[0] == 25)
            .map(|(x, y, _)| (x, y))
            .collect();
        assert!(grey.len() > 40, "{} occluded pixels", grey.len());
        assert!(grey.iter().all(|&(x, y)| {
            (f64::from(x) + 0.5 - tip.x).hypot(f64::from(y) + 0.5 - tip.y) < 25.0 + 21.0 + 5.0
        }));
    }

    #[test]
    fn backlash_holds_the_joint_until_the_slack_is_taken_up() {
        let faults = FaultConfig {
            backlash_counts: 10,
            ..FaultConfig::default()
        };
        let mut state = MotorState::default();
        faults.take_up(&mut state, [0; 4], [100, 0, 0, 0]);
        assert_eq!(state.slack[0], 5.0);
        // Reversing by 4: the joint has not moved yet.
        faults.take_up(&mut state, [100, 0, 0, 0], [96, 0, 0, 0]);
        assert_eq!(state.slack[0], 1.0);
        faults.take_up(&mut state, [96, 0, 0, 0], [80, 0, 0, 0]);
        assert_eq!(state.slack[0], -5.0);
    }

    #[test]
    fn outliers_come_at_their_rate_and_stable_ones_have_heavy_tails() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let c = OutlierConfig {
            probability: 0.4,
            ..OutlierConfig::default()
        };
        let n = 20_000;
        let drawn: Vec<[f64; 2]> = (0..n).filter_map(|_| c.draw(&mut rng)).collect();
        let rate = drawn.len() as f64 / f64::from(n);
        assert!((rate - 0.4).abs() < 0.02, "rate {rate}");
        let sd = (drawn.iter().map(|d| d[0] * d[0]).sum::<f64>() / drawn.len() as f64).sqrt();
        assert!((sd - 10.0).abs() < 0.5, "sd {sd}");
        // Cauchy (alpha 1): the median of |x| is the scale; alpha-stable
        // draws at 1.5 reach past 20 scales far more often than a normal.
        let cauchy: Vec<f64> = (0..n)
            .map(|_| symmetric_stable(1.0, &mut rng).abs())
            .collect();
        let mut sorted = cauchy.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        assert!((median - 1.0).abs() < 0.05, "median {median}");
        let far = (0..n)
            .filter(|_| symmetric_stable(1.5, &mut rng).abs() > 20.0)
            .count();
        assert!(far > 20, "{far} beyond 20 scales");
    }
}
