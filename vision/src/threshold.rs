//! Grey-level histogram and Otsu threshold.
//!
//! `imageproc::contrast::otsu_level` computes the same level (a unit test
//! checks it) at about the same cost (0.24 ms against our 0.18 ms for
//! histogram + level on a 768 x 576 frame in release, `examples/timing.rs`).
//! We keep our own because we also need the two class means (background and
//! foreground grey levels) from the same histogram, and a histogram of a
//! region of interest rather than of the whole image.

use crate::blobs::Rect;
use image::GrayImage;

/// Grey levels that separate the foreground triangles from the background.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Levels {
    /// Binarisation level: a pixel is foreground when its grey value is `> threshold`.
    pub threshold: u8,
    /// Mean grey value of the pixels `<= threshold`.
    pub background: f64,
    /// Mean grey value of the pixels `> threshold`.
    pub foreground: f64,
}

impl Levels {
    /// Foreground minus background mean.
    pub fn contrast(&self) -> f64 {
        self.foreground - self.background
    }
}

/// Histogram of the 256 grey levels of `image`.
///
/// Reads the raw buffer with four counter tables to break the store-to-load
/// dependency of equal neighbouring pixels (dark background everywhere).
pub fn histogram(image: &GrayImage) -> [u32; 256] {
    histogram_in(image, Rect::full(image.width(), image.height()))
}

/// Histogram of the pixels of `image` inside `rect` (clipped to the image).
pub fn histogram_in(image: &GrayImage, rect: Rect) -> [u32; 256] {
    let (w, h) = image.dimensions();
    let (x0, x1) = (rect.x0.min(w) as usize, rect.x1.min(w) as usize);
    let (y0, y1) = (rect.y0.min(h) as usize, rect.y1.min(h) as usize);
    let mut tables = [[0u32; 256]; 4];
    let raw = image.as_raw();
    let stride = w as usize;
    if x0 < x1 {
        for y in y0..y1 {
            let row = &raw[y * stride + x0..y * stride + x1];
            let mut chunks = row.chunks_exact(4);
            for c in &mut chunks {
                tables[0][usize::from(c[0])] += 1;
                tables[1][usize::from(c[1])] += 1;
                tables[2][usize::from(c[2])] += 1;
                tables[3][usize::from(c[3])] += 1;
            }
            for &p in chunks.remainder() {
                tables[0][usize::from(p)] += 1;
            }
        }
    }
    let mut hist = [0u32; 256];
    for (g, h) in hist.iter_mut().enumerate() {
        *h = tables[0][g] + tables[1][g] + tables[2][g] + tables[3][g];
    }
    hist
}

/// Otsu level of a histogram: the `t` maximising the between-class variance of
/// the classes `<= t` and `> t`. Returns `None` when the histogram has fewer
/// than two occupied grey levels.
pub fn otsu_level(hist: &[u32; 256]) -> Option<u8> {
    let total: f64 = hist.iter().map(|&h| f64::from(h)).sum();
    let total_sum: f64 = hist
        .iter()
        .enumerate()
        .map(|(g, &h)| g as f64 * f64::from(h))
        .sum();
    let mut w0 = 0.0;
    let mut sum0 = 0.0;
    let mut best: Option<(f64, u8)> = None;
    for (g, &h) in hist.iter().enumerate() {
        w0 += f64::from(h);
        sum0 += g as f64 * f64::from(h);
        let w1 = total - w0;
        if w0 == 0.0 {
            continue;
        }
        if w1 == 0.0 {
            break;
        }
        let m0 = sum0 / w0;
        let m1 = (total_sum - sum0) / w1;
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if best.is_none_or(|(b, _)| between > b) {
            best = Some((between, g as u8));
        }
    }
    best.map(|(_, t)| t)
}

/// Mean grey values of the classes `<= t` and `> t` (`None` if a class is empty).
pub fn class_means(hist: &[u32; 256], t: u8) -> Option<(f64, f64)> {
    let (mut w0, mut s0, mut w1, mut s1) = (0.0, 0.0, 0.0, 0.0);
    for (g, &h) in hist.iter().enumerate() {
        let h = f64::from(h);
        if g <= usize::from(t) {
            w0 += h;
            s0 += g as f64 * h;
        } else {
            w1 += h;
            s1 += g as f64 * h;
        }
    }
    (w0 > 0.0 && w1 > 0.0).then(|| (s0 / w0, s1 / w1))
}

