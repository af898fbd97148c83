//! Synthetic LiDAR sweeps with exact ground truth, in KITTI layout or in process.
//!
//! A [`Simulator`] drives a sensor ([`sensor`], HDL-64E by default) along a trajectory
//! ([`route`]: a KITTI ground-truth file or the built-in route) through a street scene
//! generated along that path ([`scene`]: urban, suburban, highway, tunnel, sparse), and
//! ray-casts each sweep ([`render`]) with range noise, dropout and reflectance. Everything is
//! seeded: the same [`SimSpec`] gives bit-identical sweeps.
//!
//! ```no_run
//! use houghlo::sim::{SimSpec, Simulator};
//! let mut sim = Simulator::new(&SimSpec { frames: Some(10), ..SimSpec::default() })?;
//! let mut points = Vec::with_capacity(sim.max_points());
//! for i in 0..sim.len() {
//!     sim.sweep_into(i, &mut points); // sensor frame, KITTI record layout
//!     let _gt = sim.pose_velo(i); // T_0 = I
//! }
//! # Ok::<(), houghlo::Error>(())
//! ```

pub mod ground;
pub mod render;
pub mod route;
pub mod scene;
pub mod sensor;
pub mod shapes;
mod source;
mod write;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix4};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::RawPoint;
use crate::config::{self, Validator};
use crate::error::{Error, Result, one_line};
use crate::geometry;
use crate::io::kitti;

pub use route::TrajectorySource;
pub use scene::{FamilyCounts, SceneDensity};
pub use scene::{SceneParams, ScenePreset, VariantDraw};
use sensor::MIXED_PIXEL_STEP;
pub use sensor::{EgoBox, SensorConfig};
pub use shapes::{Material, Prim};
pub use source::SimSource;
#[cfg(feature = "mcap")]
pub use write::write_mcap_inspect;
pub use write::{WriteStats, write_pcd_sequence, write_sequence, write_sequence_inspect};

/// Metres of road generated before the first and after the last frame.
const SCENE_MARGIN: f64 = 150.0;

/// The simulator's own configuration: `[sensor]` and `[scene]` of a simulator TOML
/// (e.g. `configs/sensors/hdl32e.toml`). Keys left out keep the sensor defaults (HDL-64E)
/// and the chosen preset's scene values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// The simulated LiDAR (`[sensor]`).
    pub sensor: SensorConfig,
    /// The generated scene (`[scene]`).
    pub scene: SceneParams,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig::preset(ScenePreset::Urban)
    }
}

impl SimConfig {
    /// HDL-64E with the scene preset's values.
    pub fn preset(p: ScenePreset) -> SimConfig {
        SimConfig {
            sensor: SensorConfig::default(),
            scene: p.params(),
        }
    }

    /// Loads a simulator TOML. The scene preset is `preset` when given, else the file's
    /// `scene.preset`, else urban; the file's other keys override the preset's values.
    /// Errors name the file and the dotted key.
    pub fn from_file(path: &Path, preset: Option<ScenePreset>) -> Result<SimConfig> {
        let text = crate::io::files::read_text(path)?;
        Self::from_toml(&text, path, preset)
    }

    /// As [`SimConfig::from_file`], from the TOML `text`; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &Path, preset: Option<ScenePreset>) -> Result<SimConfig> {
        // Keys and messages quote the file's text, which may hold any character; toml's
        // `Display` draws a multi-line excerpt, its `message` is the one line.
        let cfg_err = |key: String, msg: &str| Error::Config {
            path: origin.to_path_buf(),
            key: one_line(&key),
            msg: one_line(msg.trim()),
        };
        let user: toml::Table =
            toml::from_str(text).map_err(|e| config::syntax_error(text, origin, &e))?;
        let file_preset = match user.get("scene").and_then(|s| s.get("preset")) {
            Some(v) => Some(
                ScenePreset::deserialize(v.clone())
                    .map_err(|e| cfg_err("scene.preset".into(), e.message()))?,
            ),
            None => None,
        };
        let p = preset.or(file_preset).unwrap_or(ScenePreset::Urban);
        let mut merged = toml::Table::try_from(SimConfig::preset(p))
            .map_err(|e| cfg_err(String::new(), &e.to_string()))?;
        merge(&mut merged, user);
        if let Some(toml::Value::Table(s)) = merged.get_mut("scene") {
            s.insert(
                "preset".into(),
                toml::Value::try_from(p).expect("preset serialises"),
            );
        }
        let cfg: SimConfig = serde_path_to_error::deserialize(merged)
            .map_err(|e| cfg_err(e.path().to_string(), e.inner().message()))?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Checks the sensor and scene values; errors name `origin` and the dotted key.
    pub fn validate(&self, origin: &Path) -> Result<()> {
        let mut v = Validator::new(origin);
        self.sensor.validate(&mut v)?;
        self.scene.validate(&mut v)
    }
}

