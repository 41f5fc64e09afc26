//! Renders plates into 8-bit grey images the way a CCD camera would: exact
//! area coverage at the edges (anti-aliasing), a Gaussian blur for the lens,
//! additive Gaussian sensor noise, rounding to whole grey levels.
//!
//! Speed (issue 22): only boxes around the drawn objects (plus the blur's
//! reach) are drawn and blurred in `f32`; outside them the image is the flat
//! background, which a blur leaves flat. The noise is added row by row while
//! quantising, from a table of normal quantiles indexed by 16 random bits
//! (see `NORMAL_TABLE`).
//!
//! Backgrounds (issue 19): behind the objects lies either the flat
//! `scene.background` ([`Under::Flat`], the fast path above) or a camera's
//! [`Layer`] (a texture or photo and the distractors on the table, see
//! [`super::background`]): the parts start from the layer's pixels and are
//! blurred reading it beyond their edges, and outside them the image is the
//! layer blurred once.

use super::background::BackgroundConfig;
use super::camera::Camera;
use super::scene::Plate;
use image::GrayImage;
use nalgebra::{Point2, Point3, Vector2, Vector3};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::sync::LazyLock;

/// How images are degraded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Gaussian blur of the optics, pixels (0 = none).
    pub blur_sigma_px: f64,
    /// Additive sensor noise, grey levels (0 = none).
    pub noise_sigma: f64,
    /// Supersamples per pixel side on edge pixels.
    pub supersample: u32,
    /// What lies behind the objects: a plain grey, a texture or a photo, and
    /// distractor shapes on the table (TOML `[rig.render.background]`).
    pub background: BackgroundConfig,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            blur_sigma_px: 0.7,
            noise_sigma: 2.0,
            supersample: 8,
            background: BackgroundConfig::default(),
        }
    }
}

/// Pixel box (x0, y0, x1, y1), exclusive ends.
type PixelBox = (usize, usize, usize, usize);

/// A camera's static background, in `f32` grey levels, row-major, the
/// camera's image size: what lies behind every drawn object, sharp (drawn
/// objects composite over it) and blurred once (the image outside the
/// objects' parts). Made for one camera pose and one
/// [`RenderConfig::blur_sigma_px`].
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    width: usize,
    pixels: Vec<f32>,
    blurred: Vec<f32>,
}

impl Layer {
    /// The layer of `pixels` (`width` wide, row-major), blurred once with
    /// the optics' `blur_sigma_px`.
    pub(crate) fn new(width: usize, pixels: Vec<f32>, blur_sigma_px: f64) -> Self {
        let mut blurred = pixels.clone();
        if blur_sigma_px > 0.0 {
            blur(
                &mut blurred,
                width,
                blur_sigma_px,
                &mut Vec::new(),
                &mut Vec::new(),
            );
        }
        Self {
            width,
            pixels,
            blurred,
        }
    }

    /// Image width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// The sharp layer, row-major.
    pub fn pixels(&self) -> &[f32] {
        &self.pixels
    }

    /// The layer blurred by the optics, row-major.
    pub fn blurred(&self) -> &[f32] {
        &self.blurred
    }

    /// The sharp layer at pixel (x, y).
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.pixels[y * self.width + x]
    }
}

/// What lies behind the drawn objects.
#[derive(Debug, Clone, Copy)]
pub enum Under<'a> {
    /// One grey level everywhere (`scene.background`): the fast path.
    Flat(f64),
    /// A camera's layer, made for this camera and this `RenderConfig`.
    Layer(&'a Layer),
}

impl Under<'_> {
    /// The blurred background at pixel (x, y) of an image `w` wide.
    fn blurred_at(&self, x: usize, y: usize, w: usize) -> f32 {
        match self {
            Under::Flat(background) => *background as f32,
            Under::Layer(layer) => layer.blurred[y * w + x],
        }
    }

    /// Check `self` fits `camera`'s image.
    fn check(&self, camera: &Camera) {
        if let Under::Layer(layer) = self {
            assert_eq!(
                layer.pixels.len(),
                camera.width as usize * camera.height as usize,
                "a background layer of the camera's image size"
            );
        }
    }
}

/// Render `plates` as seen by `camera` on a uniform `background`: each pixel
/// near an edge takes the fraction of its `supersample` x `supersample`
/// sub-pixel centres inside the triangle; where plates overlap the brighter wins.
pub fn render<R: Rng>(
    camera: &Camera,
    plates: &[Plate],
    background: f64,
    config: &RenderConfig,
    rng: &mut R,
) -> GrayImage {
    render_over(camera, plates, Under::Flat(background), config, rng)
}

/// [`render`] over `under`: a plate covering a fraction `c` of a pixel whose
/// background is `u` makes it `u + (grey - u) c`; where plates overlap, the
/// one farther from `u` wins (over a darker background: the brighter, as
/// [`render`]; plates of one grey make one silhouette either way).
pub fn render_over<R: Rng>(
    camera: &Camera,
    plates: &[Plate],
    under: Under,
    config: &RenderConfig,
    rng: &mut R,
) -> GrayImage {
    render_with(camera, Shown::Plates(plates), under, config, rng)
}

/// [`render_over`]'s drawing and blur, into `canvas`.
fn draw_plates(
    canvas: &mut Optical,
    camera: &Camera,
    plates: &[Plate],
    under: Under,
    config: &RenderConfig,
) {
    let triangles: Vec<(ProjectedFace, PixelBox)> = plates
        .iter()
        .filter_map(|plate| {
            let face = ProjectedFace::new(&project_all(camera, plate)?, plate.grey)?;
            Some((face, pixel_bounds(camera, plate, 2.0)?))
        })
        .collect();
    canvas.start(camera, triangles.iter().map(|t| t.1), under, config);
    let n = config.supersample.max(1) as usize;
    // Sub-pixel centres' offsets in a pixel, row by row.
    let offsets: Vec<(f64, f64)> = (0..n * n)
        .map(|i| {
            let step = 1.0 / n as f64;
            (((i % n) as f64 + 0.5) * step, ((i / n) as f64 + 0.5) * step)
        })
        .collect();
    let (mut samples, mut inside) = (Vec::new(), Vec::new());
    let mut near = Vec::with_capacity(3);
    for (tri, b) in &triangles {
        let (part, (x0, y0, x1, y1)) = (canvas.part(b), *b);
        for y in y0..y1 {
            for x in x0..x1 {
                let (fx, fy) = (x as f64, y as f64);
                let centre = Point2::new(fx + 0.5, fy + 0.5);
                near.clear();
                let Some(count) = tri.near_edges(&camera.undistort(&centre), &mut near) else {
                    continue;
                };
                let coverage = if count == 0 {
                    1.0
                } else {
                    samples.clear();
                    samples.extend(
                        offsets
                            .iter()
                            .map(|(dx, dy)| camera.undistort(&Point2::new(fx + dx, fy + dy))),
                    );
                    // Edge by edge over all sub-pixels: loops the compiler vectorises.
                    inside.clear();
                    inside.resize(samples.len(), true);
                    for (m, c) in &near {
                        for (hit, q) in inside.iter_mut().zip(&samples) {
                            *hit &= m.x * q.x + m.y * q.y - c > 0.0;
                        }
                    }
                    inside.iter().filter(|&&hit| hit).count() as f64 / (n * n) as f64
                };
                if coverage > 0.0 {
                    let px = canvas.at(part, x, y);
                    match under {
                        Under::Flat(background) => {
                            let value = background + (tri.grey - background) * coverage;
                            // White on white: the brighter wins (silhouettes of one grey).
                            *px = px.max(value as f32);
                        }
                        Under::Layer(layer) => {
                            let u = layer.at(x, y);
                            let value =
                                (f64::from(u) + (tri.grey - f64::from(u)) * coverage) as f32;
                            if (value - u).abs() > (*px - u).abs() {
                                *px = value;
                            }
                        }
                    }
                }
            }
        }
    }
    canvas.blur(camera, under, config);
}

/// An image as the optics form it, before the sensor: the objects drawn in
/// `f32` and blurred, in boxes around them, each object's pixel box grown
/// by the blur's radius (clipped to the image), the overlapping ones
/// merged, so that no blur reaches from one part into another. Outside the
/// parts the image is the flat background, before and after the blur. Why
/// parts and not one box: objects far apart (the hand and the target) would
/// span a box mostly background, drawn and blurred for nothing. Over a
/// [`Layer`] the boxes grow by twice the radius and start from the layer's
/// pixels: after the blur (which reads past a part's sides as their nearest
/// pixel) the outer radius of a part, where that reading differs from the
/// layer, is the blurred layer again, and the rest equals a blur of the
/// whole image (no seam).
///
/// [`Optical::expose`] adds the sensor's noise. Why kept apart: a capture
/// of an unchanged scene (a frame taken again without moving) is the same
/// optical image with fresh noise, so a rig exposes the one it kept
/// instead of drawing it again (drawing and blurring are about a third of
/// a render).
#[derive(Debug, Clone, Default)]
pub(crate) struct Optical {
    /// Disjoint boxes, left to right, each with the start of its pixels
    /// (row-major) in `pixels`.
    parts: Vec<(PixelBox, usize)>,
    pixels: Vec<f32>,
}

