//! The learning report (paper Table 3) and the model card written beside the weights.

use crate::dataset::{Dataset, DatasetConfig, Windows};
use crate::trainer::TrainConfig;
use serde::Serialize;
use slipstream_estimator::learned::{McDropout, Mlp};

/// RMSE of one network on every set.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct LearningRow {
    pub network: String,
    pub train: f64,
    pub validation: f64,
    pub test: f64,
    pub dry: f64,
    pub wet: f64,
    pub snow: f64,
}

/// `card.json`: how the shipped models were made and how well they learned.
#[derive(Debug, Clone, Serialize)]
pub struct Card {
    /// `mlp-s`'s dataset; `mlp-d`'s is the same with `seed_d`.
    pub dataset: DatasetConfig,
    /// `mlp-s`'s held-out curves.
    pub split: crate::dataset::Split,
    /// Each network's training, `mlp-s` first (each with its own seed).
    pub training: Vec<TrainConfig>,
    /// `mlp-s`'s seed: its dataset's split and noise, its weights and batch order.
    pub seed: u64,
    /// `mlp-d`'s seed, the same as `seed` unless trained apart (`--seed-d`).
    pub seed_d: u64,
    /// `mlp-d`'s held-out curves (those of `split` when the seeds are the same).
    pub split_d: crate::dataset::Split,
    pub epochs: usize,
    pub best_epochs: Vec<usize>,
    pub training_seconds: f64,
    /// How `mlp-d` is scored: the mean of this many MC-dropout passes, with this seed.
    pub mc_passes: usize,
    pub mc_seed: u64,
    pub learning: Vec<LearningRow>,
    /// RMSE of predicting the mean training target, for scale (`mlp-s`'s dataset).
    pub baseline_test_rmse: f64,
}

impl Card {
    /// The learning report for a person (paper Table 3: each network's RMSE on every set),
    /// with the mean-λ* baseline for scale and where the card was written.
    pub fn text(&self, card_path: &std::path::Path) -> String {
        let mut out = format!(
            "learning report (RMSE of λ̂* per window; mlp-d: mean of {} MC passes)\n",
            self.mc_passes
        );
        out += &format!(
            "{:<7} {:>8} {:>10} {:>8} {:>8} {:>8} {:>8}\n",
            "network", "train", "validation", "test", "D", "W", "S"
        );
        for r in &self.learning {
            out += &format!(
                "{:<7} {:>8.4} {:>10.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4}\n",
                r.network, r.train, r.validation, r.test, r.dry, r.wet, r.snow
            );
        }
        out + &format!(
            "(predicting the mean λ* gives test RMSE {:.4}; training took {:.0} s; card: {})\n",
            self.baseline_test_rmse,
            self.training_seconds,
            card_path.display()
        )
    }
}

fn rmse(windows: &Windows, mut predict: impl FnMut(&[f32]) -> f64) -> f64 {
    let sq: f64 = (0..windows.len())
        .map(|i| {
            (predict(windows.input(i)).clamp(0.001, 1.0) - f64::from(windows.targets[i])).powi(2)
        })
        .sum();
    (sq / windows.len() as f64).sqrt()
}

/// Scores a network with the real-time kernel: the deterministic pass, or with `mc` the mean of
/// its MC-dropout passes (outputs clipped to [0.001, 1] as online).
pub fn evaluate(
    name: &str,
    net: &mut Mlp,
    mut mc: Option<&mut McDropout>,
    dataset: &Dataset,
) -> LearningRow {
    let mut score = |w: &Windows| match mc.as_deref_mut() {
        Some(mc) => rmse(w, |x| mc.run(net, x).mean),
        None => rmse(w, |x| f64::from(net.forward(x))),
    };
    LearningRow {
        network: name.to_owned(),
        train: score(&dataset.train),
        validation: score(&dataset.validation),
        test: score(&dataset.test),
        dry: score(&dataset.dry),
        wet: score(&dataset.wet),
        snow: score(&dataset.snow),
    }
}
