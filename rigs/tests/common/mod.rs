//! Helpers shared by the rigs crate's integration tests.

// Each test file uses some of these, never all.
#![allow(dead_code)]

use uvs_rigs::rtx::CameraSource;
use uvs_rigs::sim::blocks::BlocksConfig;
use uvs_rigs::{RigError, SimConfig, StereoFrame};

/// A camera that returns flat grey images (the serial rig's tests look at
/// the arm, not the pictures).
pub struct Flat;

impl CameraSource for Flat {
    fn capture(&mut self) -> Result<StereoFrame, RigError> {
        let img = image::GrayImage::from_pixel(8, 6, image::Luma([90]));
        Ok(StereoFrame {
            left: img.clone(),
            right: img,
        })
    }
}

/// The default stacking scene: three cubes, the wrist yaw as a fourth motor.
pub fn blocks_config() -> SimConfig {
    SimConfig {
        motors: ["shoulder", "elbow", "zed", "yaw"]
            .map(String::from)
            .to_vec(),
        blocks: Some(BlocksConfig::default()),
        ..SimConfig::default()
    }
}
