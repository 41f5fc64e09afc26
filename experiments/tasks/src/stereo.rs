//! The paper's feature map: a point seen in both images becomes
//! p = (x_L, x_R, y_L), the left and right image x and the left image's y,
//! y pointing up as in the paper (y_L = height - v_L). It is the tasks'
//! choice of features, so it lives here: the rigs report pixels, the
//! recorder maps the simulator's true image Jacobian through the same map.

use nalgebra::{DMatrix, Matrix4, Point2, SymmetricEigen, Vector3, Vector4};

/// p = (x_L, x_R, y_L) from one point's pixel positions in the left and
/// right image of height `image_height`.
pub fn stereo_point(left: &Point2<f64>, right: &Point2<f64>, image_height: u32) -> Vector3<f64> {
    Vector3::new(left.x, right.x, f64::from(image_height) - left.y)
}

/// [`picture_jacobian`] with each camera's pixel rows (u, v) first turned by
/// `-tilt` (left, right; `None`: as they are): the Jacobian of p formed
/// upright in each camera's measured vertical, as the align task forms it.
pub fn upright_picture_jacobian(
    image: &DMatrix<f64>,
    upright_deg: [Option<f64>; 2],
) -> DMatrix<f64> {
    if image.nrows() != 4 {
        return picture_jacobian(image);
    }
    let mut turned = image.clone();
    for (camera, tilt) in upright_deg.iter().enumerate() {
        if let Some(t) = tilt {
            let (s, c) = (-t.to_radians()).sin_cos();
            let (u, v) = (image.row(2 * camera), image.row(2 * camera + 1));
            turned.set_row(2 * camera, &(u * c - v * s));
            turned.set_row(2 * camera + 1, &(u * s + v * c));
        }
    }
    picture_jacobian(&turned)
}

/// The Jacobian of p from the Jacobian of a point's pixel coordinates,
/// rows (u_L, v_L, u_R, v_R): rows (u_L, u_R, -v_L). A matrix of any other
/// height has no such rows and maps to an empty one.
pub fn picture_jacobian(image: &DMatrix<f64>) -> DMatrix<f64> {
    if image.nrows() != 4 {
        return DMatrix::zeros(0, image.ncols());
    }
    let mut p = image.select_rows(&[0, 2, 1]);
    p.row_mut(2).neg_mut();
    p
}

/// A point's four image coordinates (x_L, y_L, x_R, y_R), pixels as the
/// cameras give them.
pub fn image_point(left: &Point2<f64>, right: &Point2<f64>) -> Vector4<f64> {
    Vector4::new(left.x, left.y, right.x, right.y)
}

/// The probe motions span three dimensions when their third-largest spread
/// is beyond this many of the noise's.
const SPAN_SIGMAS: f64 = 3.0;

/// Whether the two views see the same points. A point seen in both images
/// has four image coordinates but only three degrees of freedom, so the
/// images of its small motions, and of the offsets between nearby points,
/// lie in one 3-D subspace of the 4-D image space (locally, the affine
/// epipolar constraint). Its normal is learnt from the hand's motions in a
/// probe sequence, with no calibration; a later motion of the hand, or the
/// hand-to-target offset, with a large part along that normal means one
/// view is not seeing what the other sees (a misread tip) or the views'
/// relation changed (a knocked camera).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewAgreement {
    /// Unit normal of the subspace; `None` until learnt.
    normal: Option<Vector4<f64>>,
    /// The hand's readings in the current probe sequence.
    readings: Vec<Vector4<f64>>,
}

impl ViewAgreement {
    /// A probe sequence starts at `hand`: forget the subspace, to be learnt
    /// again from this sequence's motions.
    pub fn restart(&mut self, hand: Vector4<f64>) {
        self.normal = None;
        self.readings = vec![hand];
    }

    /// The hand seen at `hand` during the probe sequence.
    pub fn probed(&mut self, hand: Vector4<f64>) {
        self.readings.push(hand);
    }

    /// Whether a probe sequence's readings wait for [`ViewAgreement::learn`].
    pub fn pending(&self) -> bool {
        self.normal.is_none() && !self.readings.is_empty()
    }