/// Binarisation levels of the pixels of `image` inside `rect`: Otsu (or
/// `fixed`) threshold and class means. `None` if there is a single grey level
/// (or the fixed level leaves a class empty).
pub fn levels(image: &GrayImage, rect: Rect, fixed: Option<u8>) -> Option<Levels> {
    let hist = histogram_in(image, rect);
    let threshold = match fixed {
        Some(t) => t,
        None => otsu_level(&hist)?,
    };
    let (background, foreground) = class_means(&hist, threshold)?;
    Some(Levels {
        threshold,
        background,
        foreground,
    })
}

/// The background grey level of a region and the noise on it, read from its
/// histogram: the most common level (the background covers most of any
/// searched region) and the spread of the levels below it, which no bright
/// object reaches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Background {
    /// The most common grey level (the histogram smoothed over 5 levels).
    pub level: f64,
    /// Robust standard deviation of the background, from the darker half of
    /// its distribution; at least 0.5 (the quantisation of 8-bit levels).
    pub noise_sigma: f64,
}

/// Fraction of a normal distribution within one standard deviation of its mean.
const ONE_SIGMA_MASS: f64 = 0.682_689_5;

/// The background of a histogram (`None` for an empty one).
pub fn background(hist: &[u32; 256]) -> Option<Background> {
    let smooth = |g: usize| -> u64 {
        (g.saturating_sub(2)..=(g + 2).min(255))
            .map(|k| u64::from(hist[k]))
            .sum()
    };
    let coarse = (0..256).max_by_key(|&g| (smooth(g), std::cmp::Reverse(g)))?;
    if smooth(coarse) == 0 {
        return None;
    }
    // The most common single level near the smoothed peak.
    let mode = (coarse.saturating_sub(2)..=(coarse + 2).min(255))
        .max_by_key(|&g| (hist[g], std::cmp::Reverse(g)))?;
    // Half of the mode's own bin belongs to the darker half.
    let below: f64 =
        hist[..mode].iter().map(|&h| f64::from(h)).sum::<f64>() + 0.5 * f64::from(hist[mode]);
    let want = ONE_SIGMA_MASS * below;
    let mut acc = 0.5 * f64::from(hist[mode]);
    let mut sigma = 0.0;
    for g in (0..mode).rev() {
        if acc >= want {
            break;
        }
        let h = f64::from(hist[g]);
        // Interpolate inside bin g: its mass spreads over [g - 0.5, g + 0.5].
        let need = want - acc;
        if h >= need {
            sigma = (mode - g) as f64 - 0.5 + need / h;
            break;
        }
        acc += h;
        sigma = (mode - g) as f64 + 0.5;
    }
    Some(Background {
        level: mode as f64,
        noise_sigma: sigma.max(0.5),
    })
}

/// Detection levels of a region whose objects are brighter than its
/// background: the background and its noise ([`background`]), the level
/// `threshold` = background + the larger of `sigmas` noise sigmas and half of
/// `min_contrast` (so noise alone rarely reaches it), and as foreground the
/// median of the pixels above it (the background when there are none).
pub fn detection_levels(
    hist: &[u32; 256],
    sigmas: f64,
    min_contrast: f64,
) -> Option<(Levels, Background)> {
    let bg = background(hist)?;
    let above = (sigmas * bg.noise_sigma).max(0.5 * min_contrast);
    let threshold = (bg.level + above).round().clamp(0.0, 254.0) as u8;
    let foreground = quantile_above(hist, threshold, 0.5).unwrap_or(bg.level);
    Some((
        Levels {
            threshold,
            background: bg.level,
            foreground,
        },
        bg,
    ))
}

/// The grey level below which `fraction` of the histogram's pixels `> above` lie
/// (`None` if no pixel is brighter than `above`).
pub fn quantile_above(hist: &[u32; 256], above: u8, fraction: f64) -> Option<f64> {
    let start = usize::from(above) + 1;
    let total: u64 = hist[start..].iter().map(|&h| u64::from(h)).sum();
    if total == 0 {
        return None;
    }
    let want = fraction.clamp(0.0, 1.0) * total as f64;
    let mut acc = 0.0;
    for (g, &h) in hist.iter().enumerate().skip(start) {
        acc += f64::from(h);
        if acc >= want {
            return Some(g as f64);
        }
    }
    Some(255.0)
}

