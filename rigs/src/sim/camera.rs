//! Pinhole cameras with optional radial distortion, placed only roughly.

use nalgebra::{Point2, Point3, Rotation3, Unit, Vector3};
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// Where the two cameras nominally stand, and how roughly they are placed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct CamerasConfig {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Pixel pitch of the sensor, micrometres (a 1/2-inch sensor at 768 x 576: ~8.3).
    pub pixel_um: f64,
    /// Left lens focal length, mm.
    pub left_focal_mm: f64,
    /// Right (zoom) lens focal length, mm.
    pub right_focal_mm: f64,
    /// Distance from each camera to the point it aims at, mm.
    pub distance_mm: f64,
    /// How far each camera looks down, degrees.
    pub elevation_deg: f64,
    /// Each camera stands this far either side of the robot's front axis, degrees
    /// (left at +azimuth, right at -azimuth, seen from above around the aim point).
    pub azimuth_deg: f64,
    /// Each camera turns about its optical axis by this, degrees (the image
    /// content turns clockwise for positive values; 0 = level horizon).
    pub roll_deg: f64,
    /// Height above the table of the point the cameras aim at, mm.
    pub aim_height_mm: f64,
    /// Uniform jitter of each camera position, per axis, mm.
    pub jitter_position_mm: f64,
    /// Uniform jitter of each camera's orientation, per axis, degrees.
    pub jitter_angle_deg: f64,
    /// Relative jitter of each focal length.
    pub jitter_focal: f64,
    /// Radial distortion coefficient k1 (normalised coordinates), both cameras.
    pub radial_k1: f64,
    /// Setup only: when a roughly placed camera does not show the whole
    /// workspace, it is turned to the workspace's centre and backed off along
    /// its view ray, but never farther than this from that centre, mm (the
    /// far end of a 2 m bench); beyond it the set-up fails and says what to
    /// move.
    pub max_distance_mm: f64,
}

impl Default for CamerasConfig {
    fn default() -> Self {
        Self {
            width: 768,
            height: 576,
            pixel_um: 8.3,
            left_focal_mm: 16.0,
            right_focal_mm: 13.0,
            distance_mm: 1200.0,
            elevation_deg: 30.0,
            azimuth_deg: 40.0,
            roll_deg: 0.0,
            aim_height_mm: 155.0,
            jitter_position_mm: 30.0,
            jitter_angle_deg: 1.5,
            jitter_focal: 0.02,
            radial_k1: 0.0,
            max_distance_mm: 2000.0,
        }
    }
}

/// One pinhole camera: pose, intrinsics in pixels, radial distortion.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Principal point, pixels (pixel (i, j) has its centre at (i + 0.5, j + 0.5)).
    pub principal: Point2<f64>,
    /// Radial distortion k1 on normalised coordinates.
    pub k1: f64,
    /// Camera centre in the world, mm.
    pub centre: Point3<f64>,
    /// World-to-camera rotation (camera x right, y down, z forward).
    pub rotation: Rotation3<f64>,
}

