//! Scene distributions (TOML `[rig.vary]`): each trial's set-up drawn
//! uniformly from ranges, so a user can say "my cameras are somewhere in
//! here" and get a success rate for that.

use super::SimConfig;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use uvs_params::{ParamError, ParamGuard};

/// A closed range `[low, high]` a value is drawn uniformly from.
pub type Range = [f64; 2];

/// Ranges each trial's set-up is drawn from; a key left out keeps the fixed
/// value of its own table (`rig.cameras`, `rig.scene`, `rig.render`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct VaryConfig {
    /// `rig.cameras.azimuth_deg`, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub azimuth_deg: Option<Range>,
    /// `rig.cameras.elevation_deg`, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub elevation_deg: Option<Range>,
    /// `rig.cameras.distance_mm`, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distance_mm: Option<Range>,
    /// `rig.cameras.roll_deg`, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub roll_deg: Option<Range>,
    /// `rig.cameras.left_focal_mm`, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub left_focal_mm: Option<Range>,
    /// `rig.cameras.right_focal_mm`, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub right_focal_mm: Option<Range>,
    /// `rig.cameras.aim_height_mm`, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub aim_height_mm: Option<Range>,
    /// `rig.scene.start_height_mm`, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_height_mm: Option<Range>,
    /// `rig.scene.region_size_mm`, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub region_size_mm: Option<Range>,
    /// `rig.render.blur_sigma_px`, pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blur_sigma_px: Option<Range>,
    /// `rig.render.noise_sigma`, grey levels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_sigma: Option<Range>,
    /// `rig.scene.background`, grey level (with `white`: the contrast).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub background: Option<Range>,
    /// `rig.scene.white`, grey level.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub white: Option<Range>,
}

/// The values a key may take, fixed or drawn.
#[derive(Clone, Copy)]
pub(super) enum Limit {
    /// Any finite number.
    Finite,
    /// Finite and > 0.
    Positive,
    /// Finite and >= 0.
    NonNegative,
    /// In the open interval (0, 90).
    Open90,
    /// In [-180, 180].
    Turn,
    /// A grey level in [0, 255].
    Grey,
}

impl Limit {
    /// `None` if `v` is allowed, else why not.
    pub(super) fn check(self, v: f64) -> Option<String> {
        let ok = v.is_finite()
            && match self {
                Self::Finite => true,
                Self::Positive => v > 0.0,
                Self::NonNegative => v >= 0.0,
                Self::Open90 => v > 0.0 && v < 90.0,
                Self::Turn => (-180.0..=180.0).contains(&v),
                Self::Grey => (0.0..=255.0).contains(&v),
            };
        let what = match self {
            Self::Finite => "a finite number",
            Self::Positive => "a positive number",
            Self::NonNegative => "zero or positive",
            Self::Open90 => "in (0, 90)",
            Self::Turn => "in [-180, 180]",
            Self::Grey => "a grey level in [0, 255]",
        };
        (!ok).then(|| format!("must be {what}, got {v}"))
    }
}

/// A varied value's slot in the config.
type Slot = fn(&mut SimConfig) -> &mut f64;

impl VaryConfig {
    /// Every key in draw order (fixed, so a seed gives the same draws in
    /// every version that adds none): name, range, limit, the value it sets.
    fn keys(&self) -> [(&'static str, Option<Range>, Limit, Slot); 13] {
        // Each varied key has the name of the fixed value it sets in `$table`.
        macro_rules! key {
            ($table:ident . $name:ident, $limit:ident) => {
                (stringify!($name), self.$name, Limit::$limit, |c| {
                    &mut c.$table.$name
                })
            };
        }
        [
            key!(cameras.azimuth_deg, Open90),
            key!(cameras.elevation_deg, Open90),
            key!(cameras.distance_mm, Positive),
            key!(cameras.roll_deg, Turn),
            key!(cameras.left_focal_mm, Positive),
            key!(cameras.right_focal_mm, Positive),
            key!(cameras.aim_height_mm, Finite),
            key!(scene.start_height_mm, Finite),
            key!(scene.region_size_mm, NonNegative),
            key!(render.blur_sigma_px, NonNegative),
            key!(render.noise_sigma, NonNegative),
            key!(scene.background, Grey),
            key!(scene.white, Grey),
        ]
    }

    /// Draw each given key uniformly from its range into `config`, one
    /// draw per key in a fixed order; returns the drawn values by name.
    pub fn apply<R: Rng>(&self, config: &mut SimConfig, rng: &mut R) -> BTreeMap<String, f64> {
        let mut drawn = BTreeMap::new();
        for (name, range, _, slot) in self.keys() {
            let Some([low, high]) = range else { continue };
            let v = low + (high - low) * rng.random::<f64>();
            *slot(config) = v;
            drawn.insert(name.to_string(), v);
        }
        drawn
    }
}

impl ParamGuard for VaryConfig {
    type Context = ();

