pub mod args;
pub mod bench;
pub mod calibrate;
pub mod demo;
pub mod eval;
pub mod input;
pub mod offline;
pub mod paths;
pub mod poses;
pub mod publish;
pub mod recall;
pub mod register;
pub mod replay;
pub mod signals;
pub mod simulate;
pub mod track;
pub mod train_refine;

use std::path::{Path, PathBuf};

use houghlo::sim::{ScenePreset, SimConfig, SimSpec};
use houghlo::source::Window;

/// The simulated drive described by the route options shared by `demo` and `bench --sim`:
/// a KITTI ground-truth file (with its calib) or the built-in route, a scene preset, a seed,
/// and the window of poses.
pub fn sim_spec(
    trajectory: Option<&Path>,
    calib: Option<PathBuf>,
    preset: ScenePreset,
    seed: u64,
    window: Window,
    motion_distortion: bool,
) -> SimSpec {
    let mut spec = match trajectory {
        Some(t) => SimSpec::kitti(t, calib),
        None => SimSpec::default(),
    };
    spec.config = SimConfig::preset(preset);
    spec.seed = seed;
    spec = spec.raw(motion_distortion);
    window.apply(&mut spec);
    spec
}