/// Deep-merges `over` into `base` (tables merge, anything else is replaced).
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Everything that defines a simulated sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct SimSpec {
    /// The sensor and scene.
    pub config: SimConfig,
    /// The route the sensor drives.
    pub trajectory: TrajectorySource,
    /// Seeds the scene and every sweep's noise.
    pub seed: u64,
    /// First trajectory pose used.
    pub start: usize,
    /// At most this many frames (all when `None`).
    pub frames: Option<usize>,
    /// Every `step`-th pose (dropped frames when > 1).
    pub step: usize,
    /// Moving cars in the traffic lane.
    pub dynamic: usize,
    /// Raw sweeps: each column cast from the sensor pose at its firing time, its points in
    /// the sensor frame of that time, with per-point times ([`Simulator::times`]). During a
    /// sweep the sensor moves with the constant SE(3) velocity of the trajectory's central
    /// difference around the stamp (`route::Route::velocity`). Off: every ray from the pose at the stamp,
    /// as KITTI's motion-compensated odometry sweeps.
    pub motion_distortion: bool,
    /// Drive the trajectory with the jitter of its per-frame motion removed
    /// ([`route::smoothed`]); the ground truth is the smoothed trajectory. On with
    /// [`SimSpec::raw`]: a raw sweep moves the sensor during the sweep, and ground-truth
    /// jitter would be motion no vehicle makes.
    pub smooth_trajectory: bool,
}

impl Default for SimSpec {
    fn default() -> Self {
        SimSpec {
            config: SimConfig::default(),
            trajectory: TrajectorySource::Builtin,
            seed: 0,
            start: 0,
            frames: None,
            step: 1,
            dynamic: 0,
            motion_distortion: false,
            smooth_trajectory: false,
        }
    }
}

impl SimSpec {
    /// The built-in route through a preset scene.
    pub fn preset(p: ScenePreset) -> SimSpec {
        SimSpec {
            config: SimConfig::preset(p),
            ..SimSpec::default()
        }
    }

    /// This spec with raw (motion-distorted) sweeps along the smoothed trajectory, or
    /// motion-compensated sweeps along the trajectory as given.
    pub fn raw(mut self, raw: bool) -> SimSpec {
        self.motion_distortion = raw;
        self.smooth_trajectory = raw;
        self
    }

    /// A KITTI ground-truth file (cam0 poses); `calib` gives `Tr` (seq 00-02's if `None`).
    pub fn kitti(path: impl Into<PathBuf>, calib: Option<PathBuf>) -> SimSpec {
        SimSpec {
            trajectory: TrajectorySource::KittiFile {
                path: path.into(),
                calib,
            },
            ..SimSpec::default()
        }
    }
}

/// A generated scene plus a route through it, rendering sweeps on demand.
pub struct Simulator {
    config: SimConfig,
    seed: u64,
    route: route::Route,
    /// `route.poses[0]^-1`, to report poses relative to the first frame.
    first_inv: Isometry3<f64>,
    scene: scene::Scene,
    renderer: render::Renderer,
    motion_distortion: bool,
    /// Per-point times of the last rendered sweep (motion distortion only).
    times: Vec<f32>,
    /// Firing time of each column (s from the stamp).
    column_times: Vec<f64>,
}

/// One simulated sweep with its ground truth (owned: for tests and tools; the
/// allocation-free path is [`Simulator::sweep_into`]).
#[derive(Clone, Debug)]
pub struct SimSweep {
    /// The frame's index in the simulated sequence.
    pub index: usize,
    /// The sweep's stamp (ns).
    pub stamp_ns: u64,
    /// Sensor pose relative to the first frame (velodyne frame, T_0 = I).
    pub pose: Isometry3<f64>,
    /// The sweep's points in the sensor frame (x, y, z in m, reflectance).
    pub points: Vec<RawPoint>,
    /// Per-point times (s from the stamp); empty without motion distortion.
    pub times: Vec<f32>,
}

