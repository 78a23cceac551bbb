//! Training of the MLP (paper §3.2): Adam with L2 weight decay on an MSE loss, dropout after
//! each hidden activation for `mlp-d`. Everything random — initial weights, batch order, dropout
//! masks — comes from one seeded generator, so a run is reproducible.

use crate::dataset::{Dataset, Windows};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};
use rand::rngs::StdRng;
use rand::{Rng, RngExt, SeedableRng};
use slipstream_estimator::learned::{HIDDEN, INPUT};
use std::collections::HashMap;
use std::time::Instant;

/// Optimiser and schedule (the paper's settings by default).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// L2 weight decay added to the gradient, as Adam's `weight_decay` (paper 1e-4).
    pub weight_decay: f64,
    /// Dropout probability after each hidden activation (0 for `mlp-s`).
    pub dropout: f64,
    pub seed: u64,
    /// Units of each hidden layer (the paper's 250, left out of a card).
    #[serde(skip_serializing_if = "is_paper_width")]
    pub hidden: usize,
    /// Which epoch's weights are kept (the best on validation unless said otherwise).
    #[serde(skip_serializing_if = "Keep::is_best")]
    pub keep: Keep,
}

/// Which epoch's weights a training keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Keep {
    /// The epoch with the lowest validation RMSE.
    #[default]
    Best,
    /// The last epoch, whatever its validation RMSE (the authors' code keeps a fixed
    /// checkpoint: epoch 90 of 100, counted from 0, so `--epochs 91 --keep last`).
    Last,
}

impl Keep {
    pub fn is_best(&self) -> bool {
        *self == Self::Best
    }
}

fn is_paper_width(hidden: &usize) -> bool {
    *hidden == HIDDEN
}

impl TrainConfig {
    /// The paper's settings for `mlp-s` (`dropout` 0) or `mlp-d` (0.075).
    pub fn paper(dropout: f64, seed: u64) -> Self {
        Self {
            epochs: 100,
            batch_size: 64,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            dropout,
            seed,
            hidden: HIDDEN,
            keep: Keep::Best,
        }
    }
}

/// Progress after an epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochReport {
    pub epoch: usize,
    pub epochs: usize,
    /// Mean training MSE over the epoch's batches.
    pub loss: f64,
    /// Validation RMSE of the deterministic pass.
    pub validation_rmse: f64,
    pub elapsed_s: f64,
}

/// A trained network.
#[derive(Debug, Clone)]
pub struct Trained {
    /// The safetensors file (tensors `fc1.weight` … `fc3.bias`, metadata `dropout`).
    pub safetensors: Vec<u8>,
    /// Epoch whose weights were kept: the one with the lowest validation RMSE, or the last
    /// (see [`Keep`]).
    pub best_epoch: usize,
    pub best_validation_rmse: f64,
    pub seconds: f64,
}

/// Training could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("safetensors: {0}")]
    Serialize(#[from] safetensors::SafeTensorError),
    #[error("invalid training configuration: {0}")]
    Config(String),
}

const NAMES: [&str; 6] = [
    "fc1.weight",
    "fc1.bias",
    "fc2.weight",
    "fc2.bias",
    "fc3.weight",
    "fc3.bias",
];

struct Net {
    vars: Vec<Var>,
}

impl Net {
    /// PyTorch's default `Linear` initialisation: U(−1/√fan_in, 1/√fan_in) for weights and biases.
    fn new(hidden: usize, rng: &mut StdRng, device: &Device) -> candle_core::Result<Self> {
        let shapes: [(usize, usize); 3] = [(hidden, INPUT), (hidden, hidden), (1, hidden)];
        let mut vars = Vec::new();
        for (out, inp) in shapes {
            let bound = 1.0 / (inp as f64).sqrt();
            let mut uniform = |n: usize| -> Vec<f32> {
                (0..n)
                    .map(|_| rng.random_range(-bound..bound) as f32)
                    .collect()
            };
            vars.push(Var::from_vec(uniform(out * inp), (out, inp), device)?);
            vars.push(Var::from_vec(uniform(out), out, device)?);
        }
        Ok(Self { vars })
    }

    fn forward(
        &self,
        x: &Tensor,
        masks: Option<(&Tensor, &Tensor)>,
    ) -> candle_core::Result<Tensor> {
        let v = &self.vars;
        let mut h1 = x.matmul(&v[0].t()?)?.broadcast_add(&v[1])?.relu()?;
        if let Some((m1, _)) = masks {
            h1 = (h1 * m1)?;
        }
        let mut h2 = h1.matmul(&v[2].t()?)?.broadcast_add(&v[3])?.relu()?;
        if let Some((_, m2)) = masks {
            h2 = (h2 * m2)?;
        }
        h2.matmul(&v[4].t()?)?.broadcast_add(&v[5])
    }

