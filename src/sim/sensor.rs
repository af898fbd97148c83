//! The LiDAR model: beam elevations, azimuth steps, range limits and noise.
//!
//! The default is a Velodyne HDL-64E as mounted on the KITTI car: 64 beams in two blocks
//! (upper 32 from +2.0 to -8.33 deg, lower 32 from -8.83 to -24.8 deg), 2000 azimuth steps
//! a revolution, 120 m range, 1.5 cm range noise, 1.73 m above the road.
//! `configs/sensors/*.toml` describe other sensors with the same keys.

use serde::{Deserialize, Serialize};

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use crate::config::Spin;
use crate::config::Validator;
use crate::error::Result;
use crate::odometry::intrinsics::ElevationCorrection;

/// `beams` elevations spread evenly from `top_deg` down to `bottom_deg` (inclusive).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamBlock {
    /// Beams in the block.
    pub beams: usize,
    /// Elevation of the block's top beam (deg).
    pub top_deg: f64,
    /// Elevation of the block's bottom beam (deg).
    pub bottom_deg: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
/// The simulated LiDAR: its beams, firings, range, noise and calibration errors (`[sensor]` of a
/// simulator TOML).
pub struct SensorConfig {
    /// Free-form name, for logs.
    pub name: String,
    /// Beam elevation blocks, top to bottom.
    pub blocks: Vec<BeamBlock>,
    /// Firings a revolution (columns of the range image).
    pub azimuth_steps: usize,
    /// Returns closer than this (m) are not reported (the car itself).
    pub min_range: f64,
    /// Returns farther than this (m) are not reported.
    pub max_range: f64,
    /// Gaussian range noise, sigma (m).
    pub range_noise: f64,
    /// Probability that a return is lost, on any surface.
    pub dropout: f64,
    /// Gaussian noise on the reflectance value (sigma, on the [0, 1] scale).
    pub reflectance_noise: f64,
    /// Height of the sensor above the road (m).
    pub mount_height: f64,
    /// Spin direction seen from above (the HDL-64E turns clockwise).
    pub spin: Spin,
    /// Time of one turn (s). A motion-distorted sweep (`SimSpec::motion_distortion`) is
    /// cast over this span, facing +x at its stamp.
    pub period: f64,
    /// Beam calibration error (deg) common to every beam: each return is reported this far
    /// below the elevation it was measured at, as the real KITTI HDL-64E's are (about 0.2;
    /// `intrinsics.elevation_offset` of the odometry corrects it). 0: an ideal sensor.
    pub elevation_error_deg: f64,
    /// Per-beam calibration error on top of it: Gaussian, this sigma (deg), one draw per
    /// beam from `unit_seed` (one physical unit). 0: none.
    pub beam_elevation_sigma_deg: f64,
    /// Per-beam azimuth calibration error: Gaussian, this sigma (deg), one draw per beam
    /// from `unit_seed`. A beam that reads `e` off reports each return turned by `e` about
    /// the sensor's vertical axis. 0: none.
    pub beam_azimuth_sigma_deg: f64,
    /// Per-beam range offset: Gaussian, this sigma (m), one draw per beam from `unit_seed`
    /// (the residual of the factory's per-laser distance correction). 0: none.
    pub beam_range_bias_sigma: f64,
    /// Probability that a return at a depth edge is a mixed pixel: the footprint covers the
    /// near and the far surface and the reported range lies anywhere between them. An edge
    /// is a range step of more than [`MIXED_PIXEL_STEP`] to the next column. 0: none.
    pub mixed_pixels: f64,
    /// The car's own body as the sensor sees it: rays that meet this box (sensor frame)
    /// return from it, before the scene, and move with the sensor. Absent: no ego returns.
    pub ego_box: Option<EgoBox>,
    /// Seed of the per-beam errors: the same seed is the same sensor unit.
    pub unit_seed: u64,
}

/// A range step (m) between neighbouring columns above which the beam's footprint can
/// straddle two surfaces (`sensor.mixed_pixels`).
pub const MIXED_PIXEL_STEP: f32 = 0.3;