impl Camera {
    /// A camera at `centre` looking at `aim` with the world's z up.
    pub fn looking_at(
        centre: Point3<f64>,
        aim: Point3<f64>,
        focal_px: f64,
        width: u32,
        height: u32,
    ) -> Self {
        let forward = (aim - centre).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        let rotation = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_rows(&[
            right.transpose(),
            down.transpose(),
            forward.transpose(),
        ]));
        Self {
            width,
            height,
            focal_px,
            principal: Point2::new(f64::from(width) / 2.0, f64::from(height) / 2.0),
            k1: 0.0,
            centre,
            rotation,
        }
    }

    /// The point in camera coordinates.
    pub fn to_camera(&self, p: &Point3<f64>) -> Vector3<f64> {
        self.rotation * (p - self.centre)
    }

    /// Ideal (undistorted) pixel coordinates of a world point, `None` behind the camera.
    pub fn project_ideal(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        let c = self.to_camera(p);
        (c.z > 1.0).then(|| {
            Point2::new(
                self.principal.x + self.focal_px * c.x / c.z,
                self.principal.y + self.focal_px * c.y / c.z,
            )
        })
    }

    /// Pixel coordinates of a world point, with distortion.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        self.project_ideal(p).map(|q| self.distort(&q))
    }

    /// Ideal pixel coordinates -> distorted pixel coordinates.
    pub fn distort(&self, q: &Point2<f64>) -> Point2<f64> {
        if self.k1 == 0.0 {
            return *q;
        }
        let n = (q - self.principal) / self.focal_px;
        let s = 1.0 + self.k1 * n.norm_squared();
        self.principal + n * (s * self.focal_px)
    }

    /// Distorted pixel coordinates -> ideal pixel coordinates (fixed-point iteration;
    /// converges in a few steps for the mild distortion of real lenses).
    pub fn undistort(&self, d: &Point2<f64>) -> Point2<f64> {
        if self.k1 == 0.0 {
            return *d;
        }
        let nd = (d - self.principal) / self.focal_px;
        let mut n = nd;
        for _ in 0..8 {
            n = nd / (1.0 + self.k1 * n.norm_squared());
        }
        self.principal + n * self.focal_px
    }

    /// Whether a pixel position lies inside the image with `margin` pixels to spare.
    pub fn sees(&self, q: &Point2<f64>, margin: f64) -> bool {
        q.x >= margin
            && q.y >= margin
            && q.x <= f64::from(self.width) - margin
            && q.y <= f64::from(self.height) - margin
    }

    /// The camera's optical axis (its z) in the world frame.
    pub fn forward(&self) -> Vector3<f64> {
        self.rotation.inverse() * Vector3::z()
    }

    /// How far the camera must move back along its optical axis for every
    /// point of `points` to project (ideally, without distortion) inside the
    /// image with `margin` pixels to spare, mm (0 when they already do).
    ///
    /// In camera coordinates a point (x, y, z) seen from `t` mm further back
    /// is at (x, y, z + t), so it projects inside while
    /// `f |x| / (z + t) <= room`, i.e. `t >= f |x| / room - z`: the largest
    /// of these over the points and both axes, in closed form. `None` if
    /// the image has no room left inside the margin.
    pub fn back_off_to_see(&self, points: &[Point3<f64>], margin: f64) -> Option<f64> {
        let room = self.room(margin)?;
        let mut t: f64 = 0.0;
        for p in points {
            let c = self.to_camera(p);
            for (offset, [low, high]) in [(c.x, [room[0], room[1]]), (c.y, [room[2], room[3]])] {
                let room = if offset < 0.0 { low } else { high };
                t = t.max(self.focal_px * offset.abs() / room - c.z);
            }
        }
        Some(t)
    }

    /// The longest focal length, pixels, at which every point of `points`
    /// projects (ideally) inside the image with `margin` pixels to spare from
    /// where the camera stands; `None` if a point is behind the camera or the
    /// image has no room inside the margin.
    pub fn longest_focal_to_see(&self, points: &[Point3<f64>], margin: f64) -> Option<f64> {
        let room = self.room(margin)?;
        let mut f = f64::INFINITY;
        for p in points {
            let c = self.to_camera(p);
            if c.z <= 1.0 {
                return None;
            }
            for (offset, [low, high]) in [(c.x, [room[0], room[1]]), (c.y, [room[2], room[3]])] {
                let room = if offset < 0.0 { low } else { high };
                if offset != 0.0 {
                    f = f.min(room * c.z / offset.abs());
                }
            }
        }
        Some(f)
    }

    /// Pixels from the principal point to each border less `margin`: left,
    /// right, top, bottom; `None` if any is not positive.
    fn room(&self, margin: f64) -> Option<[f64; 4]> {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        let room = [
            self.principal.x - margin,
            w - self.principal.x - margin,
            self.principal.y - margin,
            h - self.principal.y - margin,
        ];
        room.iter().all(|&r| r > 0.0).then_some(room)
    }

    /// The camera moved back along its optical axis by `t` mm.
    pub fn backed_off(&self, t: f64) -> Self {
        Self {
            centre: self.centre - self.forward() * t,
            ..self.clone()
        }
    }

    /// The camera turned, where it stands, to look at `aim`, keeping how it
    /// is turned (rolled and roughly aimed) relative to a camera that looks
    /// straight at `was_aimed_at` from there: a person re-aiming a camera
    /// turns it toward the new point by about as roughly as before.
    pub fn reaimed(&self, was_aimed_at: Point3<f64>, aim: Point3<f64>) -> Self {
        let look = |at: Point3<f64>| {
            Self::looking_at(self.centre, at, self.focal_px, self.width, self.height).rotation
        };
        let rough = self.rotation * look(was_aimed_at).inverse();
        Self {
            rotation: rough * look(aim),
            ..self.clone()
        }
    }

    /// Move the camera by `offset` and turn it by small angles (radians) about its own axes.
    pub fn perturbed(&self, offset: Vector3<f64>, angles: Vector3<f64>) -> Self {
        let turn = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::x()), angles.x)
            * Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::y()), angles.y)
            * Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::z()), angles.z);
        Self {
            centre: self.centre + offset,
            rotation: turn * self.rotation,
            ..self.clone()
        }
    }
}

