//! `uvs vision`: uvs's own feature extractor run on frames that
//! `uvs frames` exported, each image searched afresh (as a first frame is),
//! timed and scored against the true tips in `frames.json`. The peer
//! benchmark (`peers/`) runs OpenCV's pipeline on the same files and reads
//! this module's `uvs-vision.json` beside its own figures.

use crate::config::ExperimentConfig;
use crate::frames::{FrameRecord, Tips};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;
use uvs_vision::{HAND_TIP, Observation, TARGET_TIP};

/// One tip of one image: where it was found, and how far from the truth.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TipScore {
    /// Where the extractor put it (`null`: not found).
    pub found: Option<[f64; 2]>,
    /// Distance from the true position, px (`null`: not found, or no truth).
    pub error_px: Option<f64>,
    /// The extractor's own standard deviation of x and y, px.
    pub sigma_px: Option<[f64; 2]>,
}

/// One image's result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ImageScore {
    /// The image file, relative to `frames.json`.
    pub image: String,
    /// The trial it was exported from.
    pub trial: usize,
    /// The hand's tip.
    pub hand: TipScore,
    /// The target's tip.
    pub target: TipScore,
    /// Why the extractor found nothing (`null`: it found both).
    pub error: Option<String>,
    /// The fastest of the timed runs of the extraction alone (the PNG is
    /// decoded before), ms.
    pub time_ms: f64,
}

/// The whole set's figures.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ScoreSummary {
    /// Images scored.
    pub images: usize,
    /// Images in which both tips were found.
    pub both_found: usize,
    /// RMS distance from the truth over every tip found, px.
    pub tip_rms_px: f64,
    /// The largest distance from the truth of a tip found, px.
    pub tip_max_px: f64,
    /// Median time of one image's extraction, ms (one thread).
    pub median_time_ms: f64,
    /// Mean time of one image's extraction, ms (one thread).
    pub mean_time_ms: f64,
    /// How many timed runs each image had (the fastest counts).
    pub repeats: usize,
}

/// What `uvs vision` wrote: the summary and every image's result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Scored {
    /// The figures over all images.
    pub summary: ScoreSummary,
    /// One entry per image, in `frames.json`'s order, left before right.
    pub frames: Vec<ImageScore>,
}

/// What can stop the scoring.
#[derive(Debug, Error)]
pub enum ScoreError {
    /// A file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// `frames.json` is not what `uvs frames` writes.
    #[error("{path}: line {line}, column {column}: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column of the error.
        column: usize,
        /// What was wrong.
        message: String,
    },
    /// An image could not be decoded.
    #[error("decoding {path}: {source}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Why.
        source: image::ImageError,
    },
    /// The config's extractor could not be built.
    #[error("{0}")]
    Vision(String),
    /// The result could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Runs the extractor of `config.vision` on every image listed in
/// `dir/frames.json`, `repeats` times each (at least once; the fastest run
/// is the image's time), and writes the results to `dir/uvs-vision.json`.
pub fn score(config: &ExperimentConfig, dir: &Path, repeats: usize) -> Result<Scored, ScoreError> {
    let path = dir.join("frames.json");
    let text = std::fs::read_to_string(&path).map_err(|source| ScoreError::Read {
        path: path.clone(),
        source,
    })?;
    let records: Vec<FrameRecord> = serde_json::from_str(&text).map_err(|e| ScoreError::Json {
        path: path.clone(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
    let mut extractor = crate::registry::extractor(&config.vision)
        .map_err(|e| ScoreError::Vision(e.to_string()))?;
    let repeats = repeats.max(1);
    let mut frames = Vec::with_capacity(2 * records.len());
    for record in &records {
        for (name, truth) in record.images.iter().zip([&record.left, &record.right]) {
            let file = dir.join(name);
            let image = image::open(&file)
                .map_err(|source| ScoreError::Decode {
                    path: file.clone(),
                    source,
                })?
                .to_luma8();
            let mut best = f64::INFINITY;
            let mut result = None;
            for _ in 0..repeats {
                extractor.forget();
                let start = Instant::now();
                let obs = extractor.extract(&image);
                best = best.min(start.elapsed().as_secs_f64() * 1e3);
                result = Some(obs);
            }
            let result = result.expect("at least one run");
            frames.push(image_score(name, record.trial, truth, &result, best));
        }
    }
    let scored = Scored {
        summary: summarise(&frames, repeats),
        frames,
    };
    let out = dir.join("uvs-vision.json");
    let text = serde_json::to_string_pretty(&scored).expect("scores serialise");
    std::fs::write(&out, text).map_err(|source| ScoreError::Write { path: out, source })?;
    Ok(scored)
}

fn image_score(
    image: &str,
    trial: usize,
    truth: &Tips,
    result: &Result<Observation, uvs_vision::VisionError>,
    time_ms: f64,
) -> ImageScore {
    let tip = |name: &str, truth: Option<[f64; 2]>| {
        let point = result.as_ref().ok().and_then(|o| o.point(name));
        let found = point.map(|p| [p.position.x, p.position.y]);
        TipScore {
            found,
            error_px: found
                .zip(truth)
                .map(|(f, t)| (f[0] - t[0]).hypot(f[1] - t[1])),
            sigma_px: point.and_then(|p| p.sigma_px),
        }
    };
    ImageScore {
        image: image.to_string(),
        trial,
        hand: tip(HAND_TIP, truth.hand),
        target: tip(TARGET_TIP, truth.target),
        error: result.as_ref().err().map(ToString::to_string),
        time_ms,
    }
}

fn summarise(frames: &[ImageScore], repeats: usize) -> ScoreSummary {
    let errors: Vec<f64> = frames
        .iter()
        .flat_map(|f| [f.hand.error_px, f.target.error_px])
        .flatten()
        .collect();
    let mut times: Vec<f64> = frames.iter().map(|f| f.time_ms).collect();
    times.sort_by(f64::total_cmp);
    let n = errors.len().max(1) as f64;
    ScoreSummary {
        images: frames.len(),
        both_found: frames
            .iter()
            .filter(|f| f.hand.found.is_some() && f.target.found.is_some())
            .count(),
        tip_rms_px: (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
        tip_max_px: errors.iter().copied().fold(0.0, f64::max),
        median_time_ms: times.get(times.len() / 2).copied().unwrap_or(f64::NAN),
        mean_time_ms: times.iter().sum::<f64>() / times.len().max(1) as f64,
        repeats,
    }
}