/// An axis-aligned box in the sensor frame (x forward, y left, z up), metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoBox {
    /// The box's lower corner (m).
    pub min: [f64; 3],
    /// The box's upper corner (m).
    pub max: [f64; 3],
}

impl EgoBox {
    /// Distance along the unit ray `d` from the sensor origin to where it enters the box;
    /// `None` when the ray misses it. The sensor sits outside (above) the body, so the
    /// entry is the surface it sees.
    fn entry(&self, d: [f64; 3]) -> Option<f64> {
        let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
        for ((&d, &min), &max) in d.iter().zip(&self.min).zip(&self.max) {
            if d.abs() < 1e-12 {
                if min > 0.0 || max < 0.0 {
                    return None;
                }
            } else {
                let (t0, t1) = (min / d, max / d);
                lo = lo.max(t0.min(t1));
                hi = hi.min(t0.max(t1));
            }
        }
        (lo <= hi && lo > 0.0).then_some(lo)
    }
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            name: "hdl64e".into(),
            blocks: vec![
                BeamBlock {
                    beams: 32,
                    top_deg: 2.0,
                    bottom_deg: -8.33,
                },
                BeamBlock {
                    beams: 32,
                    top_deg: -8.83,
                    bottom_deg: -24.8,
                },
            ],
            azimuth_steps: 2000,
            min_range: 2.5,
            max_range: 120.0,
            range_noise: 0.015,
            dropout: 0.01,
            reflectance_noise: 0.03,
            mount_height: 1.73,
            spin: Spin::Clockwise,
            period: 0.1,
            elevation_error_deg: 0.0,
            beam_elevation_sigma_deg: 0.0,
            beam_azimuth_sigma_deg: 0.0,
            beam_range_bias_sigma: 0.0,
            mixed_pixels: 0.0,
            ego_box: None,
            unit_seed: 0,
        }
    }
}

impl SensorConfig {
    /// Checks every `sensor.*` key; errors name the dotted key.
    pub fn validate(&self, v: &mut Validator) -> Result<()> {
        v.check(
            "sensor.blocks",
            !self.blocks.is_empty(),
            "needs at least one block",
        )?;
        for (i, b) in self.blocks.iter().enumerate() {
            let key = format!("sensor.blocks[{i}]");
            v.range(&format!("{key}.beams"), b.beams as f64, 1.0, 512.0)?;
            v.range(&format!("{key}.top_deg"), b.top_deg, -89.0, 89.0)?;
            v.range(&format!("{key}.bottom_deg"), b.bottom_deg, -89.0, 89.0)?;
            v.check(
                &format!("{key}.bottom_deg"),
                b.bottom_deg < b.top_deg || (b.beams == 1 && b.bottom_deg == b.top_deg),
                "must be below top_deg",
            )?;
        }
        let n = self.elevations_deg().len();
        v.range("sensor.blocks (total beams)", n as f64, 1.0, 1024.0)?;
        v.range(
            "sensor.azimuth_steps",
            self.azimuth_steps as f64,
            8.0,
            16384.0,
        )?;
        v.range("sensor.min_range", self.min_range, 0.0, 100.0)?;
        v.range("sensor.max_range", self.max_range, 1.0, 500.0)?;
        v.check(
            "sensor.max_range",
            self.max_range > self.min_range,
            "must exceed sensor.min_range",
        )?;
        v.range("sensor.range_noise", self.range_noise, 0.0, 1.0)?;
        v.range("sensor.dropout", self.dropout, 0.0, 0.99)?;
        v.range("sensor.reflectance_noise", self.reflectance_noise, 0.0, 1.0)?;
        v.range("sensor.mount_height", self.mount_height, 0.1, 10.0)?;
        v.range("sensor.period", self.period, 0.005, 1.0)?;
        v.range(
            "sensor.elevation_error_deg",
            self.elevation_error_deg,
            -2.0,
            2.0,
        )?;
        v.range(
            "sensor.beam_elevation_sigma_deg",
            self.beam_elevation_sigma_deg,
            0.0,
            1.0,
        )?;
        v.range(
            "sensor.beam_azimuth_sigma_deg",
            self.beam_azimuth_sigma_deg,
            0.0,
            1.0,
        )?;
        v.range(
            "sensor.beam_range_bias_sigma",
            self.beam_range_bias_sigma,
            0.0,
            0.5,
        )?;
        v.range("sensor.mixed_pixels", self.mixed_pixels, 0.0, 1.0)?;
        if let Some(b) = &self.ego_box {
            for k in 0..3 {
                v.check(
                    "sensor.ego_box",
                    b.min[k].is_finite() && b.max[k].is_finite() && b.min[k] < b.max[k],
                    "needs finite min < max on every axis",
                )?;
            }
            v.check(
                "sensor.ego_box",
                !(0..3).all(|k| b.min[k] <= 0.0 && b.max[k] >= 0.0),
                "must not contain the sensor (the origin)",
            )?;
        }
        Ok(())
    }