    /// The probe sequence is over: the normal is the direction in which its
    /// motions (between consecutive readings) vary least, the smallest
    /// eigenvector of their scatter (total least squares). None when the
    /// motions do not span three dimensions well beyond `noise_px`, the
    /// size of a reading's noise.
    pub fn learn(&mut self, noise_px: f64) {
        let motions = self.readings.len().saturating_sub(1);
        let scatter = self
            .readings
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(Matrix4::zeros(), |s, d| s + d * d.transpose());
        self.readings.clear();
        let eigen = SymmetricEigen::new(scatter);
        let mut order: Vec<usize> = (0..4).collect();
        order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
        let spread = |k: usize| eigen.eigenvalues[order[k]].max(0.0).sqrt();
        // The third-largest spread of the motions against what the noise of
        // two readings per motion gives along any direction.
        let noise = SPAN_SIGMAS * (2.0 * motions as f64).sqrt() * noise_px;
        self.normal = (spread(1) > noise && spread(1) > 1e-9 * spread(3))
            .then(|| eigen.eigenvectors.column(order[0]).into_owned());
    }

    /// Forget the subspace (no check until the next probe sequence).
    pub fn forget(&mut self) {
        self.normal = None;
        self.readings.clear();
    }

    /// The part of `offset` (the 4-D difference of two points or of one
    /// point's two readings) along the normal, pixels; `None` before one is learnt.
    pub fn off_subspace(&self, offset: &Vector4<f64>) -> Option<f64> {
        self.normal.map(|n| n.dot(offset))
    }

