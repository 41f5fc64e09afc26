//! What lies behind the objects (issue 19, clutter): a plain grey (today's
//! images), a procedural texture or a user's photo, and distractor shapes
//! lying flat on the table around the work region, so the vision can be
//! tested in clutter, closed loop.
//!
//! Each trial's [`Backdrop`] holds the distractors (in the world, so both
//! cameras see the same objects) and, per camera, a static [`Layer`] (the
//! texture or photo with the distractors drawn over it, exact area coverage
//! at their edges), rebuilt when the camera moves (knocked mid-trial). The
//! renderer composites the plates or solids over it ([`Under::Layer`]). A
//! plain background without distractors has no backdrop: the renderer's
//! flat fast path, bit for bit today's images.

use super::camera::Camera;
use super::render::{Face, Layer, RenderConfig, Under, paint_polygon};
use super::scene::SceneConfig;
use image::imageops::FilterType;
use nalgebra::{Point2, Point3, Vector2, Vector3};
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};
use std::path::{Path, PathBuf};
use uvs_params::{ParamError, ParamGuard};

/// What fills the image behind the objects and the distractors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "kebab-case")]
pub enum BackgroundKind {
    /// `scene.background` everywhere (with no distractors: exactly the
    /// images before backgrounds existed).
    #[default]
    Plain,
    /// Smooth multi-octave value noise around `scene.background`.
    Texture,
    /// A user's picture (`photo`), in grey.
    Photo,
}

/// The background behind the objects and the distractors on the table
/// (TOML `[rig.render.background]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct BackgroundConfig {
    /// "plain" (`scene.background`), "texture" (value noise) or "photo" (`photo`).
    pub kind: BackgroundKind,
    /// Texture: the layer spans `scene.background` plus or minus this at the
    /// trial's start, grey levels.
    pub texture_contrast: f64,
    /// Texture: the size of its coarsest features (the noise lattice's
    /// spacing), pixels; three finer octaves at half, a quarter and an eighth.
    pub texture_scale_px: f64,
    /// Photo: the picture (PNG; relative to the working directory), read once
    /// per trial's rig, in grey, scaled to cover the image 1.25 times over;
    /// each camera sees its own crop, drawn from the trial's seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub photo: Option<PathBuf>,
    /// Distractor shapes (discs, bars, squares, pentagons, hexagons: never
    /// triangles) lying flat on the table around the work region, drawn per
    /// trial; whatever `kind` is.
    pub distractors: usize,
    /// Distractor size (a disc's diameter, a bar's length, the other shapes'
    /// circumscribed diameter), drawn uniformly in [lo, hi], mm.
    pub distractor_size_mm: [f64; 2],
    /// Distractor grey level, drawn uniformly in [lo, hi].
    pub distractor_grey: [f64; 2],
    /// Distractors lie at most this far beyond the kept-clear square (the
    /// target region, `scene.region_size_mm` around `scene.region_centre_mm`,
    /// grown by the target triangle's size), mm; where both cameras see them.
    pub distractor_spread_mm: f64,
    /// One long band across the view, `distractor_size_mm[0]` wide, of grey
    /// `distractor_grey[1]`, on the table outside the kept-clear square.
    pub bright_edge: bool,
}

impl Default for BackgroundConfig {
    fn default() -> Self {
        Self {
            kind: BackgroundKind::Plain,
            texture_contrast: 30.0,
            texture_scale_px: 24.0,
            photo: None,
            distractors: 0,
            distractor_size_mm: [20.0, 70.0],
            distractor_grey: [90.0, 230.0],
            distractor_spread_mm: 150.0,
            bright_edge: false,
        }
    }
}

/// The most distractors a trial may have.
const MAX_DISTRACTORS: usize = 100;

/// Draws of one distractor's place before it is left out (the view has no
/// room for it outside the kept-clear square).
const PLACE_ATTEMPTS: usize = 100;

/// How much larger than the image the photo is scaled (room for each
/// camera's crop and for a knocked camera's shift).
const PHOTO_ZOOM: f64 = 1.25;

impl BackgroundConfig {
    /// Whether images differ from the plain flat background.
    pub fn is_plain(&self) -> bool {
        self.kind == BackgroundKind::Plain && self.distractors == 0 && !self.bright_edge
    }
}

impl ParamGuard for BackgroundConfig {
    type Context = ();

