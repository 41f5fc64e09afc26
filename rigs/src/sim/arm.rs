//! RTX-like SCARA kinematics in encoder counts (shared/RTX.md).
//!
//! The column ("zed") moves the arm vertically; shoulder and elbow rotate about
//! vertical axes; the wrist yaw turns the hand. The simulator works in the true,
//! slightly wrong geometry of one trial ([`ArmErrors`]); nothing in the control
//! path ever sees it.

use nalgebra::{Point3, Vector2};
use serde::{Deserialize, Serialize};

/// Joint indices of the full arm state.
pub const ZED: usize = 0;
/// Shoulder joint index.
pub const SHOULDER: usize = 1;
/// Elbow joint index.
pub const ELBOW: usize = 2;
/// Wrist yaw joint index.
pub const YAW: usize = 3;
/// Names of the joints, by index.
pub const JOINT_NAMES: [&str; 4] = ["zed", "shoulder", "elbow", "yaw"];

/// The nominal arm: link lengths, column height, counts per unit and ranges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Upper arm (shoulder to elbow), mm.
    pub upper_arm_mm: f64,
    /// Lower arm (elbow to wrist axis), mm.
    pub lower_arm_mm: f64,
    /// Height of the hand point above the table at zed = 0 counts (the top), mm.
    pub hand_height_at_top_mm: f64,
    /// Zed counts per mm (negative counts move down).
    pub zed_counts_per_mm: f64,
    /// Shoulder counts per degree.
    pub shoulder_counts_per_deg: f64,
    /// Elbow counts per degree.
    pub elbow_counts_per_deg: f64,
    /// Yaw counts per degree.
    pub yaw_counts_per_deg: f64,
    /// Zed range, counts.
    pub zed_range: [i32; 2],
    /// Shoulder range, counts.
    pub shoulder_range: [i32; 2],
    /// Elbow range, counts.
    pub elbow_range: [i32; 2],
    /// Yaw range, counts.
    pub yaw_range: [i32; 2],
    /// Largest change of any motor in one move, counts (a safety bound).
    pub max_step_counts: i32,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            upper_arm_mm: 253.5,
            lower_arm_mm: 253.5,
            hand_height_at_top_mm: 700.0,
            zed_counts_per_mm: 3.750,
            shoulder_counts_per_deg: 29.221,
            elbow_counts_per_deg: 14.611,
            yaw_counts_per_deg: 9.740,
            zed_range: [-3478, 0],
            shoulder_range: [-2630, 2630],
            elbow_range: [-2630, 2206],
            yaw_range: [-1071, 1071],
            max_step_counts: 800,
        }
    }
}

/// How wrong the nominal model is in one trial: drawn per trial, uniformly
/// within the bounds of [`ArmErrorConfig`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ArmErrors {
    /// Added to the upper arm, mm.
    pub upper_arm_mm: f64,
    /// Added to the lower arm, mm.
    pub lower_arm_mm: f64,
    /// Relative error of each joint's counts per unit (zed, shoulder, elbow, yaw).
    pub scale: [f64; 4],
    /// Offset of each rotary joint's zero (shoulder, elbow, yaw), degrees.
    pub zero_offset_deg: [f64; 3],
}

/// Bounds of the per-trial kinematic errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct ArmErrorConfig {
    /// Link lengths are off by up to this much, mm.
    pub link_mm: f64,
    /// Counts per unit are off by up to this fraction.
    pub scale: f64,
    /// Joint zeros are off by up to this much, degrees.
    pub zero_offset_deg: f64,
}

impl Default for ArmErrorConfig {
    fn default() -> Self {
        Self {
            link_mm: 2.0,
            scale: 0.01,
            zero_offset_deg: 1.0,
        }
    }
}

/// The true arm of one trial: nominal geometry plus errors.
#[derive(Debug, Clone)]
pub struct Arm {
    config: ArmConfig,
    errors: ArmErrors,
}

/// Where the hand is: its control point and its heading about the vertical.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandPose {
    /// The hand point (wrist axis, at the hand's lowest point), mm.
    pub point: Point3<f64>,
    /// Heading of the hand about the vertical axis, radians from +x.
    pub heading: f64,
}

impl Arm {
    /// An arm with the given nominal geometry and true errors.
    pub fn new(config: ArmConfig, errors: ArmErrors) -> Self {
        Self { config, errors }
    }

    /// The nominal geometry.
    pub fn config(&self) -> &ArmConfig {
        &self.config
    }

    /// Range of joint `j`, counts.
    pub fn range(&self, j: usize) -> [i32; 2] {
        match j {
            ZED => self.config.zed_range,
            SHOULDER => self.config.shoulder_range,
            ELBOW => self.config.elbow_range,
            _ => self.config.yaw_range,
        }
    }

