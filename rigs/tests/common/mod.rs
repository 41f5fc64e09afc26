//! Helpers shared by the rigs crate's integration tests.

use uvs_rigs::SimConfig;
use uvs_rigs::sim::blocks::BlocksConfig;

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