    /// The weights as they are written, subnormals flushed to zero (see [`flush_subnormals`]).
    fn snapshot(&self) -> candle_core::Result<Vec<(Vec<usize>, Vec<f32>)>> {
        self.vars
            .iter()
            .map(|v| {
                let mut values = v.flatten_all()?.to_vec1::<f32>()?;
                slipstream_estimator::learned::flush_subnormals(&mut values);
                Ok((v.dims().to_vec(), values))
            })
            .collect()
    }

    /// Sets every subnormal weight to zero in place. The L2 decay is the only gradient a dead
    /// ReLU unit's weights get; Adam divides it by its own running size plus ε, so once such a
    /// weight is below ε / λ it shrinks by a constant factor each step and ends up subnormal
    /// (46 k of mlp-s's 62.5 k second-layer weights were). A subnormal weight changes no output
    /// (it is below f32's resolution next to any live term), but multiplying by one costs a
    /// microcode assist on Intel CPUs, in training and in inference alike.
    fn flush_subnormals(&self) -> candle_core::Result<()> {
        for v in &self.vars {
            let t = v.as_tensor();
            let keep = t.abs()?.ge(f32::MIN_POSITIVE)?;
            v.set(&keep.where_cond(t, &t.zeros_like()?)?)?;
        }
        Ok(())
    }
}

/// Inverted-dropout mask: 0 with probability p, else 1/(1 − p).
fn mask(
    rng: &mut StdRng,
    (rows, hidden): (usize, usize),
    p: f64,
    device: &Device,
) -> candle_core::Result<Tensor> {
    let keep = 1.0 - p;
    let threshold = (p * 4_294_967_296.0) as u64;
    let values: Vec<f32> = (0..rows * hidden)
        .map(|_| {
            if u64::from(rng.next_u32()) < threshold {
                0.0
            } else {
                (1.0 / keep) as f32
            }
        })
        .collect();
    Tensor::from_vec(values, (rows, hidden), device)
}

fn rmse(net: &Net, windows: &Windows, device: &Device) -> candle_core::Result<f64> {
    let x = Tensor::from_slice(&windows.inputs, (windows.len(), INPUT), device)?;
    let t = Tensor::from_slice(&windows.targets, (windows.len(), 1), device)?;
    let mse = net
        .forward(&x, None)?
        .sub(&t)?
        .sqr()?
        .mean_all()?
        .to_scalar::<f32>()?;
    Ok(f64::from(mse).sqrt())
}

/// Trains one network on `dataset.train`, reporting after every epoch.
pub fn train(
    dataset: &Dataset,
    config: &TrainConfig,
    progress: impl FnMut(&EpochReport),
) -> Result<Trained, TrainError> {
    train_on(&dataset.train, &dataset.validation, config, progress)
}