    /// The same sensor without its calibration errors, mixed pixels and ego returns (range
    /// noise, dropout and reflectance noise stay): the ideal unit, `--sensor-errors none`.
    pub fn without_errors(mut self) -> SensorConfig {
        self.elevation_error_deg = 0.0;
        self.beam_elevation_sigma_deg = 0.0;
        self.beam_azimuth_sigma_deg = 0.0;
        self.beam_range_bias_sigma = 0.0;
        self.mixed_pixels = 0.0;
        self.ego_box = None;
        self
    }

    /// Whether any error of [`SensorConfig::without_errors`] is set.
    pub fn has_errors(&self) -> bool {
        *self != self.clone().without_errors()
    }

    /// All beam elevations (deg), top to bottom.
    pub fn elevations_deg(&self) -> Vec<f64> {
        let mut e = Vec::new();
        for b in &self.blocks {
            for k in 0..b.beams {
                let f = if b.beams > 1 {
                    k as f64 / (b.beams - 1) as f64
                } else {
                    0.0
                };
                e.push(b.top_deg + f * (b.bottom_deg - b.top_deg));
            }
        }
        e
    }

    /// Firing time of column `c` (s from the stamp): the sensor faces +x (column 0) at the
    /// stamp and sweeps through the columns in its spin direction.
    pub fn column_time(&self, c: usize) -> f64 {
        let a = (std::f64::consts::TAU * c as f64 / self.azimuth_steps as f64) as f32;
        self.spin.time_of(a.cos(), a.sin(), self.period as f32) as f64
    }

    /// Pixels of the range image (beams x azimuth steps): the most returns a sweep can
    /// have, so the capacity a consumer's buffer needs.
    pub fn max_points(&self) -> usize {
        self.elevations_deg().len() * self.azimuth_steps
    }
}

/// Precomputed ray directions of the range image (beam-major), in the sensor frame
/// (x forward, y left, z up). Column `c` looks at azimuth `2 pi c / steps`.
pub struct RangeImage {
    /// Rows of the image (beams).
    pub beams: usize,
    /// Columns of the image (azimuth steps).
    pub cols: usize,
    /// Beam elevations (rad), sorted top to bottom.
    pub elev: Vec<f32>,
    /// Unit direction per pixel `beam * cols + col`.
    pub dirs: Vec<[f32; 3]>,
    /// Per beam, what the sensor's calibration error does to a return before it is
    /// reported.
    pub reported: Vec<BeamError>,
    /// Range (m) per pixel at which the ray meets the car's own body (`INFINITY`: it
    /// does not); empty without `sensor.ego_box`.
    pub ego: Vec<f32>,
}

/// One beam's calibration error, as it changes a measured return.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BeamError {
    /// The elevation error (`None`: exact).
    pub elevation: Option<ElevationCorrection>,
    /// cos / sin of the azimuth error (`None`: exact).
    pub azimuth: Option<[f32; 2]>,
    /// Added to the measured range (m).
    pub range_bias: f32,
}