    /// Whether `offset`, whose coordinates have standard deviations
    /// `sigma`, leaves the subspace by more than `floor_px`, plus
    /// `fraction` of its length (the subspace turns as the points move
    /// across the images, perspective), plus what the noise explains
    /// ([`crate::servo`]'s arrival sigmas). Never before a subspace is learnt.
    pub fn disagree(
        &self,
        offset: &Vector4<f64>,
        sigma: Option<&Vector4<f64>>,
        floor_px: f64,
        fraction: f64,
    ) -> bool {
        let Some(n) = self.normal else {
            return false;
        };
        let off = n.dot(offset);
        let noise = sigma.map_or(0.0, |s| n.component_mul(s).norm());
        !crate::servo::within_noise(
            [off].iter(),
            [noise].iter(),
            floor_px + fraction * offset.norm(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_picture_jacobian_is_the_derivative_of_the_stereo_point() {
        // A point moving (1, 2) px per count in the left image, (3, -1) in the right.
        let image = DMatrix::from_row_slice(4, 1, &[1.0, 2.0, 3.0, -1.0]);
        let at = |t: f64| {
            stereo_point(
                &Point2::new(10.0 + t, 20.0 + 2.0 * t),
                &Point2::new(30.0 + 3.0 * t, 40.0 - t),
                576,
            )
        };
        let moved = at(1.0) - at(0.0);
        let j = picture_jacobian(&image);
        assert_eq!(j.shape(), (3, 1));
        assert!((j.column(0) - moved).norm() < 1e-12, "{j} vs {moved}");
        assert_eq!(picture_jacobian(&DMatrix::zeros(3, 2)).shape(), (0, 2));
    }

    #[test]
    fn the_upright_picture_jacobian_is_that_of_the_turned_point() {
        // The left image turned by -30 degrees (its vertical tilted 30), the right as it is.
        let image = DMatrix::from_row_slice(4, 1, &[1.0, 2.0, 3.0, -1.0]);
        let turn = nalgebra::Rotation2::new(-30f64.to_radians());
        let at = |t: f64| {
            stereo_point(
                &(turn * Point2::new(10.0 + t, 20.0 + 2.0 * t)),
                &Point2::new(30.0 + 3.0 * t, 40.0 - t),
                576,
            )
        };
        let moved = at(1.0) - at(0.0);
        let j = upright_picture_jacobian(&image, [Some(30.0), None]);
        assert!((j.column(0) - moved).norm() < 1e-12, "{j} vs {moved}");
        assert_eq!(
            upright_picture_jacobian(&image, [None, None]),
            picture_jacobian(&image)
        );
    }

    /// A stereo pair of pinhole cameras looking at the origin from
    /// `distance` mm, `baseline` apart, the right one rolled by `roll_deg`:
    /// a 3-D point's four image coordinates.
    fn cameras(roll_deg: f64) -> impl Fn(Vector3<f64>) -> Vector4<f64> {
        move |p: Vector3<f64>| {
            let (f, distance, half) = (800.0, 1000.0, 150.0);
            let project = |x: f64| {
                let z = distance + p.z;
                Point2::new(400.0 + f * (p.x - x) / z, 300.0 + f * p.y / z)
            };
            let turn = nalgebra::Rotation2::new(roll_deg.to_radians());
            let right = Point2::from(turn * (project(half) - Point2::new(400.0, 300.0)))
                + nalgebra::Vector2::new(400.0, 300.0);
            image_point(&project(-half), &right)
        }
    }

    fn learnt(see: &impl Fn(Vector3<f64>) -> Vector4<f64>) -> ViewAgreement {
        let mut views = ViewAgreement::default();
        let start = Vector3::new(10.0, -20.0, 30.0);
        views.restart(see(start));
        let mut at = start;
        for probe in [
            Vector3::new(15.0, 0.0, 0.0),
            Vector3::new(0.0, 12.0, 0.0),
            Vector3::new(0.0, 0.0, 20.0),
        ] {
            at += probe;
            views.probed(see(at));
        }
        assert!(views.pending());
        views.learn(0.1);
        views
    }

    #[test]
    fn the_views_agree_on_one_point_moving_and_on_a_second_point_nearby() {
        for roll in [0.0, 20.0] {
            let see = cameras(roll);
            let views = learnt(&see);
            let at = Vector3::new(30.0, -5.0, 40.0);
            let (moved, other) = (
                at + Vector3::new(-25.0, 18.0, -30.0),
                Vector3::new(-40.0, 30.0, 0.0),
            );
            for offset in [see(moved) - see(at), see(other) - see(at)] {
                // The subspace turns with perspective: a tenth of the offset covers it here.
                let off = views
                    .off_subspace(&offset)
                    .expect("a subspace from three probes");
                assert!(
                    off.abs() < 0.05 * offset.norm(),
                    "roll {roll}: {off} of {offset}"
                );
                assert!(!views.disagree(&offset, None, 1.0, 0.1));
            }
        }
    }

    #[test]
    fn a_view_that_sees_something_else_disagrees() {
        let see = cameras(10.0);
        let views = learnt(&see);
        let (at, moved) = (
            Vector3::new(30.0, -5.0, 40.0),
            Vector3::new(0.0, 30.0, 10.0),
        );
        // The left view still reads the tip where it was (a distractor
        // standing there), the right follows the hand.
        let mut read = see(moved);
        read.fixed_rows_mut::<2>(0)
            .copy_from(&see(at).fixed_rows::<2>(0));
        let offset = read - see(at);
        assert!(
            views.disagree(&offset, None, 1.0, 0.1),
            "{:?}",
            views.off_subspace(&offset)
        );
        // A distractor 40 px beside the target in one view only.
        let target = see(Vector3::new(20.0, 10.0, 0.0)) + Vector4::new(0.0, 40.0, 0.0, 0.0);
        assert!(views.disagree(&(target - see(at)), None, 1.0, 0.1));
        // Within the noise it explains, a small offset agrees.
        let small = views.normal.expect("a subspace from three probes") * 2.0;
        assert!(views.disagree(&small, None, 1.0, 0.1));
        assert!(!views.disagree(&small, Some(&Vector4::repeat(0.5)), 1.0, 0.1));
    }

    #[test]
    fn no_subspace_from_probes_that_do_not_span_three_dimensions() {
        let see = cameras(0.0);
        let mut views = ViewAgreement::default();
        let start = Vector3::new(0.0, 0.0, 0.0);
        views.restart(see(start));
        views.probed(see(start + Vector3::new(20.0, 0.0, 0.0)));
        views.probed(see(start + Vector3::new(40.0, 0.0, 0.0)));
        views.learn(0.1);
        assert!(!views.pending());
        assert_eq!(views.off_subspace(&Vector4::repeat(1.0)), None);
        assert!(!views.disagree(&Vector4::repeat(100.0), None, 1.0, 0.1));
    }
}
