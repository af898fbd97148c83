//! Typed configuration, loaded from TOML (`configs/*.toml`).
//!
//! Every capacity of the pipeline lives in `[capacity]`: buffers are sized once from these
//! numbers when a workspace is built, and never grown afterwards. Each section has defaults
//! equal to `configs/kitti.toml` (a Velodyne HDL-64E outdoors, the paper's KITTI values), so a
//! file only needs the keys it changes. Unknown keys and out-of-range values are errors that
//! name the file and the dotted key.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub capacity: Capacity,
    pub preprocess: Preprocess,
    pub hough: Hough,
}

/// Fixed capacities. What happens when each is exceeded is documented on the field and in
/// `configs/kitti.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Capacity {
    /// Raw points accepted per sweep. Extra points are truncated (the first `max_points` are
    /// kept, in sensor order) and the truncation is reported.
    pub max_points: usize,
    /// Voxelised points per sweep. Voxels beyond it are not created (reported).
    pub max_voxels: usize,
    /// Feature correspondences per pair (both directions).
    pub max_correspondences: usize,
    /// Triplets drawn per pair.
    pub max_triplets: usize,
    /// Bins of the sparse Hough table (per worker). A vote for a new bin when the table is
    /// full is dropped and counted, never the table grown.
    pub hough_bins: usize,
    /// Voxels of the odometry's local map; the oldest are evicted first.
    pub map_voxels: usize,
}

impl Default for Capacity {
    fn default() -> Self {
        Capacity {
            max_points: 200_000,
            max_voxels: 60_000,
            max_correspondences: 20_000,
            max_triplets: 100_000,
            hough_bins: 1 << 16,
            map_voxels: 300_000,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Preprocess {
    /// Points closer than this (m) are dropped (the car itself).
    pub min_range: f64,
    /// Points farther than this (m) are dropped.
    pub max_range: f64,
    /// Voxel edge v (m); many other lengths are multiples of it.
    pub voxel_size: f64,
}

impl Default for Preprocess {
    fn default() -> Self {
        Preprocess {
            min_range: 3.0,
            max_range: 100.0,
            voxel_size: 0.3,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Hough {
    /// Rotation bin width (rad, on the axis-angle vector).
    pub rot_bin: f64,
    /// Translation bin width (m).
    pub trans_bin: f64,
    /// Rayon workers for voting (each votes into its own table).
    pub threads: usize,
    /// Seed of the triplet sampler (runs are deterministic).
    pub seed: u64,
}

impl Default for Hough {
    fn default() -> Self {
        Hough {
            rot_bin: 0.005,
            trans_bin: 0.1,
            threads: 2,
            seed: 0x5eed,
        }
    }
}

impl Config {
    /// Loads and validates a TOML file. Missing keys take the defaults of `configs/kitti.toml`.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Config> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml(&text, path)
    }

    /// Parses TOML text; `origin` names the file in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Config> {
        let de = toml::Deserializer::parse(text).map_err(|e| Error::Config {
            path: origin.to_path_buf(),
            key: String::new(),
            msg: e.to_string(),
        })?;
        let cfg: Config = serde_path_to_error::deserialize(de).map_err(|e| Error::Config {
            path: origin.to_path_buf(),
            key: e.path().to_string(),
            msg: e.inner().to_string().trim().to_string(),
        })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Loads `path` when given, else the built-in defaults (= `configs/kitti.toml`).
    pub fn load(path: Option<&Path>) -> Result<Config> {
        match path {
            Some(p) => Self::from_file(p),
            None => {
                let cfg = Config::default();
                cfg.validate(Path::new("<built-in defaults>"))?;
                Ok(cfg)
            }
        }
    }

    /// Range checks; the first violation is returned with its dotted key.
    pub fn validate(&self, origin: &Path) -> Result<()> {
        let mut v = Validator {
            origin: origin.to_path_buf(),
        };
        let c = &self.capacity;
        v.range("capacity.max_points", c.max_points as f64, 1.0, 16e6)?;
        v.range("capacity.max_voxels", c.max_voxels as f64, 16.0, 4e6)?;
        v.range(
            "capacity.max_correspondences",
            c.max_correspondences as f64,
            3.0,
            4e6,
        )?;
        v.range("capacity.max_triplets", c.max_triplets as f64, 1.0, 64e6)?;
        v.range("capacity.hough_bins", c.hough_bins as f64, 16.0, 64e6)?;
        v.check(
            "capacity.hough_bins",
            c.hough_bins.is_power_of_two(),
            "must be a power of two",
        )?;
        v.range("capacity.map_voxels", c.map_voxels as f64, 16.0, 64e6)?;
        let p = &self.preprocess;
        v.range("preprocess.min_range", p.min_range, 0.0, 1e4)?;
        v.range("preprocess.max_range", p.max_range, 0.1, 1e4)?;
        v.check(
            "preprocess.max_range",
            p.max_range > p.min_range,
            "must be greater than preprocess.min_range",
        )?;
        v.range("preprocess.voxel_size", p.voxel_size, 0.01, 10.0)?;
        let h = &self.hough;
        v.range("hough.rot_bin", h.rot_bin, 1e-5, 1.0)?;
        v.range("hough.trans_bin", h.trans_bin, 1e-4, 10.0)?;
        v.range("hough.threads", h.threads as f64, 1.0, 256.0)?;
        Ok(())
    }
}

/// Small helper so each range check is one line and names its key.
pub struct Validator {
    pub origin: PathBuf,
}

impl Validator {
    pub fn check(&mut self, key: &str, ok: bool, msg: &str) -> Result<()> {
        if ok {
            Ok(())
        } else {
            Err(Error::Config {
                path: self.origin.clone(),
                key: key.to_string(),
                msg: msg.to_string(),
            })
        }
    }
    pub fn range(&mut self, key: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
        let ok = value.is_finite() && value >= lo && value <= hi;
        self.check(key, ok, &format!("{value} is out of range [{lo}, {hi}]"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_key_is_named() {
        let err = Config::from_toml("[hough]\nrot_bins = 0.1\n", Path::new("x.toml")).unwrap_err();
        let s = err.to_string();
        assert!(s.contains("x.toml") && s.contains("rot_bins"), "{s}");
    }

    #[test]
    fn out_of_range_is_named() {
        let err = Config::from_toml("[hough]\nrot_bin = -1.0\n", Path::new("y.toml")).unwrap_err();
        let s = err.to_string();
        assert!(s.contains("y.toml") && s.contains("hough.rot_bin"), "{s}");
    }

    #[test]
    fn shipped_kitti_config_equals_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/kitti.toml");
        assert_eq!(Config::from_file(path).unwrap(), Config::default());
    }
}