impl Simulator {
    /// Loads the route and generates the scene of `spec`; errors when its config is invalid or its
    /// trajectory cannot be read.
    pub fn new(spec: &SimSpec) -> Result<Simulator> {
        spec.config.validate(Path::new("<simulator config>"))?;
        let route = route::Route::load(
            &spec.trajectory,
            spec.start,
            spec.frames,
            spec.step,
            SCENE_MARGIN,
            spec.smooth_trajectory,
        )?;
        let scene = scene::Scene::generate(
            &spec.config.scene,
            &route.path,
            spec.config.sensor.mount_height,
            spec.seed,
            spec.dynamic,
        );
        tracing::info!(
            frames = route.poses.len(),
            primitives = scene.prims.len(),
            road_m = scene.path.len(),
            "simulator ready"
        );
        let sensor = &spec.config.sensor;
        let renderer = render::Renderer::new(sensor::RangeImage::new(sensor));
        let column_times = (0..sensor.azimuth_steps)
            .map(|c| sensor.column_time(c))
            .collect();
        Ok(Simulator {
            motion_distortion: spec.motion_distortion,
            times: Vec::with_capacity(if spec.motion_distortion {
                sensor.max_points()
            } else {
                0
            }),
            column_times,
            config: spec.config.clone(),
            seed: spec.seed,
            first_inv: route.poses[0].inverse(),
            route,
            scene,
            renderer,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.route.poses.len()
    }

    /// Whether the sequence has no frames.
    pub fn is_empty(&self) -> bool {
        self.route.poses.is_empty()
    }

    /// Capacity a sweep buffer needs (beams x azimuth steps).
    pub fn max_points(&self) -> usize {
        self.config.sensor.max_points()
    }

    /// The simulator's sensor and scene configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The generated scene.
    pub fn scene(&self) -> &scene::Scene {
        &self.scene
    }

    /// velodyne -> cam0 used for the cam0 poses and `calib.txt`.
    pub fn tr(&self) -> Matrix4<f64> {
        self.route.tr
    }

    /// Ground-truth sensor pose of frame `i` relative to frame 0 (velodyne frame): maps
    /// points of sweep `i` into the frame of sweep 0.
    pub fn pose_velo(&self, i: usize) -> Isometry3<f64> {
        self.first_inv * self.route.poses[i]
    }

    /// The same pose in KITTI's cam0 convention (`Tr T Tr^-1`), as in `poses/XX.txt`.
    pub fn pose_cam(&self, i: usize) -> Matrix4<f64> {
        kitti::velo_to_cam(&self.pose_velo(i).to_homogeneous(), &self.route.tr)
    }

    /// World pose (scene frame) of frame `i`, as ray-cast.
    pub fn pose_world(&self, i: usize) -> Isometry3<f64> {
        self.route.poses[i]
    }

    /// Index of frame `i` in the source trajectory.
    pub fn source_index(&self, i: usize) -> usize {
        self.route.source_index[i]
    }

    /// Timestamp of frame `i` (ns): the source trajectory runs at 10 Hz from the first
    /// emitted frame, so dropped frames (`step` > 1) leave gaps, as in a real log.
    pub fn stamp_ns(&self, i: usize) -> u64 {
        (self.route.source_index[i] - self.route.source_index[0]) as u64 * 100_000_000
    }

    /// Renders sweep `i` into `out` (cleared first): x y z reflectance in the sensor
    /// frame. No allocation once `out` has [`Simulator::max_points`] capacity.
    pub fn sweep_into(&mut self, i: usize, out: &mut Vec<RawPoint>) {
        out.clear();
        self.times.clear();
        let s = &self.config.sensor;
        let t = self.stamp_ns(i) as f64 * 1e-9;
        let mid = self.route.poses[i];
        if self.motion_distortion {
            let velocity = self.route.velocity[i];
            let times = &self.column_times;
            let at = |c: usize| {
                let mut p = mid * geometry::se3_exp(&velocity.scaled(times[c]));
                p.rotation.renormalize();
                p
            };
            self.renderer
                .render_moving(&self.scene, &mid, at, t, s.max_range);
        } else {
            self.renderer.render(&self.scene, &mid, t, s.max_range);
        }
        let r = &self.renderer;
        let cols = r.img.cols;
        let src = self.route.source_index[i] as u64;
        let mut rng = Pcg64Mcg::seed_from_u64(
            self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ src.wrapping_mul(0xD1B5_4A32_D192_ED03)
                ^ 0x5157,
        );
        let mut gauss = Gauss::default();
        let (min_r, max_r) = (s.min_range as f32, s.max_range as f32);
        let mixed = s.mixed_pixels as f32;
        for (p, &hit) in r.depth.iter().enumerate() {
            // The car's body occludes the scene behind it and moves with the sensor.
            let (t, m, ego) = match r.img.ego.get(p) {
                Some(&e) if e < hit => (e, Material::CarPaint, true),
                _ => (hit, Material::from_u8(r.mat[p]), false),
            };
            if !(t >= min_r && t <= max_r) {
                continue;
            }
            let u: f32 = rng.random();
            if u < s.dropout as f32 + m.dropout() {
                continue;
            }
            let mut t = t;
            if mixed > 0.0 && !ego {
                // A footprint across a depth edge returns a blend of both surfaces.
                let next = r.depth[p - p % cols + (p + 1) % cols];
                if next.is_finite() && (next - t).abs() > MIXED_PIXEL_STEP {
                    let (u, v): (f32, f32) = (rng.random(), rng.random());
                    if u < mixed {
                        t += v * (next - t);
                    }
                }
            }
            let sigma = s.range_noise as f32 + m.extra_noise();
            let tn = t + sigma * gauss.next(&mut rng);
            // Lambertian falloff with incidence (weak on retroreflective paint), a little
            // range falloff, some noise.
            let k = m.incidence_weight();
            let refl = m.albedo() * ((1.0 - k) + k * r.cos[p]) * (1.0 - 0.2 * t / max_r)
                + s.reflectance_noise as f32 * gauss.next(&mut rng);
            out.push(r.img.reported[p / cols].report(r.img.dirs[p], tn, refl.clamp(0.0, 1.0)));
            if self.motion_distortion {
                self.times.push(self.column_times[p % cols] as f32);
            }
        }
    }

    /// How many of sweep `i`'s points (sensor frame) lie more than `above` metres above
    /// the ground under them: what the scene offers the odometry beyond the ground plane.
    /// Raw sweeps are placed with the mid-sweep pose, which moves a point by at most the
    /// distance driven in half a sweep.
    pub fn points_above_ground(&self, i: usize, points: &[RawPoint], above: f64) -> usize {
        let pose = self.pose_world(i);
        points
            .iter()
            .filter(|p| {
                let w = pose * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                w.z > self.scene.ground.height(w.x, w.y) + above
            })
            .count()
    }

    /// Per-point times (s from the stamp) of the last sweep rendered by
    /// [`Simulator::sweep_into`], one per point; empty without motion distortion.
    pub fn times(&self) -> &[f32] {
        &self.times
    }

    /// Whether sweeps are motion-distorted (raw).
    pub fn motion_distortion(&self) -> bool {
        self.motion_distortion
    }

    /// Renders sweep `i` into a new buffer, with its pose and stamp.
    pub fn sweep(&mut self, i: usize) -> SimSweep {
        let mut points = Vec::with_capacity(self.max_points());
        self.sweep_into(i, &mut points);
        SimSweep {
            index: i,
            stamp_ns: self.stamp_ns(i),
            pose: self.pose_velo(i),
            points,
            times: self.times.clone(),
        }
    }

    /// All sweeps in order (each in a new buffer).
    pub fn iter(&mut self) -> impl Iterator<Item = SimSweep> + '_ {
        (0..self.len()).map(move |i| self.sweep(i))
    }
}

/// Box-Muller normal deviates, two per pair of uniforms.
#[derive(Default)]
pub(crate) struct Gauss {
    spare: Option<f32>,
}

impl Gauss {
    pub(crate) fn next(&mut self, rng: &mut Pcg64Mcg) -> f32 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        let u1: f32 = 1.0 - rng.random::<f32>(); // (0, 1]
        let u2: f32 = rng.random();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f32::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}
