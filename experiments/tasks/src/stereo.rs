//! The paper's feature map: a point seen in both images becomes
//! p = (x_L, x_R, y_L), the left and right image x and the left image's y,
//! y pointing up as in the paper (y_L = height - v_L). It is the tasks'
//! choice of features, so it lives here: the rigs report pixels, the
//! recorder maps the simulator's true image Jacobian through the same map.

use nalgebra::{DMatrix, Point2, Vector3};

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
}
