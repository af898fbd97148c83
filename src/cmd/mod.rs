pub mod bench;
pub mod demo;
pub mod eval;
pub mod poses;
pub mod publish;
pub mod recall;
pub mod register;
pub mod replay;
pub mod simulate;
pub mod track;

use std::path::{Path, PathBuf};

use houghlo::sim::{ScenePreset, SimConfig, SimSpec};

/// The simulated drive described by the route options shared by `demo` and `bench --sim`:
/// a KITTI ground-truth file (with its calib) or the built-in route, a scene preset, a seed,
/// and the window `start`, `frames`, `step`.
pub fn sim_spec(
    trajectory: Option<&Path>,
    calib: Option<PathBuf>,
    preset: ScenePreset,
    seed: u64,
    start: usize,
    frames: usize,
    step: u64,
) -> SimSpec {
    let mut spec = match trajectory {
        Some(t) => SimSpec::kitti(t, calib),
        None => SimSpec::default(),
    };
    spec.config = SimConfig::preset(preset);
    spec.seed = seed;
    spec.start = start;
    spec.frames = Some(frames);
    spec.step = step as usize;
    spec
}