/// A camera's optical image kept with what it shows (the camera's pose and
/// the objects), so that a capture of an unchanged scene only draws fresh
/// noise: every other capture of a trial is taken again at the same pose
/// (a reading confirmed by a second one).
#[derive(Debug, Clone, Default)]
pub(crate) struct KeptOptical {
    shows: Option<(Camera, Objects)>,
    optical: Optical,
}

/// What an image shows over its background: plates ([`render_over`]) or
/// solids ([`render_solids_over`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Shown<'a> {
    /// Flat plates, supersampled at their edges.
    Plates(&'a [Plate]),
    /// Opaque convex solids, painted far to near.
    Solids(&'a [Solid]),
}

/// [`Shown`]'s objects, kept.
#[derive(Debug, Clone, PartialEq)]
enum Objects {
    Plates(Vec<Plate>),
    Solids(Vec<Solid>),
}

impl Shown<'_> {
    fn to_kept(self) -> Objects {
        match self {
            Shown::Plates(p) => Objects::Plates(p.to_vec()),
            Shown::Solids(s) => Objects::Solids(s.to_vec()),
        }
    }

    fn is(self, kept: &Objects) -> bool {
        match (self, kept) {
            (Shown::Plates(p), Objects::Plates(k)) => p == &k[..],
            (Shown::Solids(s), Objects::Solids(k)) => s == &k[..],
            _ => false,
        }
    }

    /// Draw these objects as seen by `camera` over `under` into `optical`,
    /// replacing what it held.
    fn draw(self, optical: &mut Optical, camera: &Camera, under: Under, config: &RenderConfig) {
        match self {
            Shown::Plates(p) => draw_plates(optical, camera, p, under, config),
            Shown::Solids(s) => draw_solids(optical, camera, s, under, config),
        }
    }
}

impl KeptOptical {
    /// The image of `shown` (as [`render_over`] or [`render_solids_over`]),
    /// drawing only when `camera` or the objects changed since the kept
    /// image. `under` and `config` must be those of every earlier call (a
    /// rig's own, for one camera), or [`KeptOptical::forget`] called.
    pub(crate) fn render<R: Rng>(
        &mut self,
        camera: &Camera,
        shown: Shown,
        under: Under,
        config: &RenderConfig,
        rng: &mut R,
    ) -> GrayImage {
        let kept = (self.shows.as_ref()).is_some_and(|(c, k)| c == camera && shown.is(k));
        if !kept {
            shown.draw(&mut self.optical, camera, under, config);
            self.shows = Some((camera.clone(), shown.to_kept()));
        }
        self.optical.expose(camera, under, config, rng)
    }

    /// Draw anew at the next render: what lies under the objects changed.
    pub(crate) fn forget(&mut self) {
        self.shows = None;
    }
}

/// Buffers kept from render to render on each thread. Why: allocating them
/// per image cost ~20% of a frame in page faults (measured), as the
/// allocator hands the freed megabytes back to the system each frame.
#[derive(Default)]
struct Scratch {
    /// The pixels of [`render_over`]'s and [`render_solids_over`]'s
    /// optical images, which nothing keeps.
    pixels: Vec<f32>,
    across: Vec<f32>,
    padded: Vec<f32>,
    index: Vec<u16>,
    flat: Vec<u8>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::default();
}

/// Render `shown` in this thread's buffer, which it returns to afterwards.
fn render_with<R: Rng>(
    camera: &Camera,
    shown: Shown,
    under: Under,
    config: &RenderConfig,
    rng: &mut R,
) -> GrayImage {
    let pixels = SCRATCH.with_borrow_mut(|s| std::mem::take(&mut s.pixels));
    let mut optical = Optical {
        parts: Vec::new(),
        pixels,
    };
    shown.draw(&mut optical, camera, under, config);
    let image = optical.expose(camera, under, config, rng);
    SCRATCH.with_borrow_mut(|s| s.pixels = optical.pixels);
    image
}

impl Optical {
    /// Start the parts for objects in `boxes` over `under`, reusing this
    /// image's buffers.
    fn start(
        &mut self,
        camera: &Camera,
        boxes: impl Iterator<Item = PixelBox>,
        under: Under,
        config: &RenderConfig,
    ) {
        under.check(camera);
        let r = match under {
            Under::Flat(_) => blur_radius(config.blur_sigma_px),
            Under::Layer(_) => 2 * blur_radius(config.blur_sigma_px),
        };
        let (w, h) = (camera.width as usize, camera.height as usize);
        let overlap = |a: &PixelBox, b: &PixelBox| a.0 < b.2 && b.0 < a.2 && a.1 < b.3 && b.1 < a.3;
        let mut merged: Vec<PixelBox> = Vec::new();
        for (x0, y0, x1, y1) in boxes {
            let mut b = (
                x0.saturating_sub(r),
                y0.saturating_sub(r),
                (x1 + r).min(w),
                (y1 + r).min(h),
            );
            // Parts stay disjoint: the new one swallows any it overlaps.
            while let Some(k) = merged.iter().position(|m| overlap(m, &b)) {
                let m = merged.swap_remove(k);
                b = (b.0.min(m.0), b.1.min(m.1), b.2.max(m.2), b.3.max(m.3));
            }
            merged.push(b);
        }
        merged.sort_unstable();
        let pixels = &mut self.pixels;
        pixels.clear();
        self.parts.clear();
        self.parts.extend(merged.into_iter().map(|b| {
            let start = pixels.len();
            match under {
                Under::Flat(background) => {
                    pixels.resize(start + (b.2 - b.0) * (b.3 - b.1), background as f32);
                }
                Under::Layer(layer) => {
                    for y in b.1..b.3 {
                        let row = &layer.pixels[y * w..(y + 1) * w];
                        pixels.extend_from_slice(&row[b.0..b.2]);
                    }
                }
            }
            (b, start)
        }));
    }

    /// The part holding `b`, one of the boxes the image was started for.
    fn part(&self, b: &PixelBox) -> usize {
        self.parts
            .iter()
            .position(|((x0, y0, x1, y1), _)| *x0 <= b.0 && *y0 <= b.1 && b.2 <= *x1 && b.3 <= *y1)
            .expect("every box lies in a part")
    }

    /// The pixel at image position (x, y), which must lie in `part`.
    fn at(&mut self, part: usize, x: usize, y: usize) -> &mut f32 {
        let ((x0, y0, x1, _), start) = self.parts[part];
        &mut self.pixels[start + (y - y0) * (x1 - x0) + (x - x0)]
    }

    /// Blur the drawn parts by the optics.
    fn blur(&mut self, camera: &Camera, under: Under, config: &RenderConfig) {
        if config.blur_sigma_px <= 0.0 {
            return;
        }
        let (w, h) = (camera.width as usize, camera.height as usize);
        SCRATCH.with_borrow_mut(|s| {
            for &((x0, y0, x1, y1), start) in &self.parts {
                let part = &mut self.pixels[start..start + (x1 - x0) * (y1 - y0)];
                blur(
                    part,
                    x1 - x0,
                    config.blur_sigma_px,
                    &mut s.across,
                    &mut s.padded,
                );
                if let Under::Layer(layer) = under {
                    let r = blur_radius(config.blur_sigma_px);
                    restore_rim(part, (x0, y0, x1, y1), r, (w, h), &layer.blurred);
                }
            }
        });
    }

    /// Add sensor noise, round and clamp to grey levels: the whole image.
    /// `camera`, `under` and `config` must be those it was drawn with.
    pub(crate) fn expose<R: Rng>(
        &self,
        camera: &Camera,
        under: Under,
        config: &RenderConfig,
        rng: &mut R,
    ) -> GrayImage {
        under.check(camera);
        SCRATCH.with_borrow_mut(|s| self.expose_with(s, camera, under, config, rng))
    }