    /// Check the values; a photo must exist and be readable (its header is
    /// read here, the picture when the rig is built).
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        let bad = |key: &str, why: String| Err(ParamError::new(key, why));
        if !(self.texture_contrast.is_finite() && self.texture_contrast >= 0.0) {
            return bad(
                "texture_contrast",
                format!("must be zero or positive, got {}", self.texture_contrast),
            );
        }
        if !(self.texture_scale_px.is_finite() && self.texture_scale_px >= 1.0) {
            return bad(
                "texture_scale_px",
                format!("must be at least 1 pixel, got {}", self.texture_scale_px),
            );
        }
        match (&self.photo, self.kind) {
            (None, BackgroundKind::Photo) => {
                return bad(
                    "photo",
                    "kind = \"photo\" needs a picture: photo = \"path.png\"".into(),
                );
            }
            (Some(path), BackgroundKind::Photo) => {
                if let Err(e) = photo_size(path) {
                    return bad("photo", e.to_string());
                }
            }
            _ => {}
        }
        if self.distractors > MAX_DISTRACTORS {
            return bad(
                "distractors",
                format!("at most {MAX_DISTRACTORS}, got {}", self.distractors),
            );
        }
        let [lo, hi] = self.distractor_size_mm;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return bad(
                "distractor_size_mm",
                format!("must be [lo, hi] with 0 < lo <= hi, got [{lo}, {hi}]"),
            );
        }
        let [lo, hi] = self.distractor_grey;
        if !(lo.is_finite() && hi.is_finite() && (0.0..=255.0).contains(&lo) && lo <= hi)
            || hi > 255.0
        {
            return bad(
                "distractor_grey",
                format!("must be [lo, hi] with 0 <= lo <= hi <= 255, got [{lo}, {hi}]"),
            );
        }
        if !(self.distractor_spread_mm.is_finite() && self.distractor_spread_mm > 0.0) {
            return bad(
                "distractor_spread_mm",
                format!("must be positive, got {}", self.distractor_spread_mm),
            );
        }
        Ok(())
    }
}

/// Why a trial's background could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackgroundError {
    /// The photo could not be opened or decoded.
    #[error("cannot read the background photo {path}: {why}")]
    Photo {
        /// The path, as configured.
        path: PathBuf,
        /// What went wrong.
        why: String,
    },
}

impl BackgroundError {
    fn photo(path: &Path, why: impl ToString) -> Self {
        Self::Photo {
            path: path.to_path_buf(),
            why: why.to_string(),
        }
    }
}

/// The photo's size, from its header.
fn photo_size(path: &Path) -> Result<(u32, u32), BackgroundError> {
    image::ImageReader::open(path)
        .and_then(image::ImageReader::with_guessed_format)
        .map_err(|e| BackgroundError::photo(path, e))?
        .into_dimensions()
        .map_err(|e| BackgroundError::photo(path, e))
}

/// A photo in grey, scaled to cover the image [`PHOTO_ZOOM`] times over.
#[derive(Debug, Clone, PartialEq)]
struct Photo {
    width: usize,
    height: usize,
    pixels: Vec<f32>,
}

impl Photo {
    /// Read `path` and scale it to cover `width` x `height` [`PHOTO_ZOOM`] times.
    fn read(path: &Path, width: u32, height: u32) -> Result<Self, BackgroundError> {
        let grey = image::ImageReader::open(path)
            .and_then(image::ImageReader::with_guessed_format)
            .map_err(|e| BackgroundError::photo(path, e))?
            .decode()
            .map_err(|e| BackgroundError::photo(path, e))?
            .into_luma8();
        let (pw, ph) = (f64::from(grey.width()), f64::from(grey.height()));
        let scale = (f64::from(width) / pw).max(f64::from(height) / ph) * PHOTO_ZOOM;
        let (w, h) = ((pw * scale).ceil() as u32, (ph * scale).ceil() as u32);
        let scaled = image::imageops::resize(&grey, w, h, FilterType::Triangle);
        Ok(Self {
            width: w as usize,
            height: h as usize,
            pixels: scaled.as_raw().iter().map(|&v| f32::from(v)).collect(),
        })
    }

