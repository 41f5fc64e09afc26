//! The scene of the paper's Fig. 2: a table, a white triangle standing on it tip
//! up, and a white triangle hanging from the hand tip down. Triangles are thin
//! plates; collisions between them, or with the table, end a trial.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Shapes and placement of the scene's objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Centre of the work region (x forward, y left of the shoulder axis), mm.
    pub region_centre_mm: [f64; 2],
    /// Side of the square the target is placed in, mm.
    pub region_size_mm: f64,
    /// Target triangle: base width, mm.
    pub target_base_mm: f64,
    /// Target triangle: height (base to tip), mm.
    pub target_height_mm: f64,
    /// Hand triangle: base width, mm.
    pub hand_base_mm: f64,
    /// Hand triangle: height (tip to base), mm.
    pub hand_height_mm: f64,
    /// Plate thickness of both triangles, mm.
    pub plate_mm: f64,
    /// Each triangle's face is turned toward the cameras' bisector, plus a
    /// uniform random turn of up to this much, degrees.
    pub face_jitter_deg: f64,
    /// Hand point starts this far above the target tip, mm.
    pub start_height_mm: f64,
    /// Hand point starts over the region centre, plus up to this much either way per axis, mm.
    pub start_jitter_mm: f64,
    /// Grey level of the background (table, everything dark).
    pub background: f64,
    /// Grey level of the white triangles.
    pub white: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            region_centre_mm: [380.0, 0.0],
            region_size_mm: 100.0,
            target_base_mm: 50.0,
            target_height_mm: 50.0,
            hand_base_mm: 40.0,
            hand_height_mm: 40.0,
            plate_mm: 3.0,
            face_jitter_deg: 10.0,
            start_height_mm: 200.0,
            start_jitter_mm: 20.0,
            background: 25.0,
            white: 230.0,
        }
    }
}

/// A flat triangle in 3-D, with its grey level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plate {
    /// The corners, mm; the first is the tip.
    pub corners: [Point3<f64>; 3],
    /// Plate thickness, mm.
    pub thickness_mm: f64,
    /// Grey level it renders with.
    pub grey: f64,
}

impl Plate {
    /// A vertical triangle with its tip at `tip`, its base `height` above
    /// (positive) or below (negative) the tip, and its face normal at `facing`
    /// radians from +x in the horizontal plane.
    pub fn vertical(
        tip: Point3<f64>,
        base: f64,
        height: f64,
        facing: f64,
        thickness_mm: f64,
        grey: f64,
    ) -> Self {
        let across = Vector3::new(-facing.sin(), facing.cos(), 0.0) * (base / 2.0);
        let base_centre = tip + Vector3::new(0.0, 0.0, height);
        Self {
            corners: [tip, base_centre - across, base_centre + across],
            thickness_mm,
            grey,
        }
    }

    /// The tip (first corner).
    pub fn tip(&self) -> Point3<f64> {
        self.corners[0]
    }

    fn normal(&self) -> Vector3<f64> {
        let [a, b, c] = self.corners;
        (b - a).cross(&(c - a)).normalize()
    }

    /// How deep `p` lies inside this plate's solid (the triangle thickened by its
    /// plate): positive inside, by the smallest distance to a face; `None` outside.
    pub fn penetration(&self, p: &Point3<f64>) -> Option<f64> {
        let n = self.normal();
        let [a, b, c] = self.corners;
        let off_plane = (p - a).dot(&n).abs();
        let half = self.thickness_mm / 2.0;
        if off_plane >= half {
            return None;
        }
        let mut depth = half - off_plane;
        // Distance to each edge inside the plane (positive inside the triangle).
        for (s, e, o) in [(a, b, c), (b, c, a), (c, a, b)] {
            let edge = e - s;
            let inward = n.cross(&edge).normalize();
            let inward = if inward.dot(&(o - s)) < 0.0 {
                -inward
            } else {
                inward
            };
            let d = (p - s).dot(&inward);
            if d <= 0.0 {
                return None;
            }
            depth = depth.min(d);
        }
        Some(depth)
    }

    /// Points along the edges, for collision tests.
    pub fn edge_samples(&self, per_edge: usize) -> impl Iterator<Item = Point3<f64>> + '_ {
        let [a, b, c] = self.corners;
        [(a, b), (b, c), (c, a)]
            .into_iter()
            .flat_map(move |(s, e)| {
                (0..per_edge).map(move |i| s + (e - s) * (i as f64 / per_edge as f64))
            })
    }
}

/// Deepest penetration of one plate's edges into the other, either way round.
pub fn plate_contact(a: &Plate, b: &Plate) -> Option<f64> {
    let depth = |x: &Plate, y: &Plate| {
        x.edge_samples(64)
            .filter_map(|p| y.penetration(&p))
            .fold(None, |m: Option<f64>, d| Some(m.map_or(d, |m| m.max(d))))
    };
    match (depth(a, b), depth(b, a)) {
        (Some(x), Some(y)) => Some(x.max(y)),
        (x, y) => x.or(y),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tips_touching_is_not_a_collision_but_crossing_is() {
        let target = Plate::vertical(Point3::new(0.0, 0.0, 50.0), 50.0, -50.0, 0.0, 3.0, 230.0);
        let touching = Plate::vertical(Point3::new(0.0, 0.0, 50.5), 40.0, 40.0, 0.3, 3.0, 230.0);
        assert_eq!(plate_contact(&target, &touching), None);
        let crossing = Plate::vertical(Point3::new(0.0, 0.0, 40.0), 40.0, 40.0, 0.3, 3.0, 230.0);
        let depth =
            plate_contact(&target, &crossing).expect("the hand dipped 10 mm into the target");
        assert!(depth > 0.5);
        let beside = Plate::vertical(Point3::new(0.0, 60.0, 40.0), 40.0, 40.0, 0.0, 3.0, 230.0);
        assert_eq!(plate_contact(&target, &beside), None);
    }
}