    fn expose_with<R: Rng>(
        &self,
        s: &mut Scratch,
        camera: &Camera,
        under: Under,
        config: &RenderConfig,
        rng: &mut R,
    ) -> GrayImage {
        let parts = &self.parts;
        let (w, h) = (camera.width as usize, camera.height as usize);
        let sigma = config.noise_sigma as f32;
        let background = match under {
            Under::Flat(background) => background as f32,
            Under::Layer(_) => 0.0,
        };
        let flat = flat_levels(&mut s.flat, background, sigma);
        // The background's noisy pixels from column x to x1 of row y.
        let gap = |row: &mut [u8], index: &[u16], y: usize, x: usize, x1: usize| match under {
            Under::Flat(_) => background_noise(&mut row[x..x1], &index[x..x1], flat),
            Under::Layer(layer) => noisy(
                &mut row[x..x1],
                &index[x..x1],
                &layer.blurred[y * w + x..y * w + x1],
                sigma,
            ),
        };
        let mut out = vec![0u8; w * h];
        // A row of table indices, 16 random bits each; none drawn without
        // noise (index 0, times sigma 0). The bits come from a xoshiro256++
        // seeded from `rng` per image: rand's named generator (its algorithm
        // fixed by name). ChaCha8 for every bit cost ~17% of a frame; with
        // xoshiro the frame took ~20% less CPU (measured).
        let mut bits = (sigma > 0.0).then(|| Xoshiro256PlusPlus::from_rng(rng));
        s.index.clear();
        s.index.resize(w, 0);
        let (index, pixels) = (&mut s.index[..], &self.pixels[..]);
        for (y, row) in out.chunks_exact_mut(w).enumerate() {
            if let Some(bits) = &mut bits {
                bits.fill(&mut index[..]);
            }
            // The parts' pieces of this row, left to right: (x0, x1, pixels).
            let pieces = parts
                .iter()
                .filter(|((_, y0, _, y1), _)| (*y0..*y1).contains(&y))
                .map(|&((x0, y0, x1, _), start)| {
                    let k = start + (y - y0) * (x1 - x0);
                    (x0, x1, &pixels[k..k + (x1 - x0)])
                });
            let mut x = 0;
            for (x0, x1, drawn) in pieces.clone() {
                gap(row, index, y, x, x0);
                noisy(&mut row[x0..x1], &index[x0..x1], drawn, sigma);
                x = x1;
            }
            gap(row, index, y, x, w);
            // The table's outermost bins are wide in z (beyond 3.3 sigma):
            // their pixels (0.1%) draw again, exactly within their bin.
            let Some(bits) = &mut bits else {
                continue;
            };
            // Chunk by chunk: the test over a chunk is a loop the compiler
            // vectorises, and 94% of 64-pixel chunks have no such pixel.
            for (c, chunk) in index.chunks(64).enumerate() {
                if !chunk.iter().fold(false, |any, &i| any | in_tail(i)) {
                    continue;
                }
                for (k, &i) in chunk.iter().enumerate() {
                    let x = 64 * c + k;
                    if in_tail(i) {
                        let v = pieces
                            .clone()
                            .find(|(x0, x1, _)| (*x0..*x1).contains(&x))
                            .map_or_else(
                                || under.blurred_at(x, y, w),
                                |(x0, _, drawn)| drawn[x - x0],
                            );
                        row[x] = quantise(v + sigma * tail_normal(i, bits.next_u32()));
                    }
                }
            }
        }
        GrayImage::from_raw(camera.width, camera.height, out)
            .expect("buffer has width * height pixels")
    }
}

/// The noisy grey level of a background pixel at each table index, in
/// `levels`. Background pixels are most of the image and their level
/// depends on the random index alone, so one byte load replaces a float
/// load, a multiply-add and a conversion. The table is sorted, so the
/// levels rise with the index: filled run by run, each run's end found by
/// bisection (a few dozen runs, not 65536 conversions per image).
fn flat_levels(levels: &mut Vec<u8>, background: f32, sigma: f32) -> &[u8; TABLE_LEN] {
    let table: &[f32; TABLE_LEN] = &NORMAL_TABLE;
    let level = |z: &f32| quantise(background + sigma * z);
    levels.clear();
    while levels.len() < TABLE_LEN {
        let g = level(&table[levels.len()]);
        let run = table[levels.len()..].partition_point(|z| level(z) <= g);
        levels.resize(levels.len() + run, g);
    }
    levels[..].try_into().expect("one level per table entry")
}

/// Round to the nearest grey level and clamp to 0..=255. `as u8` saturates
/// (negative and NaN to 0, above 255 to 255) and truncates, so adding 0.5
/// rounds half up: one conversion instead of `round` (a libm call, not
/// inlined without SSE4.1: 19% of a frame) and `clamp`.
fn quantise(v: f32) -> u8 {
    (v + 0.5) as u8
}

/// Noisy pixels of `values`: each plus sigma times the table's entry at its
/// index, quantised.
fn noisy(out: &mut [u8], index: &[u16], values: &[f32], sigma: f32) {
    let table: &[f32; TABLE_LEN] = &NORMAL_TABLE;
    for ((px, &i), v) in out.iter_mut().zip(index).zip(values) {
        *px = quantise(v + sigma * table[usize::from(i)]);
    }
}

/// After blurring a canvas part `b` (pixels `part`) over a layer: its outer
/// `r` pixels on each side inside the image, where the blur read the part's
/// edge instead of the layer beyond it, become the blurred layer `blurred`
/// again (nothing drawn reaches them: the part was grown by `2 r`).
fn restore_rim(part: &mut [f32], b: PixelBox, r: usize, (w, h): (usize, usize), blurred: &[f32]) {
    let (x0, y0, x1, y1) = b;
    let pw = x1 - x0;
    let left = if x0 == 0 { 0 } else { r.min(pw) };
    let right = if x1 == w { 0 } else { r.min(pw - left) };
    for (y, row) in (y0..y1).zip(part.chunks_exact_mut(pw)) {
        let layer = &blurred[y * w + x0..y * w + x1];
        let rim_row = (y0 > 0 && y < y0 + r) || (y1 < h && y + r >= y1);
        if rim_row {
            row.copy_from_slice(layer);
        } else {
            row[..left].copy_from_slice(&layer[..left]);
            row[pw - right..].copy_from_slice(&layer[pw - right..]);
        }
    }
}

/// Noisy background pixels: the grey level at each pixel's table index.
fn background_noise(out: &mut [u8], index: &[u16], flat: &[u8; TABLE_LEN]) {
    for (px, &i) in out.iter_mut().zip(index) {
        *px = flat[usize::from(i)];
    }
}

/// Entries of [`NORMAL_TABLE`]: one per value of 16 random bits.
const TABLE_LEN: usize = 1 << 16;

/// N(0, 1) noise as a table: the quantiles at the centres of 2^16 equally
/// likely bins, mirrored to be exactly symmetric. A pixel's noise is the
/// entry at 16 bits of the noise generator, so pixels stay independent. In
/// the bulk a bin is at most 0.009 wide in z (a 0.009 sigma step, far below
/// a grey level at any usable sigma); the outer [`TAIL`] bins at each end are
/// wider and draw exactly ([`tail_normal`]), so the tails are a true normal's.
/// Why: rand_distr's `StandardNormal` (already a ziggurat) cost ~6 ms of an
/// 18 ms stereo frame and a 64-bit draw per pixel; the table costs a load
/// and 16 random bits.
static NORMAL_TABLE: LazyLock<Box<[f32; TABLE_LEN]>> = LazyLock::new(|| {
    let mut table = Box::new([0.0f32; TABLE_LEN]);
    for i in 0..TABLE_LEN / 2 {
        let z = inverse_normal_cdf((i as f64 + 0.5) / TABLE_LEN as f64);
        table[i] = z as f32;
        table[TABLE_LEN - 1 - i] = -z as f32;
    }
    table
});

/// Bins at each end of [`NORMAL_TABLE`] (below z = -3.3, above 3.3) whose
/// pixels draw their noise exactly: 0.1% of the pixels.
const TAIL: u16 = 32;

/// Whether table bin `i` is one of the outer [`TAIL`] at either end.
fn in_tail(i: u16) -> bool {
    // Below TAIL wraps round to the top, with the top TAIL.
    i.wrapping_sub(TAIL) > u16::MAX - 2 * TAIL
}

/// An exact normal draw within the table's bin `i`, one of the outer [`TAIL`]
/// at either end: the inverse CDF at a uniform point of the bin, placed by
/// 32 more random bits `u`.
fn tail_normal(i: u16, u: u32) -> f32 {
    let within = (f64::from(u) + 0.5) / 2f64.powi(32);
    let low = |bin: u16| inverse_normal_cdf((f64::from(bin) + within) / TABLE_LEN as f64);
    // The upper bins mirror the lower ones.
    (if i < TAIL { low(i) } else { -low(u16::MAX - i) }) as f32
}

/// The standard normal quantile at `p` in (0, 1), by Acklam's rational
/// approximation (relative error below 1.2e-9, far below what f32 keeps).
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let poly = |c: &[f64], x: f64| c.iter().fold(0.0, |acc, k| acc * x + k);
    let tail = |p: f64| {
        let q = (-2.0 * p.ln()).sqrt();
        poly(&C, q) / (poly(&D, q) * q + 1.0)
    };
    if p < 0.02425 {
        tail(p)
    } else if p > 1.0 - 0.02425 {
        -tail(1.0 - p)
    } else {
        let q = p - 0.5;
        let r = q * q;
        poly(&A, r) * q / (poly(&B, r) * r + 1.0)
    }
}

/// A flat convex polygon of a [`Solid`], with its grey level.
#[derive(Debug, Clone, PartialEq)]
pub struct Face {
    /// The corners, mm, counter-clockwise seen from outside the solid.
    pub corners: Vec<Point3<f64>>,
    /// Grey level it renders with.
    pub grey: f64,
}

impl Face {
    /// The outward normal (not normalised), by Newell's method.
    fn normal(&self) -> Vector3<f64> {
        let k = self.corners.len();
        let mut n = Vector3::zeros();
        for i in 0..k {
            let (a, b) = (self.corners[i], self.corners[(i + 1) % k]);
            n.x += (a.y - b.y) * (a.z + b.z);
            n.y += (a.z - b.z) * (a.x + b.x);
            n.z += (a.x - b.x) * (a.y + b.y);
        }
        n
    }
}