    /// Bilinear sample at (u, v), photo pixels (centres at half pixels),
    /// clamped at its edges.
    fn sample(&self, u: f64, v: f64) -> f32 {
        let (u, v) = (u - 0.5, v - 0.5);
        let (x, y) = (u.floor(), v.floor());
        let (fx, fy) = ((u - x) as f32, (v - y) as f32);
        let at = |x: f64, y: f64| {
            let x = x.clamp(0.0, (self.width - 1) as f64) as usize;
            let y = y.clamp(0.0, (self.height - 1) as f64) as usize;
            self.pixels[y * self.width + x]
        };
        let top = at(x, y) * (1.0 - fx) + at(x + 1.0, y) * fx;
        let bottom = at(x, y + 1.0) * (1.0 - fx) + at(x + 1.0, y + 1.0) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

/// One camera's part of a [`Backdrop`].
#[derive(Debug, Clone)]
struct View {
    /// The texture's seed.
    seed: u64,
    /// The photo crop's top-left corner, photo pixels.
    crop: Vector2<f64>,
    /// Where the anchor appeared at the trial's start.
    anchor_px: Option<Point2<f64>>,
    /// The texture's raw range at the start (mapped to the contrast).
    range: (f32, f32),
    /// The pose the layer was made for, and the layer.
    camera: Camera,
    layer: Layer,
}

/// A trial's background: the distractors on the table and each camera's
/// layer, kept until the camera moves.
#[derive(Debug, Clone)]
pub struct Backdrop {
    config: BackgroundConfig,
    /// `scene.background`.
    grey: f64,
    blur_sigma_px: f64,
    /// The work region's centre on the table: a knocked camera's texture or
    /// photo shifts by this point's image motion.
    anchor: Point3<f64>,
    distractors: Vec<Face>,
    photo: Option<Photo>,
    views: [View; 2],
}

/// A uniform draw in [lo, hi] (lo when the range is empty).
fn between<R: Rng>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    }
}

impl Backdrop {
    /// The backdrop of a trial whose scene is `scene`, seen by `cameras`,
    /// with the table kept clear around `keep_clear` too (circles: centre
    /// x, y and radius, mm; a stacking scene's blocks); `None` for a plain
    /// background without distractors. Draws, in order, from `rng`: each
    /// camera's texture seed and photo crop, the bright band, then each
    /// distractor (shape, size, turn, grey, place, redrawn where it would
    /// lie in the kept-clear square or out of either camera's view).
    pub fn new<R: Rng>(
        render: &RenderConfig,
        scene: &SceneConfig,
        cameras: &[Camera; 2],
        keep_clear: &[([f64; 2], f64)],
        rng: &mut R,
    ) -> Result<Option<Self>, BackgroundError> {
        let config = render.background.clone();
        if config.is_plain() {
            return Ok(None);
        }
        let photo = match (&config.photo, config.kind) {
            (Some(path), BackgroundKind::Photo) => {
                Some(Photo::read(path, cameras[0].width, cameras[0].height)?)
            }
            _ => None,
        };
        let [cx, cy] = scene.region_centre_mm;
        let anchor = Point3::new(cx, cy, 0.0);
        let seeds: [(u64, Vector2<f64>); 2] = std::array::from_fn(|i| {
            let seed = rng.random::<u64>();
            let crop = photo.as_ref().map_or(Vector2::zeros(), |p| {
                let room_x = (p.width as f64 - f64::from(cameras[i].width)).max(0.0);
                let room_y = (p.height as f64 - f64::from(cameras[i].height)).max(0.0);
                Vector2::new(between(rng, 0.0, room_x), between(rng, 0.0, room_y))
            });
            (seed, crop)
        });
        let distractors = place_distractors(&config, scene, cameras, keep_clear, rng);
        let views = std::array::from_fn(|i| View {
            seed: seeds[i].0,
            crop: seeds[i].1,
            anchor_px: cameras[i].project(&anchor),
            range: (0.0, 0.0),
            camera: cameras[i].clone(),
            layer: Layer::new(0, Vec::new(), 0.0),
        });
        let mut backdrop = Self {
            config,
            grey: scene.background,
            blur_sigma_px: render.blur_sigma_px,
            anchor,
            distractors,
            photo,
            views,
        };
        for (i, camera) in cameras.iter().enumerate() {
            if backdrop.config.kind == BackgroundKind::Texture {
                backdrop.views[i].range = backdrop.texture_range(i, camera);
            }
            backdrop.views[i].layer = backdrop.build(i, camera);
        }
        Ok(Some(backdrop))
    }

    /// The distractors (the bright band first), flat on the table (z = 0).
    pub fn distractors(&self) -> &[Face] {
        &self.distractors
    }

    /// Camera `i`'s (0 left, 1 right) layer, as last made.
    pub fn layer(&self, i: usize) -> &Layer {
        &self.views[i].layer
    }