/// The nominal camera pair around `aim` (left first), before jitter.
pub fn nominal_pair(config: &CamerasConfig, aim: Point3<f64>) -> [Camera; 2] {
    let place = |azimuth_deg: f64, focal_mm: f64| {
        let (az, el) = (azimuth_deg.to_radians(), config.elevation_deg.to_radians());
        let dir = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let focal_px = focal_mm * 1000.0 / config.pixel_um;
        let mut cam = Camera::looking_at(
            aim + dir * config.distance_mm,
            aim,
            focal_px,
            config.width,
            config.height,
        );
        cam.k1 = config.radial_k1;
        // Only a real roll touches the pose, so unrolled cameras stay bit-identical.
        if config.roll_deg != 0.0 {
            let roll = Vector3::new(0.0, 0.0, config.roll_deg.to_radians());
            cam = cam.perturbed(Vector3::zeros(), roll);
        }
        cam
    };
    [
        place(config.azimuth_deg, config.left_focal_mm),
        place(-config.azimuth_deg, config.right_focal_mm),
    ]
}

/// The nominal pair with one trial's random placement errors.
pub fn jittered_pair<R: Rng>(config: &CamerasConfig, aim: Point3<f64>, rng: &mut R) -> [Camera; 2] {
    nominal_pair(config, aim).map(|cam| jitter(&cam, config, rng))
}

/// One camera moved and turned by a uniform random amount within the config's bounds.
pub fn jitter<R: Rng>(cam: &Camera, config: &CamerasConfig, rng: &mut R) -> Camera {
    let mut sym = |a: f64| {
        if a > 0.0 {
            rng.random_range(-a..=a)
        } else {
            0.0
        }
    };
    let offset = Vector3::new(
        sym(config.jitter_position_mm),
        sym(config.jitter_position_mm),
        sym(config.jitter_position_mm),
    );
    let a = config.jitter_angle_deg.to_radians();
    let angles = Vector3::new(sym(a), sym(a), sym(a));
    let focal = 1.0 + sym(config.jitter_focal);
    let mut out = cam.perturbed(offset, angles);
    out.focal_px *= focal;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aim_point_projects_to_the_centre_and_up_is_up() {
        let config = CamerasConfig::default();
        let aim = Point3::new(380.0, 0.0, 140.0);
        for cam in nominal_pair(&config, aim) {
            let c = cam.project(&aim).expect("in front");
            assert!((c - cam.principal).norm() < 1e-9);
            let above = cam
                .project(&(aim + Vector3::new(0.0, 0.0, 50.0)))
                .expect("in front");
            assert!(
                above.y < c.y,
                "a point above must appear higher (smaller row)"
            );
        }
    }

    #[test]
    fn roll_turns_the_image_about_its_centre() {
        let aim = Point3::new(380.0, 0.0, 140.0);
        let level = nominal_pair(&CamerasConfig::default(), aim);
        let rolled = nominal_pair(
            &CamerasConfig {
                roll_deg: 90.0,
                ..CamerasConfig::default()
            },
            aim,
        );
        let above = aim + Vector3::new(0.0, 0.0, 50.0);
        for (l, r) in level.iter().zip(&rolled) {
            let (a, b) = (
                l.project(&above).expect("in front"),
                r.project(&above).expect("in front"),
            );
            let (da, db) = (a - l.principal, b - r.principal);
            // Clockwise by 90 degrees (y down): up in the level image is right here.
            assert!(
                (db.x + da.y).abs() < 1e-6 && (db.y - da.x).abs() < 1e-6,
                "{da} {db}"
            );
            let centre = r.project(&aim).expect("in front") - r.principal;
            assert!(
                centre.norm() < 1e-9,
                "the aim stays at the centre: {centre}"
            );
        }
    }

    #[test]
    fn distortion_round_trips() {
        let mut cam =
            nominal_pair(&CamerasConfig::default(), Point3::new(380.0, 0.0, 140.0))[0].clone();
        cam.k1 = -0.2;
        let q = Point2::new(700.0, 40.0);
        let back = cam.undistort(&cam.distort(&q));
        assert!((back - q).norm() < 1e-6, "{back} vs {q}");
    }
}
