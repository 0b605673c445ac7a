//! Progress of a reconstruction as it runs: which stage, how far, and the
//! model as it grows. Front ends (the page's worker, the CLI's progress
//! bars) implement [`Observer`]; the pipeline and the mapper call it from the
//! thread that runs them, so an observer needs no locking.

use crate::geometry::Reconstruction;

/// The pipeline's stages, in the order they run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    Features,
    Matching,
    Verification,
    Registration,
    BundleAdjustment,
}

impl Stage {
    pub const ALL: [Stage; 5] =
        [Stage::Features, Stage::Matching, Stage::Verification, Stage::Registration, Stage::BundleAdjustment];

    /// A stable lower-case name (used in events and report.json).
    pub fn name(&self) -> &'static str {
        match self {
            Stage::Features => "features",
            Stage::Matching => "matching",
            Stage::Verification => "verification",
            Stage::Registration => "registration",
            Stage::BundleAdjustment => "bundle-adjustment",
        }
    }
}

/// Hears progress. Every method has a do-nothing default.
pub trait Observer {
    /// Progress within a stage: `done` of `total` units (images, pairs, registered images...).
    fn stage(&mut self, _stage: Stage, _done: usize, _total: usize) {}
    /// The current model after each image registers (and after each global BA). Cheap borrow:
    /// it holds only the registered images.
    fn model(&mut self, _model: &Reconstruction) {}
    /// A new model starts (index 0 first; later ones when the images split into groups).
    /// The models already finished are final; the next [`Observer::model`] calls describe the new one.
    fn new_model(&mut self, _index: usize) {}
}

impl Observer for () {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_names_are_the_documented_ones() {
        let names: Vec<&str> = Stage::ALL.iter().map(|s| s.name()).collect();
        assert_eq!(names, ["features", "matching", "verification", "registration", "bundle-adjustment"]);
    }
}