/// An opaque convex polyhedron, as its faces.
#[derive(Debug, Clone, PartialEq)]
pub struct Solid {
    /// The faces; together they bound a convex solid.
    pub faces: Vec<Face>,
}

impl Solid {
    fn vertices(&self) -> impl Iterator<Item = &Point3<f64>> {
        self.faces.iter().flat_map(|f| f.corners.iter())
    }

    fn centroid(&self) -> Point3<f64> {
        let (sum, n) = self
            .vertices()
            .fold((Vector3::zeros(), 0usize), |(s, n), p| {
                (s + p.coords, n + 1)
            });
        Point3::from(sum / n.max(1) as f64)
    }

    /// Directions of its edges, without repeats (parallel edges count once).
    fn edge_directions(&self) -> Vec<Vector3<f64>> {
        let mut out: Vec<Vector3<f64>> = Vec::new();
        for f in &self.faces {
            let k = f.corners.len();
            for i in 0..k {
                let d = f.corners[(i + 1) % k] - f.corners[i];
                let len = d.norm();
                if len < 1e-9 {
                    continue;
                }
                let d = d / len;
                if out.iter().all(|e| e.cross(&d).norm() > 1e-9) {
                    out.push(d);
                }
            }
        }
        out
    }
}

/// A half-plane in the ideal pixel plane: inward unit normal `n` and offset
/// `c`; `n . q - c` is the signed distance of `q`, positive inside.
type Edge = (Vector2<f64>, f64);

/// A convex polygon projected into the ideal pixel plane: its edges and the
/// box of its corners, with its grey level.
struct ProjectedFace {
    edges: Vec<Edge>,
    lo: Point2<f64>,
    hi: Point2<f64>,
    grey: f64,
}

impl ProjectedFace {
    /// How `q` lies to this face: `None` if outside it by more than a pixel
    /// (its box or an edge), else the number of edges within a pixel of `q`,
    /// appended to `near` (0: more than a pixel inside). A pixel's corners and
    /// sub-pixels lie within a pixel of its centre, so an edge farther away
    /// leaves them all on one side: only the near ones need testing or clipping.
    fn near_edges(&self, q: &Point2<f64>, near: &mut Vec<Edge>) -> Option<usize> {
        if q.x < self.lo.x - 1.0
            || q.y < self.lo.y - 1.0
            || q.x > self.hi.x + 1.0
            || q.y > self.hi.y + 1.0
        {
            return None;
        }
        let start = near.len();
        for &(n, c) in &self.edges {
            let d = n.dot(&q.coords) - c;
            if d < -1.0 {
                near.truncate(start);
                return None;
            }
            if d <= 1.0 {
                near.push((n, c));
            }
        }
        Some(near.len() - start)
    }
}

/// The area of `poly` (a convex polygon) inside the half-planes `edges`: `poly`
/// clipped by each (Sutherland-Hodgman), `a` and `b` reused.
fn clipped_area(
    poly: &[Point2<f64>],
    edges: &[Edge],
    a: &mut Vec<Point2<f64>>,
    b: &mut Vec<Point2<f64>>,
) -> f64 {
    a.clear();
    a.extend_from_slice(poly);
    for (n, c) in edges {
        b.clear();
        let k = a.len();
        for i in 0..k {
            let (p, q) = (a[i], a[(i + 1) % k]);
            let (dp, dq) = (n.dot(&p.coords) - c, n.dot(&q.coords) - c);
            if dp >= 0.0 {
                b.push(p);
            }
            if (dp >= 0.0) != (dq >= 0.0) {
                b.push(p + (q - p) * (dp / (dp - dq)));
            }
        }
        std::mem::swap(a, b);
        if a.len() < 3 {
            return 0.0;
        }
    }
    polygon_area(a)
}

/// Area of a simple polygon (shoelace), unsigned.
fn polygon_area(p: &[Point2<f64>]) -> f64 {
    let k = p.len();
    ((0..k)
        .map(|i| p[i].coords.perp(&p[(i + 1) % k].coords))
        .sum::<f64>()
        / 2.0)
        .abs()
}

impl ProjectedFace {
    /// The convex polygon `pts` (ideal pixel plane, either orientation) as
    /// inward edge normals and offsets; `None` if it has no area.
    fn new(pts: &[Point2<f64>], grey: f64) -> Option<Self> {
        let k = pts.len();
        let area: f64 = (0..k)
            .map(|i| pts[i].coords.perp(&pts[(i + 1) % k].coords))
            .sum();
        if area.abs() < 1e-9 {
            return None;
        }
        let orientation = area.signum();
        let edges = (0..k)
            .filter_map(|i| {
                let (s, e) = (pts[i], pts[(i + 1) % k]);
                let edge = e - s;
                let len = edge.norm();
                (len > 1e-12).then(|| {
                    let n = Vector2::new(-edge.y, edge.x) * (orientation / len);
                    (n, n.dot(&s.coords))
                })
            })
            .collect();
        let lo = pts
            .iter()
            .fold(pts[0], |m, p| Point2::new(m.x.min(p.x), m.y.min(p.y)));
        let hi = pts
            .iter()
            .fold(pts[0], |m, p| Point2::new(m.x.max(p.x), m.y.max(p.y)));
        Some(Self {
            edges,
            lo,
            hi,
            grey,
        })
    }
}

/// The faces of `solid` that face `camera`, projected; `None` if any corner
/// lies behind the camera.
fn front_faces(camera: &Camera, solid: &Solid) -> Option<Vec<ProjectedFace>> {
    let mut out = Vec::new();
    for face in &solid.faces {
        let Some(first) = face.corners.first() else {
            continue;
        };
        if face.normal().dot(&(camera.centre - first)) <= 0.0 {
            continue;
        }
        let pts = face
            .corners
            .iter()
            .map(|c| camera.project_ideal(c))
            .collect::<Option<Vec<_>>>()?;
        out.extend(ProjectedFace::new(&pts, face.grey));
    }
    Some(out)
}

/// Pixel box holding the solid's distorted image plus `margin` pixels,
/// clipped; `None` if off-image or behind the camera.
fn solid_bounds(camera: &Camera, solid: &Solid, margin: f64) -> Option<PixelBox> {
    let samples = solid.faces.iter().flat_map(|face| {
        let k = face.corners.len();
        (0..k).flat_map(move |i| {
            let (s, e) = (face.corners[i], face.corners[(i + 1) % k]);
            (0..8).map(move |t| s + (e - s) * (f64::from(t) / 8.0))
        })
    });
    sampled_bounds(camera, samples, margin)
}

/// Pixel box holding the images of `points` (samples along an object's
/// edges: distortion bends edges, so corners alone would not do) plus
/// `margin` pixels, clipped to the image; `None` if off-image or a point is
/// behind the camera.
fn sampled_bounds(
    camera: &Camera,
    points: impl Iterator<Item = Point3<f64>>,
    margin: f64,
) -> Option<PixelBox> {
    image_bounds(camera, points.map(|p| camera.project(&p)), margin)
}

/// Pixel box holding the image positions `points` plus `margin` pixels,
/// clipped to the image; `None` if off-image or a point is missing.
fn image_bounds(
    camera: &Camera,
    points: impl Iterator<Item = Option<Point2<f64>>>,
    margin: f64,
) -> Option<PixelBox> {
    let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    for q in points {
        let q = q?;
        lo = Point2::new(lo.x.min(q.x), lo.y.min(q.y));
        hi = Point2::new(hi.x.max(q.x), hi.y.max(q.y));
    }
    let clip = |v: f64, max: u32| v.clamp(0.0, f64::from(max)) as usize;
    let b = (
        clip((lo.x - margin).floor(), camera.width),
        clip((lo.y - margin).floor(), camera.height),
        clip((hi.x + margin).ceil(), camera.width),
        clip((hi.y + margin).ceil(), camera.height),
    );
    (b.0 < b.2 && b.1 < b.3).then_some(b)
}

/// Whether `a` is nearer the eye than `b`, from a plane separating them (the
/// separating-axis test over both solids' face normals and their edges'
/// cross products); `None` if they interpenetrate by more than 1 mm.
fn nearer(a: &Solid, b: &Solid, eye: &Point3<f64>) -> Option<bool> {
    let mut axes: Vec<Vector3<f64>> = a.faces.iter().chain(&b.faces).map(Face::normal).collect();
    let (ea, eb) = (a.edge_directions(), b.edge_directions());
    for x in &ea {
        for y in &eb {
            axes.push(x.cross(y));
        }
    }
    let range = |s: &Solid, n: &Vector3<f64>| {
        s.vertices()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                let d = p.coords.dot(n);
                (lo.min(d), hi.max(d))
            })
    };
    // (gap, plane offset, axis, a on the low side)
    let mut best: Option<(f64, f64, Vector3<f64>, bool)> = None;
    for n in axes {
        let len = n.norm();
        if len < 1e-9 {
            continue;
        }
        let n = n / len;
        let (a0, a1) = range(a, &n);
        let (b0, b1) = range(b, &n);
        for (gap, mid, a_low) in [
            (b0 - a1, (a1 + b0) / 2.0, true),
            (a0 - b1, (b1 + a0) / 2.0, false),
        ] {
            if best.is_none_or(|(g, ..)| gap > g) {
                best = Some((gap, mid, n, a_low));
            }
        }
    }
    let (gap, mid, n, a_low) = best?;
    if gap < -1.0 {
        return None;
    }
    let eye_low = eye.coords.dot(&n) < mid;
    Some(eye_low == a_low)
}