    /// Check every range: finite, `low <= high`, both ends inside the limits
    /// the fixed value has; errors name the key (`elevation_deg`, under
    /// `rig.vary` in a config).
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        for (name, range, limit, _) in self.keys() {
            let Some([low, high]) = range else { continue };
            for (end, v) in [("low", low), ("high", high)] {
                if let Some(why) = limit.check(v) {
                    return Err(ParamError::new(name, format!("{end} end {why}")));
                }
            }
            if low > high {
                return Err(ParamError::new(
                    name,
                    format!("low {low} is above high {high}"),
                ));
            }
        }
        Ok(())
    }
}

impl SimConfig {
    /// This config with `[rig.vary]`'s draws applied and the table removed,
    /// and the drawn values by key; without the table, the config as it is
    /// and no draw from `rng` at all.
    pub fn draw_varied<R: Rng>(&self, rng: &mut R) -> (SimConfig, BTreeMap<String, f64>) {
        let mut config = self.clone();
        let drawn = match config.vary.take() {
            Some(vary) => vary.apply(&mut config, rng),
            None => BTreeMap::new(),
        };
        (config, drawn)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn wide() -> VaryConfig {
        VaryConfig {
            elevation_deg: Some([20.0, 50.0]),
            roll_deg: Some([-10.0, 10.0]),
            noise_sigma: Some([0.0, 6.0]),
            white: Some([150.0, 230.0]),
            ..VaryConfig::default()
        }
    }

    #[test]
    fn a_bad_range_names_its_key() {
        for (vary, key) in [
            (
                VaryConfig {
                    elevation_deg: Some([50.0, 20.0]),
                    ..VaryConfig::default()
                },
                "rig.vary.elevation_deg",
            ),
            (
                VaryConfig {
                    elevation_deg: Some([10.0, 95.0]),
                    ..VaryConfig::default()
                },
                "rig.vary.elevation_deg",
            ),
            (
                VaryConfig {
                    noise_sigma: Some([-1.0, 2.0]),
                    ..VaryConfig::default()
                },
                "rig.vary.noise_sigma",
            ),
            (
                VaryConfig {
                    distance_mm: Some([f64::NAN, 900.0]),
                    ..VaryConfig::default()
                },
                "rig.vary.distance_mm",
            ),
        ] {
            let e = vary.check_ref(()).expect_err("bad range");
            assert_eq!(format!("rig.vary.{}", e.key()), key);
        }
        wide().check_ref(()).expect("good ranges");
    }

    #[test]
    fn draws_are_inside_their_ranges_and_fixed_by_the_seed() {
        let config = SimConfig {
            vary: Some(wide()),
            ..SimConfig::default()
        };
        let draw = |seed| config.draw_varied(&mut ChaCha8Rng::seed_from_u64(seed));
        let (a, drawn) = draw(7);
        assert_eq!(draw(7), (a.clone(), drawn.clone()));
        assert_ne!(draw(8).1, drawn);
        assert_eq!(a.vary, None);
        assert_eq!(drawn.len(), 4);
        assert!((20.0..=50.0).contains(&a.cameras.elevation_deg));
        assert_eq!(drawn["elevation_deg"], a.cameras.elevation_deg);
        assert_eq!(drawn["white"], a.scene.white);
        assert_eq!(
            a.cameras.distance_mm,
            SimConfig::default().cameras.distance_mm
        );
    }

    #[test]
    fn without_the_table_nothing_is_drawn() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (config, drawn) = SimConfig::default().draw_varied(&mut rng);
        assert!(drawn.is_empty());
        assert_eq!(config, SimConfig::default());
        let mut fresh = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(rng.random::<u64>(), fresh.random::<u64>(), "rng untouched");
    }
}