/// Pixels sampled by [`pixel_noise`]: every this many rows and columns.
const NOISE_SAMPLE_STEP: u32 = 2;

/// The standard deviation of the pixel-to-pixel sensor noise in `rect`
/// (grey levels), by Immerkaer's Laplacian-difference estimator (Fast Noise
/// Variance Estimation, CVIU 1996) with the median of the absolute
/// responses instead of their mean, so that edges and corners do not count.
/// Unlike the background histogram's spread it ignores a textured or
/// shaded background's slow variation: the mask cancels anything locally
/// linear. `None` when `rect` (clipped to the image) is under 3 x 3
/// pixels. Hand-written: the image crates at hand have no noise estimator,
/// and this one is a few lines on a sparse grid (1 pixel in 4).
pub fn pixel_noise(image: &GrayImage, rect: Rect) -> Option<f64> {
    let (w, h) = image.dimensions();
    let (x0, y0) = (rect.x0 + 1, rect.y0 + 1);
    let (x1, y1) = (
        rect.x1.min(w).checked_sub(1)?,
        rect.y1.min(h).checked_sub(1)?,
    );
    if x0 >= x1 || y0 >= y1 {
        return None;
    }
    // Counts of |response|, which is at most 16 x 255.
    let mut counts = vec![0u32; 16 * 255 + 1];
    // Rows as slices: no bounds check per pixel (the rect is inside).
    let (raw, stride) = (image.as_raw(), w as usize);
    let mut n = 0u32;
    for y in (y0 as usize..y1 as usize).step_by(NOISE_SAMPLE_STEP as usize) {
        let (up, row, down) = (
            &raw[(y - 1) * stride..y * stride],
            &raw[y * stride..(y + 1) * stride],
            &raw[(y + 1) * stride..(y + 2) * stride],
        );
        let g = |r: &[u8], x: usize| i32::from(r[x]);
        for x in (x0 as usize..x1 as usize).step_by(NOISE_SAMPLE_STEP as usize) {
            let corners = g(up, x - 1) + g(up, x + 1) + g(down, x - 1) + g(down, x + 1);
            let sides = g(up, x) + g(row, x - 1) + g(row, x + 1) + g(down, x);
            let r = corners - 2 * sides + 4 * g(row, x);
            counts[r.unsigned_abs() as usize] += 1;
            n += 1;
        }
    }
    // The median, interpolated inside its bin: |response| = k stands for
    // the interval [k - 0.5, k + 0.5] ([0, 0.5] for 0).
    let half = 0.5 * f64::from(n);
    let mut below = 0.0;
    let mut median = None;
    for (k, &c) in counts.iter().enumerate() {
        let c = f64::from(c);
        if below + c >= half && c > 0.0 {
            let (lo, width) = if k == 0 {
                (0.0, 0.5)
            } else {
                (k as f64 - 0.5, 1.0)
            };
            median = Some(lo + width * (half - below) / c);
            break;
        }
        below += c;
    }
    // The mask's weights have a sum of squares of 36: on white noise of
    // sigma s the response is normal with sigma 6 s, whose median absolute
    // value is 0.6745 x 6 s.
    Some(median? / (0.674_49 * 6.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    fn pseudo_random_image(seed: u32) -> GrayImage {
        let mut state = seed;
        GrayImage::from_fn(61, 37, |_, _| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let r = (state >> 24) as u8;
            // Bimodal: mostly dark, some bright.
            Luma([if r < 200 { 20 + r / 16 } else { 180 + r / 8 }])
        })
    }

    /// Uniform numbers in (0, 1) from a fixed 64-bit LCG seeded with `seed`.
    fn uniform_from(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
    }

    #[test]
    fn pixel_noise_ignores_shading_and_texture_but_not_noise() {
        // Gaussian noise of sigma 3 (Box-Muller from a fixed LCG) on a
        // background shaded across the frame and with slow texture of
        // +-20 levels, and a bright square: the histogram's spread sees
        // the texture, the pixel noise only the noise.
        let mut uniform = uniform_from(11);
        let (w, h) = (200u32, 150u32);
        let img = GrayImage::from_fn(w, h, |x, y| {
            let (u, v) = (f64::from(x), f64::from(y));
            let base = if (60..120).contains(&x) && (40..100).contains(&y) {
                200.0
            } else {
                50.0 + 0.2 * u + 20.0 * (u / 17.0).sin() * (v / 23.0).cos()
            };
            let z = (-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos();
            Luma([(base + 3.0 * z).round().clamp(0.0, 255.0) as u8])
        });
        let rect = Rect::full(w, h);
        let noise = pixel_noise(&img, rect).expect("big enough");
        assert!((noise - 3.0).abs() < 0.3, "pixel noise {noise}");
        let spread = background(&histogram_in(&img, rect))
            .expect("background")
            .noise_sigma;
        assert!(
            spread > 2.0 * noise,
            "histogram spread {spread} against {noise}"
        );
        assert_eq!(
            pixel_noise(
                &img,
                Rect {
                    x0: 5,
                    y0: 5,
                    x1: 7,
                    y1: 90
                }
            ),
            None
        );
    }

    #[test]
    fn otsu_matches_imageproc() {
        for seed in 0..20 {
            let img = pseudo_random_image(seed);
            let ours = otsu_level(&histogram(&img));
            assert_eq!(
                ours,
                Some(imageproc::contrast::otsu_level(&img)),
                "seed {seed}"
            );
        }
    }

    #[test]
    fn histogram_counts_every_pixel() {
        let img = pseudo_random_image(3);
        let h = histogram(&img);
        assert_eq!(h.iter().sum::<u32>(), 61 * 37);
        let direct = img.pixels().filter(|p| p.0[0] == 20).count() as u32;
        assert_eq!(h[20], direct);
    }

    #[test]
    fn background_level_and_noise_of_a_noisy_frame() {
        // A background of 60 with Gaussian noise of sigma 4 (Box-Muller from a
        // fixed LCG), 3 % of the pixels a bright object at 200.
        let mut uniform = uniform_from(7);
        for sigma in [1.0, 4.0, 6.0] {
            let img = GrayImage::from_fn(200, 150, |x, y| {
                let n = (-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos();
                let base = if x < 30 && y < 30 { 200.0 } else { 60.0 };
                Luma([(base + sigma * n).round().clamp(0.0, 255.0) as u8])
            });
            let bg = background(&histogram(&img)).expect("background");
            assert!(
                (bg.level - 60.0).abs() <= 1.0,
                "sigma {sigma}: level {}",
                bg.level
            );
            assert!(
                (bg.noise_sigma - sigma).abs() < 0.15 * sigma + 0.1,
                "sigma {sigma}: noise {}",
                bg.noise_sigma
            );
            let fg =
                quantile_above(&histogram(&img), (60.0 + 6.0 * sigma) as u8, 0.5).expect("bright");
            assert!((fg - 200.0).abs() <= 2.0, "{fg}");
        }
        let flat = GrayImage::from_pixel(10, 10, Luma([25]));
        let bg = background(&histogram(&flat)).expect("flat");
        assert_eq!((bg.level, bg.noise_sigma), (25.0, 0.5));
        assert_eq!(quantile_above(&histogram(&flat), 25, 0.5), None);
    }

    #[test]
    fn levels_of_two_level_image() {
        let img = GrayImage::from_fn(10, 10, |x, _| Luma([if x < 7 { 25 } else { 230 }]));
        let l = levels(&img, Rect::full(10, 10), None).expect("two levels");
        assert!((25..230).contains(&l.threshold));
        assert_eq!(l.background, 25.0);
        assert_eq!(l.foreground, 230.0);
        let flat = GrayImage::from_pixel(10, 10, Luma([25]));
        assert_eq!(levels(&flat, Rect::full(10, 10), None), None);
        let left = levels(
            &img,
            Rect {
                x0: 0,
                y0: 0,
                x1: 7,
                y1: 10,
            },
            None,
        );
        assert_eq!(left, None, "left part is flat");
    }
}