/// The order to paint `solids` in, far to near: a solid is painted after every
/// solid it may hide (by separating planes, for solids whose images may
/// overlap); ties and cycles go farthest centroid first.
fn paint_order(camera: &Camera, solids: &[Solid]) -> Vec<usize> {
    let n = solids.len();
    let eye = camera.centre;
    let dist: Vec<f64> = solids.iter().map(|s| (s.centroid() - eye).norm()).collect();
    let boxes: Vec<Option<(Point2<f64>, Point2<f64>)>> = solids
        .iter()
        .map(|s| {
            s.vertices().try_fold(
                (
                    Point2::new(f64::INFINITY, f64::INFINITY),
                    Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
                ),
                |(lo, hi), p| {
                    let q = camera.project(p)?;
                    Some((
                        Point2::new(lo.x.min(q.x), lo.y.min(q.y)),
                        Point2::new(hi.x.max(q.x), hi.y.max(q.y)),
                    ))
                },
            )
        })
        .collect();
    let mut later: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut waiting = vec![0usize; n];
    for i in 0..n {
        for j in i + 1..n {
            let (Some((lo_i, hi_i)), Some((lo_j, hi_j))) = (boxes[i], boxes[j]) else {
                continue;
            };
            let margin = 4.0;
            if lo_i.x > hi_j.x + margin
                || lo_j.x > hi_i.x + margin
                || lo_i.y > hi_j.y + margin
                || lo_j.y > hi_i.y + margin
            {
                continue;
            }
            let i_nearer = nearer(&solids[i], &solids[j], &eye).unwrap_or(dist[i] < dist[j]);
            let (first, second) = if i_nearer { (j, i) } else { (i, j) };
            later[first].push(second);
            waiting[second] += 1;
        }
    }
    let mut done = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        let pick = |only_ready: bool| {
            (0..n)
                .filter(|&k| !done[k] && (!only_ready || waiting[k] == 0))
                .max_by(|&a, &b| dist[a].total_cmp(&dist[b]).then(b.cmp(&a)))
        };
        let Some(k) = pick(true).or_else(|| pick(false)) else {
            break;
        };
        done[k] = true;
        order.push(k);
        for &m in &later[k] {
            waiting[m] = waiting[m].saturating_sub(1);
        }
    }
    order
}

/// Render opaque convex `solids` as seen by `camera` on a uniform
/// `background`, nearer solids hiding farther ones (painter's algorithm:
/// back faces culled, solids painted far to near). Each pixel takes a solid's
/// exact area coverage `c` as `old * (1 - c) + grey * c`: at edges the pixel
/// square (its corners undistorted) is clipped by each front face, so the
/// coverage is exact (no supersampling; `config.supersample` is not used) and
/// a solid's inner edges, where its faces' areas add up to the whole pixel,
/// leave no seams. Then blur and noise as in [`render`].
pub fn render_solids<R: Rng>(
    camera: &Camera,
    solids: &[Solid],
    background: f64,
    config: &RenderConfig,
    rng: &mut R,
) -> GrayImage {
    render_solids_over(camera, solids, Under::Flat(background), config, rng)
}

/// [`render_solids`] over `under`: the farthest solid composites over the
/// background's pixel.
pub fn render_solids_over<R: Rng>(
    camera: &Camera,
    solids: &[Solid],
    under: Under,
    config: &RenderConfig,
    rng: &mut R,
) -> GrayImage {
    render_with(camera, Shown::Solids(solids), under, config, rng)
}

/// [`render_solids_over`]'s drawing and blur, into `canvas`.
fn draw_solids(
    canvas: &mut Optical,
    camera: &Camera,
    solids: &[Solid],
    under: Under,
    config: &RenderConfig,
) {
    // Far to near, each with its front faces and pixel box.
    let painted: Vec<(Vec<ProjectedFace>, PixelBox)> = paint_order(camera, solids)
        .into_iter()
        .filter_map(|i| {
            let faces = front_faces(camera, &solids[i])?;
            let bounds = solid_bounds(camera, &solids[i], 2.0)?;
            (!faces.is_empty()).then_some((faces, bounds))
        })
        .collect();
    canvas.start(camera, painted.iter().map(|p| p.1), under, config);
    let mut scratch = CoverageScratch::default();
    for (faces, b) in &painted {
        let (part, (x0, y0, x1, y1)) = (canvas.part(b), *b);
        for y in y0..y1 {
            for x in x0..x1 {
                if let Some((coverage, grey)) = face_coverage(camera, faces, x, y, &mut scratch) {
                    let px = canvas.at(part, x, y);
                    *px = (f64::from(*px) * (1.0 - coverage) + grey * coverage) as f32;
                }
            }
        }
    }
    canvas.blur(camera, under, config);
}

/// Buffers of [`face_coverage`], kept across pixels.
#[derive(Default)]
struct CoverageScratch {
    a: Vec<Point2<f64>>,
    b: Vec<Point2<f64>>,
    /// (face, its near edges in `near`)
    touching: Vec<(usize, std::ops::Range<usize>)>,
    near: Vec<Edge>,
}

/// How `faces` (convex, not overlapping: one solid's front faces) cover
/// pixel (x, y): the covered fraction of the pixel square (its corners
/// undistorted), exactly, and the covered part's mean grey; `None` if no
/// face touches it.
fn face_coverage(
    camera: &Camera,
    faces: &[ProjectedFace],
    x: usize,
    y: usize,
    s: &mut CoverageScratch,
) -> Option<(f64, f64)> {
    let (fx, fy) = (x as f64, y as f64);
    let centre = camera.undistort(&Point2::new(fx + 0.5, fy + 0.5));
    s.touching.clear();
    s.near.clear();
    for (k, f) in faces.iter().enumerate() {
        let start = s.near.len();
        match f.near_edges(&centre, &mut s.near) {
            None => {}
            Some(0) => return Some((1.0, f.grey)),
            Some(_) => s.touching.push((k, start..s.near.len())),
        }
    }
    if s.touching.is_empty() {
        return None;
    }
    let square = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
        .map(|(dx, dy)| camera.undistort(&Point2::new(fx + dx, fy + dy)));
    let whole = polygon_area(&square);
    let (mut area, mut sum) = (0.0, 0.0);
    for (k, edges) in &s.touching {
        let a = clipped_area(&square, &s.near[edges.clone()], &mut s.a, &mut s.b);
        area += a;
        sum += a * faces[*k].grey;
    }
    if area <= 0.0 || whole <= 0.0 {
        return None;
    }
    Some(((area / whole).min(1.0), sum / area))
}

/// Paint the convex polygon `pts` (ideal pixel plane, either orientation) of
/// grey level `grey` into `pixels` (`camera`'s image, row-major), exact
/// area coverage `c` at its edges as `old * (1 - c) + grey * c`.
pub(super) fn paint_polygon(camera: &Camera, pts: &[Point2<f64>], grey: f64, pixels: &mut [f32]) {
    let Some(face) = ProjectedFace::new(pts, grey) else {
        return;
    };
    // Samples along the edges, distorted: distortion bends straight edges.
    let k = pts.len();
    let samples = (0..k).flat_map(|i| {
        let (s, e) = (pts[i], pts[(i + 1) % k]);
        (0..16).map(move |t| Some(camera.distort(&(s + (e - s) * (f64::from(t) / 16.0)))))
    });
    let Some((x0, y0, x1, y1)) = image_bounds(camera, samples, 2.0) else {
        return;
    };
    let w = camera.width as usize;
    let faces = [face];
    let mut scratch = CoverageScratch::default();
    for y in y0..y1 {
        for x in x0..x1 {
            if let Some((c, grey)) = face_coverage(camera, &faces, x, y, &mut scratch) {
                let px = &mut pixels[y * w + x];
                *px = (f64::from(*px) * (1.0 - c) + grey * c) as f32;
            }
        }
    }
}

fn project_all(camera: &Camera, plate: &Plate) -> Option<[Point2<f64>; 3]> {
    let [a, b, c] = plate.corners;
    Some([
        camera.project_ideal(&a)?,
        camera.project_ideal(&b)?,
        camera.project_ideal(&c)?,
    ])
}

/// Pixel box holding the plate's distorted image plus `margin` pixels,
/// clipped to the image; `None` if off-image.
fn pixel_bounds(camera: &Camera, plate: &Plate, margin: f64) -> Option<PixelBox> {
    sampled_bounds(camera, plate.edge_samples(16), margin)
}