/// Trains one network on `train`, keeping the epoch with the lowest RMSE on `validation` (or
/// the epoch `config.keep` names).
pub fn train_on(
    train: &Windows,
    validation: &Windows,
    config: &TrainConfig,
    mut progress: impl FnMut(&EpochReport),
) -> Result<Trained, TrainError> {
    check(train, validation, config)?;
    let device = Device::Cpu;
    let start = Instant::now();
    let mut rng = StdRng::seed_from_u64(config.seed);
    let net = Net::new(config.hidden, &mut rng, &device)?;
    let params = ParamsAdamW {
        lr: config.learning_rate,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 0.0,
    };
    let mut optimiser = AdamW::new(net.vars.clone(), params)?;

    let mut batches = Batches::new(train, config.batch_size);
    let mut best = (f64::INFINITY, 0, net.snapshot()?);
    for epoch in 1..=config.epochs {
        let loss = train_epoch(
            &net,
            &mut optimiser,
            &mut rng,
            &mut batches,
            config,
            &device,
        )?;
        let validation_rmse = rmse(&net, validation, &device)?;
        let last = epoch == config.epochs;
        if match config.keep {
            Keep::Best => validation_rmse < best.0,
            Keep::Last => last,
        } {
            best = (validation_rmse, epoch, net.snapshot()?);
        }
        progress(&EpochReport {
            epoch,
            epochs: config.epochs,
            loss,
            validation_rmse,
            elapsed_s: start.elapsed().as_secs_f64(),
        });
    }

    let (best_validation_rmse, best_epoch, weights) = best;
    let safetensors = safetensors_file(&weights, config.dropout)?;
    Ok(Trained {
        safetensors,
        best_epoch,
        best_validation_rmse,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Refuses a run that could not learn anything: no windows, no epoch or an empty batch, or a
/// dropout that is not a probability below 1.
fn check(train: &Windows, validation: &Windows, config: &TrainConfig) -> Result<(), TrainError> {
    if train.is_empty() || validation.is_empty() {
        return Err(TrainError::Config(format!(
            "no windows to learn from ({} for training, {} for validation)",
            train.len(),
            validation.len()
        )));
    }
    if config.epochs == 0 || config.batch_size == 0 {
        return Err(TrainError::Config(format!(
            "epochs ({}) and batch size ({}) must be positive",
            config.epochs, config.batch_size
        )));
    }
    if config.hidden == 0 {
        return Err(TrainError::Config(
            "a network needs at least one hidden unit".into(),
        ));
    }
    if !(0.0..1.0).contains(&config.dropout) {
        return Err(TrainError::Config(format!(
            "dropout {} must be in [0, 1)",
            config.dropout
        )));
    }
    Ok(())
}

/// The training windows in the current epoch's order, and the buffers a batch is gathered
/// into, kept from one batch to the next.
struct Batches<'a> {
    train: &'a Windows,
    order: Vec<usize>,
    x: Vec<f32>,
    t: Vec<f32>,
}

impl<'a> Batches<'a> {
    fn new(train: &'a Windows, batch_size: usize) -> Self {
        Self {
            train,
            order: (0..train.len()).collect(),
            x: Vec::with_capacity(batch_size * INPUT),
            t: Vec::with_capacity(batch_size),
        }
    }
}

/// One pass over the training windows in a new random order; returns the mean MSE of its
/// batches.
fn train_epoch(
    net: &Net,
    optimiser: &mut AdamW,
    rng: &mut StdRng,
    batches: &mut Batches<'_>,
    config: &TrainConfig,
    device: &Device,
) -> Result<f64, TrainError> {
    let Batches {
        train,
        order,
        x: batch_x,
        t: batch_t,
    } = batches;
    // Fisher–Yates from the one generator: the order is part of what the seed fixes.
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let (mut loss_sum, mut count) = (0.0, 0usize);
    for chunk in order.chunks(config.batch_size) {
        batch_x.clear();
        batch_t.clear();
        for &i in chunk {
            batch_x.extend_from_slice(train.input(i));
            batch_t.push(train.targets[i]);
        }
        let x = Tensor::from_slice(batch_x, (chunk.len(), INPUT), device)?;
        let t = Tensor::from_slice(batch_t, (chunk.len(), 1), device)?;
        loss_sum += step(net, optimiser, rng, config, &x, &t)?;
        count += 1;
    }
    Ok(loss_sum / count as f64)
}

/// One Adam step on the batch `x` (rows × [`INPUT`]) with targets `t`; returns the batch's MSE
/// (the loss without its decay term).
fn step(
    net: &Net,
    optimiser: &mut AdamW,
    rng: &mut StdRng,
    config: &TrainConfig,
    x: &Tensor,
    t: &Tensor,
) -> Result<f64, TrainError> {
    let (rows, device) = (x.dim(0)?, x.device());
    let masks = if config.dropout > 0.0 {
        Some((
            mask(rng, (rows, config.hidden), config.dropout, device)?,
            mask(rng, (rows, config.hidden), config.dropout, device)?,
        ))
    } else {
        None
    };
    let y = net.forward(x, masks.as_ref().map(|(a, b)| (a, b)))?;
    let mse = y.sub(t)?.sqr()?.mean_all()?;
    // Adam's L2 weight decay: the gradient of ½ λ ‖θ‖² is λ θ.
    let mut l2 = Tensor::zeros((), DType::F32, device)?;
    for v in &net.vars {
        l2 = (l2 + v.sqr()?.sum_all()?)?;
    }
    let loss = (&mse + (l2 * (0.5 * config.weight_decay))?)?;
    optimiser.backward_step(&loss)?;
    net.flush_subnormals()?;
    Ok(f64::from(mse.to_scalar::<f32>()?))
}

/// The safetensors file of `weights` (in [`NAMES`] order, as [`Net::snapshot`] gives them).
fn safetensors_file(
    weights: &[(Vec<usize>, Vec<f32>)],
    dropout: f64,
) -> Result<Vec<u8>, TrainError> {
    let bytes: Vec<Vec<u8>> = weights
        .iter()
        .map(|(_, w)| w.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let views = NAMES
        .iter()
        .zip(weights)
        .zip(&bytes)
        .map(|((name, (shape, _)), data)| {
            Ok((
                name.to_string(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), data)?,
            ))
        })
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()?;
    // One key only: safetensors writes metadata from a HashMap, whose order would make the
    // file differ between identical runs. The rest of the story is in card.json.
    let metadata: HashMap<String, String> = [("dropout".to_owned(), dropout.to_string())].into();
    Ok(safetensors::serialize(views, Some(metadata))?)
}

/// The training framework's own deterministic forward pass over a safetensors file (read by
/// candle's loader), `rows` inputs of 100 values: the reference the real-time kernel must match.
pub fn framework_forward(
    safetensors: &[u8],
    inputs: &[f32],
    rows: usize,
) -> Result<Vec<f32>, TrainError> {
    let device = Device::Cpu;
    let tensors = candle_core::safetensors::load_buffer(safetensors, &device)?;
    let vars = NAMES
        .iter()
        .map(|name| {
            let t = tensors
                .get(*name)
                .ok_or_else(|| TrainError::Config(format!("tensor `{name}` missing")))?;
            Ok(Var::from_tensor(t)?)
        })
        .collect::<Result<Vec<_>, TrainError>>()?;
    let x = Tensor::from_slice(inputs, (rows, INPUT), &device)?;
    Ok(Net { vars }
        .forward(&x, None)?
        .flatten_all()?
        .to_vec1::<f32>()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DatasetConfig;
    use slipstream_estimator::learned::parse;

    #[test]
    fn short_training_beats_predicting_the_mean_and_the_kernel_matches_candle() {
        let dataset = DatasetConfig::default().generate();
        let config = TrainConfig {
            epochs: 3,
            ..TrainConfig::paper(0.0, 7)
        };
        let mut epochs = Vec::new();
        let trained = train(&dataset, &config, |r| epochs.push(*r)).unwrap();
        assert_eq!(epochs.len(), 3);
        let lowest = epochs
            .iter()
            .min_by(|a, b| a.validation_rmse.total_cmp(&b.validation_rmse))
            .unwrap();
        assert_eq!(
            (trained.best_epoch, trained.best_validation_rmse),
            (lowest.epoch, lowest.validation_rmse)
        );
        let mean = dataset.train.mean_target();
        let bar = dataset.validation.rmse_of_mean(mean);
        assert!(
            trained.best_validation_rmse < 0.5 * bar,
            "validation RMSE {} vs {bar} for the mean",
            trained.best_validation_rmse
        );

        // Random inputs in the range of (λ, μ) pairs, through candle and through the kernel.
        let mut rng = StdRng::seed_from_u64(3);
        let rows = 64;
        let inputs: Vec<f32> = (0..rows * INPUT)
            .map(|_| rng.random_range(0.0..1.2f32))
            .collect();
        let reference = framework_forward(&trained.safetensors, &inputs, rows).unwrap();
        let mut kernel = parse("trained", &trained.safetensors, HIDDEN).unwrap();
        for (i, expected) in reference.iter().enumerate() {
            let got = kernel.forward(&inputs[i * INPUT..(i + 1) * INPUT]);
            assert!(
                (got - expected).abs() <= 1e-5,
                "row {i}: kernel {got} vs candle {expected}"
            );
        }
    }

    #[test]
    fn keep_last_keeps_the_last_epoch_whatever_its_validation() {
        let dataset = DatasetConfig::default().generate();
        let config = TrainConfig {
            epochs: 2,
            keep: Keep::Last,
            ..TrainConfig::paper(0.0, 5)
        };
        let mut epochs = Vec::new();
        let trained = train(&dataset, &config, |r| epochs.push(*r)).unwrap();
        assert_eq!(trained.best_epoch, 2);
        assert_eq!(trained.best_validation_rmse, epochs[1].validation_rmse);
        let best = train(
            &dataset,
            &TrainConfig {
                keep: Keep::Best,
                ..config.clone()
            },
            |_| {},
        )
        .unwrap();
        // Same seed, same epochs: the files differ only if the first epoch was the better.
        assert_eq!(
            best.safetensors == trained.safetensors,
            epochs[1].validation_rmse < epochs[0].validation_rmse
        );
    }

    #[test]
    fn same_seed_same_weights() {
        let dataset = DatasetConfig::default().generate();
        let config = TrainConfig {
            epochs: 1,
            ..TrainConfig::paper(0.075, 3)
        };
        let a = train(&dataset, &config, |_| {}).unwrap();
        let b = train(&dataset, &config, |_| {}).unwrap();
        // Compared as a flag, not printed: the files are 350 kB.
        assert!(
            a.safetensors == b.safetensors,
            "two runs with seed 3 gave different weights"
        );
        let other = train(&dataset, &TrainConfig { seed: 4, ..config }, |_| {}).unwrap();
        assert!(
            a.safetensors != other.safetensors,
            "seeds 3 and 4 gave the same weights"
        );
    }
}
