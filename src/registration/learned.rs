//! The learned Hough refinement (`hough.refine = "learned"`): its weights file (the trainer,
//! `houghlo train-refine`, is [`crate::eval::train`]).
//!
//! The scorer is a one-layer sparse 6-D convolution over the occupied bins with a
//! factorised, symmetric 3^6 kernel: the votes of a bin's 729 neighbours are summed per
//! shell (how many of the 3 rotation and 3 translation offsets are non-zero: 16 shells),
//! each sum goes through `ln(1 + s)`, and two inputs of the bin's place follow (the bin
//! centre's roll-pitch `|r_x| + |r_y|` and `|t_z|`). The score is `exp(w . x)` with 18
//! weights ([`crate::registration::hough::LearnedScorer`]). It is trained as the paper trains its
//! refiner: per pair, a softmax over the peak candidates, the label being the ground
//! truth's bin and its neighbours (loss: `-ln` of their summed probability).
//!
//! The shipped weights (`configs/refine/learned.toml`) are compiled in; `hough.refine_weights`
//! names another file. The file records its training options and the data seed.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::registration::hough::{LEARNED_FEATURES, LearnedScorer};

/// The shipped weights, as trained by the command in their `[training]` table.
pub const SHIPPED: &str = include_str!("../../configs/refine/learned.toml");

/// A weights file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightsFile {
    /// Inputs per bin (must be [`LEARNED_FEATURES`]).
    pub features: usize,
    /// One weight per input of a bin's score.
    pub weights: Vec<f64>,
    /// How the weights were made.
    pub training: TrainingRecord,
}

/// How a weights file was made, and what it scored on its training pairs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainingRecord {
    /// The `houghlo train-refine` command line that made the file.
    pub command: String,
    /// The simulated sequences the pairs are drawn from.
    pub seqs: Vec<String>,
    /// The least distances (m) of the KITTI-protocol pairs.
    pub min_dists: Vec<f64>,
    /// Pairs drawn per sequence.
    pub pairs_per_seq: usize,
    /// The scene presets of the simulated sequences.
    pub presets: Vec<String>,
    /// Moving cars in the simulated traffic lane.
    pub dynamic: usize,
    /// Simulator seed (scene and noise) of the training pairs.
    pub sim_seed: u64,
    /// Training epochs.
    pub epochs: usize,
    /// The optimiser's step size.
    pub learning_rate: f64,
    /// L2 regularisation weight.
    pub l2: f64,
    /// Pairs voted, those whose candidates held the truth (the ones trained on), samples.
    pub pairs: usize,
    /// Pairs whose candidates held the truth (the ones trained on).
    pub pairs_with_truth: usize,
    /// Training samples (candidate bins) of those pairs.
    pub samples: usize,
    /// Final mean loss, and the fraction of the pairs with the truth among the candidates
    /// whose top bin is the truth, by raw votes and by the learned score.
    pub loss: f64,
    /// Fraction of the pairs with the truth whose top bin by raw votes is the truth (0..1).
    pub top1_raw_votes: f64,
    /// The same fraction by the learned score (0..1).
    pub top1_learned: f64,
}

impl WeightsFile {
    /// Parses a weights file (`origin` names it in errors).
    pub fn parse(text: &str, origin: &Path) -> Result<WeightsFile> {
        let bad = |msg: String| Error::Format {
            path: origin.to_path_buf(),
            line: None,
            msg,
        };
        let w: WeightsFile =
            toml::from_str(text).map_err(|e| bad(crate::error::one_line(e.message())))?;
        if w.features != LEARNED_FEATURES || w.weights.len() != LEARNED_FEATURES {
            return Err(bad(format!(
                "the learned refiner takes {LEARNED_FEATURES} features and weights, the file \
                 has features = {} and {} weights",
                w.features,
                w.weights.len()
            )));
        }
        if let Some(i) = w
            .weights
            .iter()
            .position(|v| !v.is_finite() || v.abs() > 1e6)
        {
            return Err(bad(format!("weight {i} is not a finite number below 1e6")));
        }
        Ok(w)
    }

    /// The scorer these weights define.
    pub fn scorer(&self) -> LearnedScorer {
        let mut weights = [0.0; LEARNED_FEATURES];
        weights.copy_from_slice(&self.weights);
        LearnedScorer { weights }
    }

    /// The file as TOML, under a comment header that says what it holds.
    pub fn to_toml(&self) -> Result<String> {
        let body = toml::to_string(self).map_err(|e| Error::Input(format!("TOML: {e}")))?;
        Ok(format!(
            "# Weights of the learned Hough refinement (hough.refine = \"learned\"), written by\n\
             # `houghlo train-refine`; the [training] table records how. Inputs: ln(1 + votes)\n\
             # of the 16 shells (4 x rotation offsets + translation offsets non-zero) of the\n\
             # 3^6 neighbourhood, then |r_x| + |r_y| (rad) and |t_z| (m) of the bin centre.\n{body}"
        ))
    }
}

/// The scorer of `path`, or the shipped one.
pub fn load(path: Option<&Path>) -> Result<LearnedScorer> {
    let w = match path {
        Some(p) => WeightsFile::parse(&crate::io::files::read_text(p)?, p)?,
        None => WeightsFile::parse(SHIPPED, Path::new("configs/refine/learned.toml"))?,
    };
    Ok(w.scorer())
}

/// One pair's training samples: the inputs of every peak candidate and whether it is at
/// the truth.
pub type PairSamples = Vec<([f64; LEARNED_FEATURES], bool)>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_weights_parse() {
        let w = WeightsFile::parse(SHIPPED, Path::new("s.toml")).unwrap();
        assert_eq!(w.weights.len(), LEARNED_FEATURES);
        let again = WeightsFile::parse(&w.to_toml().unwrap(), Path::new("t.toml")).unwrap();
        assert_eq!(again, w);
    }

    #[test]
    fn bad_weights_are_named() {
        let err = WeightsFile::parse(
            "features = 3\nweights = [1.0]\n[training]\n",
            Path::new("w.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(err.starts_with("w.toml: ") && err.contains("18"), "{err}");
        let err = WeightsFile::parse("features = 18\n", Path::new("v.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("v.toml: "), "{err}");
    }
}