/// The Gaussian kernel's radius: 3 sigma, whole pixels (0 without blur).
fn blur_radius(sigma: f64) -> usize {
    if sigma > 0.0 {
        (3.0 * sigma).ceil() as usize
    } else {
        0
    }
}

/// Separable Gaussian blur (kernel to 3 sigma, normalised) of a row-major
/// canvas part `w` wide, reading past its sides as their nearest pixel. That
/// equals blurring the whole image with its edges clamped: where the part
/// ends inside the image, the pixels past it (up to `radius` away) and its
/// own outer `radius` pixels are all background. Each pass adds one tap at a time over a whole
/// row (an axpy the compiler vectorises), in the same order as a per-pixel
/// sum. Why not imageproc's `gaussian_blur_f32`: its kernel stops at 2 sigma
/// (a different blur) and it works on whole images.
fn blur(pixels: &mut [f32], w: usize, sigma: f64, across: &mut Vec<f32>, padded: &mut Vec<f32>) {
    let radius = blur_radius(sigma);
    let kernel: Vec<f32> = {
        let k: Vec<f64> = (0..=2 * radius)
            .map(|i| {
                let d = i as f64 - radius as f64;
                (-d * d / (2.0 * sigma * sigma)).exp()
            })
            .collect();
        let sum: f64 = k.iter().sum();
        k.iter().map(|v| (v / sum) as f32).collect()
    };
    let h = pixels.len() / w;
    // Rows: each padded with copies of its end pixels.
    across.clear();
    across.resize(w * h, 0.0);
    padded.resize(w + 2 * radius, 0.0);
    for (src, dst) in pixels.chunks_exact(w).zip(across.chunks_exact_mut(w)) {
        padded[..radius].fill(src[0]);
        padded[radius..radius + w].copy_from_slice(src);
        padded[radius + w..].fill(src[w - 1]);
        for (i, k) in kernel.iter().enumerate() {
            for (d, s) in dst.iter_mut().zip(&padded[i..i + w]) {
                *d += k * s;
            }
        }
    }
    // Columns: whole rows at a time, row indices clamped to the canvas.
    for (y, dst) in pixels.chunks_exact_mut(w).enumerate() {
        dst.fill(0.0);
        for (i, k) in kernel.iter().enumerate() {
            let sy = (y + i).saturating_sub(radius).min(h - 1);
            for (d, s) in dst.iter_mut().zip(&across[sy * w..(sy + 1) * w]) {
                *d += k * s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::camera::{CamerasConfig, nominal_pair};
    use super::*;
    use nalgebra::Point3;
    use rand::SeedableRng;

    #[test]
    fn a_white_triangle_appears_with_the_right_area() {
        let aim = Point3::new(380.0, 0.0, 140.0);
        let cam = nominal_pair(&CamerasConfig::default(), aim)[0].clone();
        let plate = Plate::vertical(Point3::new(380.0, 0.0, 150.0), 50.0, -50.0, 0.0, 3.0, 230.0);
        let config = RenderConfig {
            noise_sigma: 0.0,
            ..RenderConfig::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let img = render(&cam, &[plate], 25.0, &config, &mut rng);
        // Area in pixels from the coverage sum vs. the projected triangle's area.
        let coverage: f64 = img
            .pixels()
            .map(|p| (f64::from(p.0[0]) - 25.0) / 205.0)
            .sum();
        let [a, b, c] = project_all(&cam, &plate).expect("visible");
        let area = 0.5 * (b - a).perp(&(c - a)).abs();
        assert!(
            (coverage - area).abs() / area < 0.01,
            "coverage {coverage} vs area {area}"
        );
        // The tip is white-ish, far corners of the image are background.
        assert_eq!(img.get_pixel(0, 0).0[0], 25);
    }

    /// A camera 1000 mm from the plane x = 0, looking along +x, with a focal
    /// length of 1000 pixels: pixel (u, v) sees the point (0, 384 - u, 288 - v).
    fn square_on_camera() -> Camera {
        Camera::looking_at(
            Point3::new(-1000.0, 0.0, 0.0),
            Point3::origin(),
            1000.0,
            768,
            576,
        )
    }

    /// The point on the plane x = 0 that `square_on_camera` sees at pixel (u, v).
    fn on_plane(u: f64, v: f64) -> Point3<f64> {
        Point3::new(0.0, 384.0 - u, 288.0 - v)
    }

    fn sharp() -> RenderConfig {
        RenderConfig {
            blur_sigma_px: 0.0,
            noise_sigma: 0.0,
            ..RenderConfig::default()
        }
    }

    /// Standard normal CDF (Abramowitz and Stegun 7.1.26, error below 1.5e-7).
    fn normal_cdf(z: f64) -> f64 {
        let x = z.abs() / std::f64::consts::SQRT_2;
        let t = 1.0 / (1.0 + 0.3275911 * x);
        let poly = [
            0.254829592,
            -0.284496736,
            1.421413741,
            -1.453152027,
            1.061405429,
        ]
        .iter()
        .rev()
        .fold(0.0, |acc, a| (acc + a) * t);
        let erf = 1.0 - poly * (-x * x).exp();
        if z >= 0.0 {
            0.5 * (1.0 + erf)
        } else {
            0.5 * (1.0 - erf)
        }
    }

    /// Grey levels minus `background` of an image of background alone.
    fn flat_noise(background: f64, sigma: f64, seed: u64) -> Vec<f64> {
        let config = RenderConfig {
            noise_sigma: sigma,
            ..RenderConfig::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let img = render(&square_on_camera(), &[], background, &config, &mut rng);
        img.pixels()
            .map(|p| f64::from(p.0[0]) - background)
            .collect()
    }

    fn mean_sd(d: &[f64]) -> (f64, f64) {
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (mean, var.sqrt())
    }

    /// Correlation of `a[i]` with `b[i]` over the pairs given.
    fn correlation(pairs: impl Iterator<Item = (f64, f64)> + Clone) -> f64 {
        let n = pairs.clone().count() as f64;
        let (ma, mb) = pairs
            .clone()
            .fold((0.0, 0.0), |(sa, sb), (a, b)| (sa + a / n, sb + b / n));
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (a, b) in pairs {
            sab += (a - ma) * (b - mb);
            saa += (a - ma).powi(2);
            sbb += (b - mb).powi(2);
        }
        sab / (saa * sbb).sqrt()
    }

    #[test]
    fn the_normal_table_is_sorted_symmetric_and_fine_in_the_bulk() {
        let t: &[f32; TABLE_LEN] = &NORMAL_TABLE;
        assert!(
            t.windows(2).all(|w| w[0] < w[1]),
            "sorted (flat_levels relies on it)"
        );
        assert!((0..TABLE_LEN).all(|i| t[i] == -t[TABLE_LEN - 1 - i]));
        // The bulk's bins are narrow; the outer TAIL bins draw exactly.
        let bulk = &t[usize::from(TAIL)..TABLE_LEN - usize::from(TAIL)];
        let widest = bulk.windows(2).map(|w| w[1] - w[0]).fold(0.0, f32::max);
        assert!(widest < 0.009, "widest bulk bin {widest}");
        assert!(
            (3.1..3.3).contains(&bulk[bulk.len() - 1]),
            "bulk ends at {}",
            bulk[bulk.len() - 1]
        );
        for (i, u) in [
            (0, 0),
            (0, u32::MAX),
            (31, 7),
            (u16::MAX, 0),
            (u16::MAX - 31, u32::MAX),
        ] {
            let z = tail_normal(i, u);
            assert!(
                z.abs() > 3.29 && z.abs() < 8.0 && (z < 0.0) == (i < TAIL),
                "bin {i}: {z}"
            );
        }
        for k in [1.0, 2.0, 3.0] {
            let within = t.iter().filter(|z| f64::from(z.abs()) < k).count() as f64;
            let expected = 2.0 * normal_cdf(k) - 1.0;
            assert!(
                (within / TABLE_LEN as f64 - expected).abs() < 1e-4,
                "within {k} sigma"
            );
        }
    }

    #[test]
    fn flat_levels_equal_quantising_each_table_entry() {
        let mut levels = Vec::new();
        for (background, sigma) in [
            (25.0, 2.0),
            (100.0, 6.0),
            (2.0, 6.0),
            (250.0, 40.0),
            (7.3, 0.0),
        ] {
            let flat = flat_levels(&mut levels, background, sigma);
            for (i, z) in NORMAL_TABLE.iter().enumerate() {
                assert_eq!(
                    flat[i],
                    quantise(background + sigma * z),
                    "{background} {sigma} {i}"
                );
            }
        }
    }

    #[test]
    fn noise_on_a_flat_image_is_gaussian_with_the_configured_sigma() {
        for sigma in [2.0, 6.0] {
            let d = flat_noise(100.0, sigma, 7);
            let n = d.len() as f64;
            let (mean, sd) = mean_sd(&d);
            // Rounding to whole levels adds a uniform error: variance 1/12 (Sheppard).
            let expected_sd = (sigma * sigma + 1.0 / 12.0_f64).sqrt();
            assert!(
                mean.abs() < 4.0 * expected_sd / n.sqrt(),
                "sigma {sigma}: mean {mean}"
            );
            assert!(
                (sd / expected_sd - 1.0).abs() < 0.005,
                "sigma {sigma}: sd {sd} vs {expected_sd}"
            );
            // Fractions within 1 and 2 sigma, of whole levels: |round(s z)| <= k
            // exactly when |s z| < k + 1/2.
            for k in [sigma, 2.0 * sigma] {
                let within = d.iter().filter(|x| x.abs() <= k).count() as f64 / n;
                let expected = 2.0 * normal_cdf((k + 0.5) / sigma) - 1.0;
                assert!(
                    (within - expected).abs() < 0.003,
                    "sigma {sigma}: within {k}: {within} vs {expected}"
                );
            }
            // The whole histogram: chi-square over each level to 4 sigma and
            // the two tails beyond.
            let edge = (4.0 * sigma) as i64;
            let mut chi2 = 0.0;
            let mut bins = 0;
            for k in -edge - 1..=edge + 1 {
                let (lo, hi) = match k {
                    k if k < -edge => (f64::NEG_INFINITY, -edge as f64 - 0.5),
                    k if k > edge => (edge as f64 + 0.5, f64::INFINITY),
                    k => (k as f64 - 0.5, k as f64 + 0.5),
                };
                let p = normal_cdf(hi / sigma) - normal_cdf(lo / sigma);
                let observed = d.iter().filter(|&&x| x > lo && x < hi).count() as f64;
                chi2 += (observed - n * p).powi(2) / (n * p);
                bins += 1;
            }
            let dof = f64::from(bins - 1);
            assert!(
                chi2 < dof + 5.0 * (2.0 * dof).sqrt(),
                "sigma {sigma}: chi-square {chi2} over {bins} bins"
            );
        }
    }

    #[test]
    fn noise_is_independent_between_neighbours_and_images() {
        let (w, h) = (768, 576);
        let config = RenderConfig::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let cam = square_on_camera();
        let [a, b] = [0, 1].map(|_| render(&cam, &[], 100.0, &config, &mut rng));
        let px =
            |img: &GrayImage, x: usize, y: usize| f64::from(img.get_pixel(x as u32, y as u32).0[0]);
        let limit = 5.0 / ((w * h) as f64).sqrt();
        // Neighbours along a row (lags 1 to 4 share or straddle a 64-bit draw).
        for lag in 1..=4 {
            let pairs = (0..h).flat_map(|y| (0..w - lag).map(move |x| (x, y)));
            let r = correlation(pairs.map(|(x, y)| (px(&a, x, y), px(&a, x + lag, y))));
            assert!(r.abs() < limit, "lag {lag} along rows: {r}");
        }
        let pairs = (0..h - 1).flat_map(|y| (0..w).map(move |x| (x, y)));
        let r = correlation(pairs.map(|(x, y)| (px(&a, x, y), px(&a, x, y + 1))));
        assert!(r.abs() < limit, "down columns: {r}");
        let pairs = (0..h).flat_map(|y| (0..w).map(move |x| (x, y)));
        let r = correlation(pairs.map(|(x, y)| (px(&a, x, y), px(&b, x, y))));
        assert!(r.abs() < limit, "between successive images: {r}");
    }

    #[test]
    fn noise_rounds_and_clamps_at_black_and_white() {
        let sigma = 6.0;
        let n = (768 * 576) as f64;
        let black = flat_noise(2.0, sigma, 11);
        let zeros = black.iter().filter(|&&x| x == -2.0).count() as f64 / n;
        let expected = normal_cdf((0.5 - 2.0) / sigma);
        assert!(
            (zeros - expected).abs() < 0.003,
            "at 0: {zeros} vs {expected}"
        );
        assert!(black.iter().all(|&x| x >= -2.0));
        let white = flat_noise(253.0, sigma, 12);
        let full = white.iter().filter(|&&x| x == 2.0).count() as f64 / n;
        let expected = 1.0 - normal_cdf((254.5 - 253.0) / sigma);
        assert!(
            (full - expected).abs() < 0.003,
            "at 255: {full} vs {expected}"
        );
    }

    /// A triangle whose left edge runs down the whole image at slope 0.23
    /// px per row, the rest of it far off to the right.
    fn slanted_plate() -> (Plate, impl Fn(f64) -> f64) {
        let edge_x = |v: f64| 200.37 + 0.23 * (v + 100.0);
        let plate = Plate {
            corners: [
                on_plane(edge_x(-100.0), -100.0),
                on_plane(2000.0, 250.0),
                on_plane(edge_x(700.0), 700.0),
            ],
            thickness_mm: 1.0,
            grey: 255.0,
        };
        (plate, edge_x)
    }

    /// The edge's position in row `y` from grey levels (0 outside, 255 inside):
    /// the interior column `end` minus the coverage summed up to it.
    fn measured_edge(img: &GrayImage, y: u32, end: u32) -> f64 {
        let covered: f64 = (0..end)
            .map(|x| f64::from(img.get_pixel(x, y).0[0]) / 255.0)
            .sum();
        f64::from(end) - covered
    }

    #[test]
    fn triangle_edges_match_the_old_supersampling_and_the_geometry() {
        let cam = square_on_camera();
        let (plate, edge_x) = slanted_plate();
        let config = sharp();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let img = render(&cam, &[plate], 0.0, &config, &mut rng);
        // The renderer before the canvas and the near-edge tests: every
        // sub-pixel against every edge, through the same rules.
        let [a, b, c] = project_all(&cam, &plate).expect("in front");
        let orientation = (b - a).perp(&(c - a)).signum();
        let distance = |q: Point2<f64>| {
            [(a, b), (b, c), (c, a)]
                .iter()
                .map(|(s, e)| orientation * (e - s).perp(&(q - s)) / (e - s).norm())
                .fold(f64::INFINITY, f64::min)
        };
        let n = config.supersample;
        let step = 1.0 / f64::from(n);
        let (mut differ, mut worst, mut sum) = (0, 0.0_f64, 0.0);
        for y in 20..556 {
            for x in 0..768 {
                let (fx, fy) = (f64::from(x), f64::from(y));
                let d = distance(Point2::new(fx + 0.5, fy + 0.5));
                let coverage = if d > 1.0 {
                    1.0
                } else if d < -1.0 {
                    0.0
                } else {
                    let hits = (0..n * n)
                        .filter(|i| {
                            let s = Point2::new(
                                fx + (f64::from(i % n) + 0.5) * step,
                                fy + (f64::from(i / n) + 0.5) * step,
                            );
                            distance(s) > 0.0
                        })
                        .count();
                    hits as f64 / f64::from(n * n)
                };
                let old = ((255.0 * coverage) as f32).round() as u8;
                differ += usize::from(img.get_pixel(x, y).0[0] != old);
            }
            let y_mid = f64::from(y) + 0.5;
            let end = (edge_x(y_mid) + 20.0) as u32;
            let error = measured_edge(&img, y, end) - edge_x(y_mid);
            worst = worst.max(error.abs());
            sum += error;
        }
        assert_eq!(differ, 0, "pixels unlike the old renderer's");
        // 8 x 8 sub-pixels: each of a row's 8 sub-rows places the edge to 1/8
        // px; over many rows the errors average out.
        let mean = sum / 536.0;
        assert!(worst < 0.07, "worst row {worst} px");
        assert!(mean.abs() < 2e-3, "mean {mean} px");
    }

    #[test]
    fn solid_edges_match_the_geometry() {
        let cam = square_on_camera();
        let (plate, edge_x) = slanted_plate();
        let mut corners = plate.corners.to_vec();
        let face = |corners: &[Point3<f64>]| Face {
            corners: corners.to_vec(),
            grey: 255.0,
        };
        // Counter-clockwise seen from outside, i.e. facing the camera.
        if face(&corners).normal().dot(&(cam.centre - corners[0])) < 0.0 {
            corners.reverse();
        }
        let solid = Solid {
            faces: vec![face(&corners)],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let img = render_solids(&cam, &[solid], 0.0, &sharp(), &mut rng);
        let (mut worst, mut sum) = (0.0_f64, 0.0);
        for y in 20..556 {
            let y_mid = f64::from(y) + 0.5;
            let end = (edge_x(y_mid) + 20.0) as u32;
            let error = measured_edge(&img, y, end) - edge_x(y_mid);
            worst = worst.max(error.abs());
            sum += error;
        }
        // Exact areas: what is left is rounding to whole grey levels, at most
        // half a level (1/510 px) on each of the row's two edge pixels.
        assert!(worst < 0.004, "worst row {worst} px");
        assert!((sum / 536.0).abs() < 1e-3, "mean {} px", sum / 536.0);
    }

    #[test]
    fn the_canvas_blur_equals_a_whole_image_blur() {
        let (w, h) = (60, 40);
        let sigma = 1.3;
        let r = blur_radius(sigma);
        let background = 25.0f32;
        // Canvases in the middle and in a corner (where the image edge clamps).
        for (x0, y0, cw, ch) in [(20, 10, 25, 18), (0, 0, 17, 12), (40, 25, 20, 15)] {
            let mut image = vec![background; w * h];
            let mut canvas = vec![background; cw * ch];
            // Drawn pixels keep the blur radius from the canvas's inner sides.
            let (ix0, iy0) = (if x0 == 0 { 0 } else { r }, if y0 == 0 { 0 } else { r });
            let (ix1, iy1) = (
                cw - if x0 + cw == w { 0 } else { r },
                ch - if y0 + ch == h { 0 } else { r },
            );
            for y in iy0..iy1 {
                for x in ix0..ix1 {
                    let v = ((x * 37 + y * 91) % 200) as f32;
                    canvas[y * cw + x] = v;
                    image[(y0 + y) * w + x0 + x] = v;
                }
            }
            let (mut across, mut padded) = (Vec::new(), Vec::new());
            blur(&mut canvas, cw, sigma, &mut across, &mut padded);
            // Reference: per pixel, clamped to the whole image, rows then columns.
            let kernel: Vec<f64> = {
                let k: Vec<f64> = (0..=2 * r)
                    .map(|i| (-((i as f64 - r as f64).powi(2)) / (2.0 * sigma * sigma)).exp())
                    .collect();
                let sum: f64 = k.iter().sum();
                k.iter().map(|v| v / sum).collect()
            };
            let at = |img: &[f32], x: isize, y: isize| {
                f64::from(
                    img[y.clamp(0, h as isize - 1) as usize * w
                        + x.clamp(0, w as isize - 1) as usize],
                )
            };
            let rows: Vec<f32> = (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as isize, (i / w) as isize);
                    (0..=2 * r)
                        .map(|k| kernel[k] * at(&image, x + k as isize - r as isize, y))
                        .sum::<f64>() as f32
                })
                .collect();
            for y in 0..h {
                for x in 0..w {
                    let want: f64 = (0..=2 * r)
                        .map(|k| {
                            kernel[k] * at(&rows, x as isize, y as isize + k as isize - r as isize)
                        })
                        .sum();
                    let inside = (x0..x0 + cw).contains(&x) && (y0..y0 + ch).contains(&y);
                    let got = if inside {
                        f64::from(canvas[(y - y0) * cw + x - x0])
                    } else {
                        f64::from(background)
                    };
                    assert!(
                        (got - want).abs() < 1e-3,
                        "canvas at {x0},{y0}: ({x}, {y}) {got} vs {want}"
                    );
                }
            }
        }
    }

    /// A triangle-scene and a blocks-like scene, for the determinism tests.
    fn scenes() -> (Camera, Vec<Plate>, Vec<Solid>) {
        let aim = Point3::new(380.0, 0.0, 140.0);
        let cam = nominal_pair(&CamerasConfig::default(), aim)[0].clone();
        let plates = vec![
            Plate::vertical(Point3::new(380.0, 0.0, 150.0), 50.0, -50.0, 0.0, 3.0, 230.0),
            Plate::vertical(
                Point3::new(360.0, 60.0, 120.0),
                -60.0,
                40.0,
                0.3,
                3.0,
                200.0,
            ),
        ];
        let cube = super::super::blocks::Cuboid {
            centre: Point3::new(380.0, -40.0, 20.0),
            half: nalgebra::Vector3::new(20.0, 20.0, 20.0),
            yaw: 0.4,
        };
        (cam, plates, vec![cube.solid(220.0)])
    }

    #[test]
    fn rendering_is_deterministic_for_a_seed_on_any_thread() {
        let (cam, plates, solids) = scenes();
        let config = RenderConfig::default();
        let frames = |seed: u64| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            (
                render(&cam, &plates, 25.0, &config, &mut rng),
                render_solids(&cam, &solids, 25.0, &config, &mut rng),
                render(&cam, &plates[1..], 25.0, &config, &mut rng),
            )
        };
        let first = frames(5);
        assert_eq!(first, frames(5), "same seed, same thread");
        assert_ne!(first.0, frames(6).0, "another seed");
        // Other threads (fresh scratch buffers), two at once, after other
        // renders of other sizes: the same images.
        let (a, b) = std::thread::scope(|s| {
            let a = s.spawn(|| frames(5));
            let b = s.spawn(|| {
                let _ = frames(9);
                frames(5)
            });
            (a.join().expect("renders"), b.join().expect("renders"))
        });
        assert_eq!(first, a);
        assert_eq!(first, b);
    }

    #[test]
    fn a_kept_optical_image_renders_as_a_fresh_render_does() {
        let (cam, plates, solids) = scenes();
        let config = RenderConfig::default();
        let mut moved = cam.clone();
        moved.principal.x += 0.25;
        let mut kept = KeptOptical::default();
        let (mut a, mut b) = (
            rand_chacha::ChaCha8Rng::seed_from_u64(3),
            rand_chacha::ChaCha8Rng::seed_from_u64(3),
        );
        let under = Under::Flat(25.0);
        // The same scene again (kept), another plate set, a moved camera,
        // solids, and back: each the image a fresh render makes, with the
        // same noise draws.
        for (camera, shown) in [
            (&cam, Some(&plates[..])),
            (&cam, Some(&plates[..])),
            (&cam, Some(&plates[1..])),
            (&moved, Some(&plates[1..])),
            (&moved, None),
            (&moved, None),
            (&cam, Some(&plates[..])),
        ] {
            let (fresh, again) = match shown {
                Some(p) => (
                    render_over(camera, p, under, &config, &mut a),
                    kept.render(camera, Shown::Plates(p), under, &config, &mut b),
                ),
                None => (
                    render_solids_over(camera, &solids, under, &config, &mut a),
                    kept.render(camera, Shown::Solids(&solids), under, &config, &mut b),
                ),
            };
            assert_eq!(fresh, again);
        }
        // Under another background, after `forget`: drawn anew over it.
        kept.forget();
        let grey = Under::Flat(90.0);
        assert_eq!(
            render_over(&cam, &plates, grey, &config, &mut a),
            kept.render(&cam, Shown::Plates(&plates), grey, &config, &mut b)
        );
    }

    /// A small white triangle with a corner at `square_on_camera`'s pixel (u, v).
    fn tri(u: f64, v: f64) -> Plate {
        Plate {
            corners: [
                on_plane(u, v),
                on_plane(u + 40.0, v + 7.0),
                on_plane(u + 13.0, v + 35.0),
            ],
            thickness_mm: 1.0,
            grey: 230.0,
        }
    }

    #[test]
    fn objects_in_separate_canvas_parts_render_as_if_alone() {
        let cam = square_on_camera();
        // Far apart (own parts, one at the image's corner) and 7 px apart
        // (blur radius 3 each side: one merged part).
        let config = RenderConfig {
            noise_sigma: 0.0,
            ..RenderConfig::default()
        };
        for (a, b) in [
            (tri(0.2, 0.3), tri(500.5, 300.2)),
            (tri(100.5, 100.5), tri(147.5, 101.0)),
        ] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let mut alone = |plates: &[Plate]| render(&cam, plates, 25.0, &config, &mut rng);
            let (only_a, only_b, both) = (alone(&[a]), alone(&[b]), alone(&[a, b]));
            for ((pa, pb), p) in only_a.pixels().zip(only_b.pixels()).zip(both.pixels()) {
                let want = if pa.0[0] != 25 { pa } else { pb };
                assert_eq!(p, want);
            }
        }
    }

    #[test]
    fn over_a_layer_the_canvas_blur_has_no_seam() {
        let cam = square_on_camera();
        let (w, h) = (768, 576);
        let sigma = 1.3;
        // A 1-px checkerboard: reading a part's edge instead of the layer
        // beyond it would be off by tens of grey levels there.
        let pixels: Vec<f32> = (0..w * h)
            .map(|k| {
                if (k % w + k / w) % 2 == 0 {
                    50.0
                } else {
                    200.0
                }
            })
            .collect();
        let plates = [tri(0.2, 0.3), tri(300.5, 200.2), tri(330.0, 215.0)];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let blurred = RenderConfig {
            blur_sigma_px: sigma,
            noise_sigma: 0.0,
            ..RenderConfig::default()
        };
        let layer = Layer::new(w, pixels.clone(), sigma);
        let img = render_over(&cam, &plates, Under::Layer(&layer), &blurred, &mut rng);
        // Reference: the sharp composite (whole levels), blurred as one image.
        let unblurred = Layer::new(w, pixels, 0.0);
        let flat = render_over(&cam, &plates, Under::Layer(&unblurred), &sharp(), &mut rng);
        let mut whole: Vec<f32> = flat.as_raw().iter().map(|&v| f32::from(v)).collect();
        blur(&mut whole, w, sigma, &mut Vec::new(), &mut Vec::new());
        let worst = img
            .as_raw()
            .iter()
            .zip(&whole)
            .map(|(&a, &b)| (f32::from(a) - b).abs())
            .fold(0.0, f32::max);
        // The sharp composite was rounded to whole levels: half a level, plus rounding.
        assert!(worst <= 1.0, "worst pixel {worst} levels off");
        let plates_shown = img.as_raw().iter().filter(|&&v| v > 215).count();
        assert!(plates_shown > 500, "{plates_shown} plate pixels");
    }
}
