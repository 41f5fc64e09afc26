//! Config -> components. The one place that maps a `kind` to an implementation:
//! adding an estimator or a law adds one match arm here and one config variant.

use crate::config::{
    EstimatorConfig, ExperimentConfig, GroupConfig, LawConfig, TaskConfig, VisionConfig,
};
use crate::tasks::{AlignTriangles, Task};
use uvs_controllers::{Decoupled, ServoLaw};
use uvs_estimators::{Broyden, JacobianEstimator, Kalman, Rls, ThreeProbe};
use uvs_vision::{FeatureExtractor, TriangleTipExtractor};

/// Build the estimator a group names.
pub fn estimator(config: &EstimatorConfig) -> Box<dyn JacobianEstimator> {
    match config {
        EstimatorConfig::ThreeProbe(_) => Box::new(ThreeProbe::new()),
        EstimatorConfig::Broyden(p) => Box::new(Broyden::new(p.clone())),
        EstimatorConfig::Rls(p) => Box::new(Rls::new(p.clone())),
        EstimatorConfig::Kalman(p) => Box::new(Kalman::new(p.clone())),
    }
}

/// Build the law a group names.
pub fn law(config: &LawConfig) -> Box<dyn ServoLaw> {
    match config {
        LawConfig::Decoupled(p) => Box::new(Decoupled::new(p.clone())),
    }
}

/// Build one feature extractor (one per camera).
pub fn extractor(config: &VisionConfig) -> Box<dyn FeatureExtractor> {
    match config {
        VisionConfig::TriangleTips(p) => Box::new(TriangleTipExtractor::new(p.clone())),
    }
}

/// Build the task for one group, with its estimator and law.
pub fn task(config: &ExperimentConfig, group: &GroupConfig) -> Box<dyn Task> {
    match &config.task {
        TaskConfig::AlignTriangles(p) => Box::new(AlignTriangles::new(
            p.clone(),
            estimator(&group.estimator),
            law(&group.law),
        )),
    }
}