    fn lengths(&self) -> (f64, f64) {
        (
            self.config.upper_arm_mm + self.errors.upper_arm_mm,
            self.config.lower_arm_mm + self.errors.lower_arm_mm,
        )
    }

    fn counts_per_unit(&self, j: usize) -> f64 {
        let nominal = match j {
            ZED => self.config.zed_counts_per_mm,
            SHOULDER => self.config.shoulder_counts_per_deg,
            ELBOW => self.config.elbow_counts_per_deg,
            _ => self.config.yaw_counts_per_deg,
        };
        nominal * (1.0 + self.errors.scale[j])
    }

    /// Joint angles in radians (shoulder, elbow, yaw) and zed in mm for counts
    /// `q` (as real numbers, so paths can be interpolated).
    fn joints(&self, q: &[f64; 4]) -> (f64, f64, f64, f64) {
        let zed_mm = q[ZED] / self.counts_per_unit(ZED);
        let shoulder = (q[SHOULDER] / self.counts_per_unit(SHOULDER)
            + self.errors.zero_offset_deg[0])
            .to_radians();
        let elbow =
            (q[ELBOW] / self.counts_per_unit(ELBOW) + self.errors.zero_offset_deg[1]).to_radians();
        // The yaw motor is coupled to the elbow: yaw_motor = yaw + elbow / 2.
        let elbow_deg = q[ELBOW] / self.counts_per_unit(ELBOW);
        let yaw = ((q[YAW] / self.counts_per_unit(YAW)) - elbow_deg / 2.0
            + self.errors.zero_offset_deg[2])
            .to_radians();
        (zed_mm, shoulder, elbow, yaw)
    }

    /// Forward kinematics: counts -> hand pose.
    pub fn hand_pose(&self, q: &[f64; 4]) -> HandPose {
        let (l1, l2) = self.lengths();
        let (zed_mm, shoulder, elbow, yaw) = self.joints(q);
        let wrist = Vector2::new(shoulder.cos(), shoulder.sin()) * l1
            + Vector2::new((shoulder + elbow).cos(), (shoulder + elbow).sin()) * l2;
        HandPose {
            point: Point3::new(wrist.x, wrist.y, self.config.hand_height_at_top_mm + zed_mm),
            heading: shoulder + elbow + yaw,
        }
    }

    /// Inverse kinematics in the true geometry (elbow bent to positive angles),
    /// used only to set up a trial's start pose. Returns counts (zed, shoulder,
    /// elbow) as reals, keeping yaw at `yaw_counts`; `None` if out of reach.
    pub fn inverse(&self, point: &Point3<f64>, yaw_counts: f64) -> Option<[f64; 4]> {
        let (l1, l2) = self.lengths();
        let r2 = point.x * point.x + point.y * point.y;
        let c2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        if !(-1.0..=1.0).contains(&c2) {
            return None;
        }
        let elbow = c2.acos();
        let shoulder = point.y.atan2(point.x) - (l2 * elbow.sin()).atan2(l1 + l2 * elbow.cos());
        let shoulder_counts = (shoulder.to_degrees() - self.errors.zero_offset_deg[0])
            * self.counts_per_unit(SHOULDER);
        let elbow_counts =
            (elbow.to_degrees() - self.errors.zero_offset_deg[1]) * self.counts_per_unit(ELBOW);
        let zed_counts = (point.z - self.config.hand_height_at_top_mm) * self.counts_per_unit(ZED);
        Some([zed_counts, shoulder_counts, elbow_counts, yaw_counts])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_then_forward_returns_the_point() {
        let errors = ArmErrors {
            upper_arm_mm: 1.5,
            lower_arm_mm: -1.0,
            scale: [0.01, -0.005, 0.008, 0.0],
            zero_offset_deg: [0.5, -0.7, 0.2],
        };
        let arm = Arm::new(ArmConfig::default(), errors);
        let p = Point3::new(380.0, 40.0, 250.0);
        let q = arm.inverse(&p, 0.0).expect("reachable");
        let back = arm.hand_pose(&q).point;
        assert!((back - p).norm() < 1e-9, "{back} vs {p}");
        assert!(arm.inverse(&Point3::new(600.0, 0.0, 0.0), 0.0).is_none());
    }

    #[test]
    fn counts_have_the_rtx_resolution() {
        let arm = Arm::new(ArmConfig::default(), ArmErrors::default());
        let q = arm
            .inverse(&Point3::new(380.0, 0.0, 200.0), 0.0)
            .expect("reachable");
        let base = arm.hand_pose(&q).point;
        for j in [ZED, SHOULDER, ELBOW] {
            let mut q1 = q;
            q1[j] += 1.0;
            let d = (arm.hand_pose(&q1).point - base).norm();
            // One count moves the hand a fraction of a millimetre (RTX.md: ~0.3 mm).
            assert!(d > 0.1 && d < 0.4, "joint {j}: {d} mm a count");
        }
    }
}