impl BeamError {
    /// The reported point of a return measured at `range` along `dir` (reflectance kept).
    #[inline]
    pub fn report(&self, dir: [f32; 3], range: f32, refl: f32) -> [f32; 4] {
        let t = range + self.range_bias;
        let mut p = [dir[0] * t, dir[1] * t, dir[2] * t, refl];
        if let Some(e) = &self.elevation {
            p = e.apply(&p);
        }
        if let Some([c, s]) = self.azimuth {
            p = [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2], p[3]];
        }
        p
    }
}

impl RangeImage {
    /// No beams, no columns (a placeholder while the image is borrowed).
    pub fn empty() -> RangeImage {
        RangeImage {
            beams: 0,
            cols: 0,
            elev: Vec::new(),
            dirs: Vec::new(),
            reported: Vec::new(),
            ego: Vec::new(),
        }
    }

    /// The ray directions and per-beam errors of the sensor `cfg`.
    pub fn new(cfg: &SensorConfig) -> RangeImage {
        let mut elev: Vec<f32> = cfg
            .elevations_deg()
            .iter()
            .map(|e| e.to_radians() as f32)
            .collect();
        elev.sort_by(|a, b| b.total_cmp(a));
        let cols = cfg.azimuth_steps;
        let mut dirs = Vec::with_capacity(elev.len() * cols);
        for &e in &elev {
            let (se, ce) = (e as f64).sin_cos();
            for c in 0..cols {
                let (sa, ca) = (std::f64::consts::TAU * c as f64 / cols as f64).sin_cos();
                dirs.push([(ce * ca) as f32, (ce * sa) as f32, se as f32]);
            }
        }
        let mut rng = Pcg64Mcg::seed_from_u64(cfg.unit_seed ^ 0x0B3A_4E11);
        let mut gauss = crate::sim::Gauss::default();
        // Each error has its own stream, so adding one leaves the others' draws unchanged.
        let mut az_rng = Pcg64Mcg::seed_from_u64(cfg.unit_seed ^ 0x0A21_7A5E);
        let mut range_rng = Pcg64Mcg::seed_from_u64(cfg.unit_seed ^ 0x7A46_E0B1);
        let (mut az_gauss, mut range_gauss) =
            (crate::sim::Gauss::default(), crate::sim::Gauss::default());
        let reported = elev
            .iter()
            .map(|_| {
                let jitter = if cfg.beam_elevation_sigma_deg > 0.0 {
                    cfg.beam_elevation_sigma_deg * gauss.next(&mut rng) as f64
                } else {
                    0.0
                };
                let azimuth = (cfg.beam_azimuth_sigma_deg > 0.0).then(|| {
                    let e = (cfg.beam_azimuth_sigma_deg * az_gauss.next(&mut az_rng) as f64)
                        .to_radians();
                    [e.cos() as f32, e.sin() as f32]
                });
                let range_bias = if cfg.beam_range_bias_sigma > 0.0 {
                    cfg.beam_range_bias_sigma as f32 * range_gauss.next(&mut range_rng)
                } else {
                    0.0
                };
                BeamError {
                    // A beam that reads low by e is reported e below where it measured.
                    elevation: ElevationCorrection::new(-(cfg.elevation_error_deg + jitter)),
                    azimuth,
                    range_bias,
                }
            })
            .collect();
        let ego = match &cfg.ego_box {
            Some(b) => dirs
                .iter()
                .map(|d| {
                    b.entry(d.map(|v| v as f64))
                        .map_or(f32::INFINITY, |t| t as f32)
                })
                .collect(),
            None => Vec::new(),
        };
        RangeImage {
            beams: elev.len(),
            cols,
            elev,
            dirs,
            reported,
            ego,
        }
    }

    /// Beams whose elevation lies in `[lo, hi]` (rad), as a half-open index range.
    pub fn beam_range(&self, lo: f32, hi: f32) -> (usize, usize) {
        // `elev` is descending: first beam <= hi, first beam < lo.
        let b0 = self.elev.partition_point(|&e| e > hi);
        let b1 = self.elev.partition_point(|&e| e >= lo);
        (b0, b1.max(b0))
    }
}