    /// What camera `i` renders over, posed as `camera`: its layer, rebuilt
    /// if the camera moved since it was made.
    pub(crate) fn under(&mut self, i: usize, camera: &Camera) -> Under<'_> {
        if self.views[i].camera != *camera {
            self.views[i].layer = self.build(i, camera);
            self.views[i].camera = camera.clone();
        }
        Under::Layer(&self.views[i].layer)
    }

    /// The image motion of the anchor from camera `i`'s start to `camera`.
    fn shift(&self, i: usize, camera: &Camera) -> Vector2<f64> {
        match (self.views[i].anchor_px, camera.project(&self.anchor)) {
            (Some(from), Some(to)) => to - from,
            _ => Vector2::zeros(),
        }
    }

    /// The raw texture's range over camera `i`'s image.
    fn texture_range(&self, i: usize, camera: &Camera) -> (f32, f32) {
        let mut raw = Vec::new();
        self.raw_texture(i, camera, &mut raw);
        raw.iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            })
    }

    /// The raw texture (sum of octaves) over `camera`'s image, into `out`.
    fn raw_texture(&self, i: usize, camera: &Camera, out: &mut Vec<f32>) {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let d = self.shift(i, camera);
        let scale = self.config.texture_scale_px;
        out.clear();
        out.reserve(w * h);
        for y in 0..h {
            for x in 0..w {
                let u = (x as f64 + 0.5 - d.x) / scale;
                let v = (y as f64 + 0.5 - d.y) / scale;
                out.push(octaves(self.views[i].seed, u, v));
            }
        }
    }

    /// Camera `i`'s layer, posed as `camera`.
    fn build(&self, i: usize, camera: &Camera) -> Layer {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut pixels = match self.config.kind {
            BackgroundKind::Plain => vec![self.grey as f32; w * h],
            BackgroundKind::Texture => {
                let mut raw = Vec::new();
                self.raw_texture(i, camera, &mut raw);
                let (lo, hi) = self.views[i].range;
                let (c, g) = (self.config.texture_contrast as f32, self.grey as f32);
                let span = (hi - lo).max(f32::EPSILON);
                for v in &mut raw {
                    *v = g + c * (2.0 * (*v - lo) / span - 1.0).clamp(-1.0, 1.0);
                }
                raw
            }
            BackgroundKind::Photo => {
                let photo = self
                    .photo
                    .as_ref()
                    .expect("a photo background has its photo");
                let at = self.views[i].crop - self.shift(i, camera);
                (0..w * h)
                    .map(|k| {
                        let (x, y) = ((k % w) as f64 + 0.5, (k / w) as f64 + 0.5);
                        photo.sample(x + at.x, y + at.y)
                    })
                    .collect()
            }
        };
        for face in &self.distractors {
            if let Some(pts) = project_clipped(camera, &face.corners) {
                paint_polygon(camera, &pts, face.grey, &mut pixels);
            }
        }
        Layer::new(w, pixels, self.blur_sigma_px)
    }
}

