//! Where the real rig's stereo images come from: a [`CameraSource`].
//!
//! Two sources: an image sequence (two folders of PNGs, replayed in name order)
//! and raw 8-bit grey frames piped from child processes (e.g. ffmpeg).

use crate::{RigError, StereoFrame};
use image::GrayImage;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// Anything that captures a stereo pair.
pub trait CameraSource: Send {
    /// Capture both images of one instant.
    fn capture(&mut self) -> Result<StereoFrame, RigError>;
}

fn device(msg: String) -> RigError {
    RigError::Device(msg)
}

/// PNGs from two folders, left and right, paired in name order.
#[derive(Debug, Clone)]
pub struct ImageSequence {
    left: Vec<PathBuf>,
    right: Vec<PathBuf>,
    next: usize,
    repeat: bool,
}

fn pngs(dir: &Path) -> Result<Vec<PathBuf>, RigError> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| device(format!("cannot list images in {}: {e}", dir.display())))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    files.sort();
    Ok(files)
}

impl ImageSequence {
    /// The PNGs of two folders; both must hold the same, non-zero number.
    pub fn open(left_dir: &Path, right_dir: &Path) -> Result<Self, RigError> {
        let (left, right) = (pngs(left_dir)?, pngs(right_dir)?);
        if left.is_empty() || left.len() != right.len() {
            return Err(device(format!(
                "image sequence: {} holds {} PNGs, {} holds {}; need the same number, at least one",
                left_dir.display(),
                left.len(),
                right_dir.display(),
                right.len()
            )));
        }
        Ok(Self {
            left,
            right,
            next: 0,
            repeat: false,
        })
    }

    /// Start again from the first pair after the last (default: an error).
    pub fn repeat(mut self, repeat: bool) -> Self {
        self.repeat = repeat;
        self
    }

    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.left.len()
    }

    /// Whether there are no pairs (never, once opened).
    pub fn is_empty(&self) -> bool {
        self.left.is_empty()
    }
}

fn load(path: &Path) -> Result<GrayImage, RigError> {
    image::open(path)
        .map(|i| i.to_luma8())
        .map_err(|e| device(format!("cannot read {}: {e}", path.display())))
}

impl CameraSource for ImageSequence {
    fn capture(&mut self) -> Result<StereoFrame, RigError> {
        if self.next >= self.left.len() {
            if !self.repeat {
                return Err(device(format!(
                    "image sequence: all {} pairs used",
                    self.left.len()
                )));
            }
            self.next = 0;
        }
        let i = self.next;
        self.next += 1;
        Ok(StereoFrame {
            left: load(&self.left[i])?,
            right: load(&self.right[i])?,
        })
    }
}

/// The most pixels a raw frame may have (64 Mpx, 64 MB a camera): a size
/// beyond it is a typo, not a servo camera, and is refused before anything
/// is allocated for it.
pub const MAX_FRAME_PIXELS: u64 = 1 << 26;

/// Why a `width x height` raw frame is refused, if it is: more than
/// [`MAX_FRAME_PIXELS`] pixels. Checked at config load and before each read.
pub fn frame_too_large(width: u32, height: u32) -> Option<String> {
    let pixels = u64::from(width) * u64::from(height);
    (pixels > MAX_FRAME_PIXELS).then(|| {
        format!("a {width}x{height} frame is {pixels} pixels, more than {MAX_FRAME_PIXELS}")
    })
}

/// Raw `width * height` grey bytes per frame, from one stream per camera.
pub struct RawPipe {
    left: Box<dyn Read + Send>,
    right: Box<dyn Read + Send>,
    width: u32,
    height: u32,
    children: Vec<Child>,
}

impl RawPipe {
    /// Read frames from two streams (any `Read`, e.g. files or sockets).
    pub fn from_readers(
        left: Box<dyn Read + Send>,
        right: Box<dyn Read + Send>,
        width: u32,
        height: u32,
    ) -> Self {
        Self {
            left,
            right,
            width,
            height,
            children: Vec::new(),
        }
    }

    /// Start two child processes and read each one's stdout, e.g.
    /// `ffmpeg -f lavfi -i testsrc=size=64x48 -pix_fmt gray -f rawvideo -`.
    pub fn spawn(
        mut left: Command,
        mut right: Command,
        width: u32,
        height: u32,
    ) -> Result<Self, RigError> {
        let mut children = Vec::new();
        let mut outs = Vec::new();
        for cmd in [&mut left, &mut right] {
            let mut child = cmd
                .stdout(Stdio::piped())
                .stdin(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .map_err(|e| device(format!("cannot start camera process {cmd:?}: {e}")))?;
            let out = child
                .stdout
                .take()
                .ok_or_else(|| device(format!("camera process {cmd:?} has no stdout")))?;
            outs.push(out);
            children.push(child);
        }
        let right_out = outs.pop();
        let left_out = outs.pop();
        let (Some(l), Some(r)) = (left_out, right_out) else {
            return Err(device("camera processes: missing output".into()));
        };
        let mut pipe = Self::from_readers(Box::new(l), Box::new(r), width, height);
        pipe.children = children;
        Ok(pipe)
    }
}

fn read_frame(
    from: &mut dyn Read,
    side: &str,
    width: u32,
    height: u32,
) -> Result<GrayImage, RigError> {
    if let Some(why) = frame_too_large(width, height) {
        return Err(device(format!("{side} camera: {why}")));
    }
    let mut buf = vec![0u8; width as usize * height as usize];
    from.read_exact(&mut buf).map_err(|e| {
        device(format!(
            "{side} camera stream: no full {width}x{height} frame: {e}"
        ))
    })?;
    GrayImage::from_raw(width, height, buf)
        .ok_or_else(|| device(format!("{side} camera: bad frame size")))
}

impl CameraSource for RawPipe {
    fn capture(&mut self) -> Result<StereoFrame, RigError> {
        Ok(StereoFrame {
            left: read_frame(self.left.as_mut(), "left", self.width, self.height)?,
            right: read_frame(self.right.as_mut(), "right", self.width, self.height)?,
        })
    }
}

impl Drop for RawPipe {
    fn drop(&mut self) {
        // The children may stream forever: end them, then reap them.
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_pipe_reads_whole_frames_from_readers() {
        let left: Vec<u8> = (0..24).collect();
        let right = vec![7u8; 24];
        let mut pipe = RawPipe::from_readers(
            Box::new(std::io::Cursor::new(left)),
            Box::new(std::io::Cursor::new(right)),
            4,
            3,
        );
        let f = pipe.capture().expect("first frame");
        assert_eq!(f.left.get_pixel(1, 0).0, [1]);
        assert_eq!(f.right.get_pixel(3, 2).0, [7]);
        let g = pipe.capture().expect("second frame");
        assert_eq!(g.left.get_pixel(0, 0).0, [12]);
        assert!(pipe.capture().is_err(), "the streams are used up");
    }

    #[test]
    fn a_frame_size_beyond_the_bound_is_refused_before_it_is_allocated() {
        let empty = || Box::new(std::io::Cursor::new(Vec::new()));
        let mut pipe = RawPipe::from_readers(empty(), empty(), u32::MAX, u32::MAX);
        let err = pipe.capture().expect_err("too large").to_string();
        assert!(err.contains("more than 67108864"), "{err}");
    }
}