/// The distractors of `config` (the bright band first) around `scene`'s
/// kept-clear square, out of `keep_clear`, seen by both `cameras`.
fn place_distractors<R: Rng>(
    config: &BackgroundConfig,
    scene: &SceneConfig,
    cameras: &[Camera; 2],
    keep_clear: &[([f64; 2], f64)],
    rng: &mut R,
) -> Vec<Face> {
    let c = Vector2::from(scene.region_centre_mm);
    let half = scene.region_size_mm / 2.0 + scene.target_base_mm.max(scene.target_height_mm);
    let spread = config.distractor_spread_mm;
    let on_table = |p: Vector2<f64>| Point3::new(p.x, p.y, 0.0);
    let seen = |p: Vector2<f64>| {
        cameras
            .iter()
            .all(|cam| cam.project(&on_table(p)).is_some_and(|q| cam.sees(&q, 0.0)))
    };
    let clear_of_circles = |p: Vector2<f64>, r: f64| {
        keep_clear
            .iter()
            .all(|(k, kr)| (p - Vector2::from(*k)).norm() >= kr + r)
    };
    let face = |corners: Vec<Vector2<f64>>, grey: f64| Face {
        corners: corners.into_iter().map(on_table).collect(),
        grey,
    };
    let [size_lo, size_hi] = config.distractor_size_mm;
    let [grey_lo, grey_hi] = config.distractor_grey;
    let mut out = Vec::new();
    if config.bright_edge {
        let width = size_lo;
        for _ in 0..PLACE_ATTEMPTS {
            let turn = rng.random_range(0.0..PI);
            let (along, across) = (
                Vector2::new(turn.cos(), turn.sin()),
                Vector2::new(-turn.sin(), turn.cos()),
            );
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            // The square's reach along `across` is half (|cos| + |sin|).
            let reach = half * (turn.cos().abs() + turn.sin().abs());
            let mid = c + across * (side * (reach + width / 2.0 + between(rng, 0.0, spread)));
            let clear = keep_clear
                .iter()
                .all(|(k, kr)| (Vector2::from(*k) - mid).dot(&across).abs() >= kr + width / 2.0);
            if clear && seen(mid) {
                // Long enough to cross any view (clipped at each camera's near plane).
                let (l, w) = (along * 3000.0, across * (width / 2.0));
                let corners = vec![mid - l - w, mid + l - w, mid + l + w, mid - l + w];
                out.push(face(corners, grey_hi));
                break;
            }
        }
    }
    for _ in 0..config.distractors {
        for _ in 0..PLACE_ATTEMPTS {
            let shape = rng.random_range(0..5u8);
            let r = between(rng, size_lo, size_hi) / 2.0;
            let turn = rng.random_range(0.0..TAU);
            let grey = between(rng, grey_lo, grey_hi);
            let p = c + Vector2::new(
                between(rng, -half - spread, half + spread),
                between(rng, -half - spread, half + spread),
            );
            let outside = (p.x - c.x).abs() >= half + r || (p.y - c.y).abs() >= half + r;
            if !(outside && clear_of_circles(p, r) && seen(p)) {
                continue;
            }
            let regular = |n: usize| -> Vec<Vector2<f64>> {
                (0..n)
                    .map(|k| {
                        let a = turn + TAU * k as f64 / n as f64;
                        p + Vector2::new(a.cos(), a.sin()) * r
                    })
                    .collect()
            };
            let corners = match shape {
                0 => regular(48),
                1 => {
                    let (along, across) = (
                        Vector2::new(turn.cos(), turn.sin()) * r,
                        Vector2::new(-turn.sin(), turn.cos()) * (r / 4.0),
                    );
                    vec![
                        p - along - across,
                        p + along - across,
                        p + along + across,
                        p - along + across,
                    ]
                }
                2 => regular(4),
                3 => regular(5),
                _ => regular(6),
            };
            out.push(face(corners, grey));
            break;
        }
    }
    out
}

/// `corners` (a flat convex polygon) in `camera`'s ideal pixel plane, cut at
/// 10 mm in front of the camera; `None` if nothing is in front.
fn project_clipped(camera: &Camera, corners: &[Point3<f64>]) -> Option<Vec<Point2<f64>>> {
    const NEAR: f64 = 10.0;
    let local: Vec<Vector3<f64>> = corners.iter().map(|p| camera.to_camera(p)).collect();
    let mut kept = Vec::with_capacity(local.len() + 2);
    for (k, p) in local.iter().enumerate() {
        let q = local[(k + 1) % local.len()];
        if p.z >= NEAR {
            kept.push(*p);
        }
        if (p.z >= NEAR) != (q.z >= NEAR) {
            kept.push(p + (q - p) * ((NEAR - p.z) / (q.z - p.z)));
        }
    }
    (kept.len() >= 3).then(|| {
        kept.iter()
            .map(|c| camera.principal + Vector2::new(c.x / c.z, c.y / c.z) * camera.focal_px)
            .collect()
    })
}

/// Four octaves of value noise at (u, v) (lattice units of the coarsest),
/// each half the size and half the amplitude of the one before.
fn octaves(seed: u64, u: f64, v: f64) -> f32 {
    let mut sum = 0.0;
    let (mut f, mut a) = (1.0, 1.0);
    for o in 0..4u64 {
        sum += a * value_noise(
            seed.wrapping_add(o.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
            u * f,
            v * f,
        );
        f *= 2.0;
        a *= 0.5;
    }
    sum as f32
}

/// Value noise: random values in [-1, 1] at the integer lattice,
/// interpolated with the quintic fade (smooth to the second derivative).
fn value_noise(seed: u64, u: f64, v: f64) -> f64 {
    let (x, y) = (u.floor(), v.floor());
    let fade = |t: f64| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (tx, ty) = (fade(u - x), fade(v - y));
    let (ix, iy) = (x as i64, y as i64);
    let at = |dx: i64, dy: i64| lattice(seed, ix + dx, iy + dy);
    let top = at(0, 0) + (at(1, 0) - at(0, 0)) * tx;
    let bottom = at(0, 1) + (at(1, 1) - at(0, 1)) * tx;
    top + (bottom - top) * ty
}

/// The lattice value at (x, y): a splitmix64 hash to [-1, 1].
fn lattice(seed: u64, x: i64, y: i64) -> f64 {
    let mut z = seed
        ^ (x as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)
        ^ (y as u64).wrapping_mul(0xA076_1D64_78BD_642F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}
