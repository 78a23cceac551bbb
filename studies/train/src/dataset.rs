//! The training set (paper §3.1, docs/learning.md#the-diagonal-dataset): Burckhardt curves along the diagonal of the friction
//! cube, sampled at 1000 slips with noisy friction, cut into windows of 50 points.

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::Serialize;
use slipstream_plant::Friction;
use slipstream_schemas::SurfaceCode;

/// How the dataset is made.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetConfig {
    /// Curves along the cube diagonal.
    pub curves: usize,
    /// (c1, c2, c3) at the two ends of the diagonal.
    pub diagonal_start: [f64; 3],
    pub diagonal_end: [f64; 3],
    /// Slip points per curve on [0, 1].
    pub points: usize,
    /// Standard deviation of the noise added to μ.
    pub friction_noise: f64,
    /// Points per window (pairs fed to the network).
    pub window: usize,
    /// Curves for training, validation and test (the rest of `curves`).
    pub train_curves: usize,
    pub validation_curves: usize,
    /// Seed of the split and of the noise.
    pub seed: u64,
    /// Whether the pairs inside the training windows are shuffled (validation, test and the
    /// references keep the live order): a network trained so answers the same whatever the
    /// pairs' order, as the authors' published networks nearly do (their dataset builder has
    /// the option).
    #[serde(skip_serializing_if = "WindowShuffle::is_off")]
    pub shuffle_window: WindowShuffle,
    /// How the curves are split into training, validation and test.
    #[serde(skip_serializing_if = "SplitRule::is_blocks")]
    pub split: SplitRule,
}

/// How the diagonal's curves are split (docs/learning.md#split).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum SplitRule {
    /// One validation and one test curve drawn at random from each block of the diagonal; the
    /// two end curves always train.
    #[default]
    Blocks,
    /// Held-out curves evenly spaced along the diagonal from its first curve, test and
    /// validation taking turns, no randomness: the rule of the authors' dataset builder, which
    /// holds out the snow-like end curve 0 for test.
    Spaced,
}

impl SplitRule {
    pub fn is_blocks(&self) -> bool {
        *self == Self::Blocks
    }
}

/// How the pairs inside the training windows are ordered (docs/learning.md#training-recipe).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum WindowShuffle {
    /// The live order, newest pair first (the paper's).
    #[default]
    Off,
    /// Every window's pairs in a random order of its own (the authors' `--shuffleWindow`).
    All,
    /// Every window twice: once in the live order and once shuffled.
    Copy,
    /// Every other window shuffled, the rest in the live order (as many windows as `Off`).
    Half,
}

impl WindowShuffle {
    pub fn is_off(&self) -> bool {
        *self == Self::Off
    }

    /// `windows` ordered as this says, with `rng` for the permutations.
    pub fn apply(self, windows: &mut Windows, rng: &mut StdRng) {
        match self {
            Self::Off => {}
            Self::All => windows.shuffle_pairs(rng),
            Self::Copy => {
                let mut shuffled = windows.clone();
                shuffled.shuffle_pairs(rng);
                windows.append(shuffled);
            }
            Self::Half => windows.shuffle_pairs_of(rng, |k| k % 2 == 1),
        }
    }
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            curves: 35,
            diagonal_start: [0.19, 94.93, 0.06],
            diagonal_end: [2.0, 6.0, 0.7],
            points: 1000,
            friction_noise: 0.005,
            window: 50,
            train_curves: 25,
            validation_curves: 5,
            seed: 1,
            shuffle_window: WindowShuffle::Off,
            split: SplitRule::Blocks,
        }
    }
}

/// Windows and their targets, row-major: `inputs` holds `2 × window` values per window.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Windows {
    pub inputs: Vec<f32>,
    pub targets: Vec<f32>,
    /// Index of the curve each window comes from (into the diagonal, or the surface code).
    pub curve: Vec<u16>,
}

impl Windows {
    /// Permutes the (λ, μ) pairs inside every window, each window its own permutation.
    pub fn shuffle_pairs(&mut self, rng: &mut StdRng) {
        self.shuffle_pairs_of(rng, |_| true);
    }

    /// Permutes the pairs inside the windows whose index `pick` chooses.
    pub fn shuffle_pairs_of(&mut self, rng: &mut StdRng, pick: impl Fn(usize) -> bool) {
        let n = self.len();
        if n == 0 {
            return;
        }
        let width = self.inputs.len() / n;
        for (_, window) in self
            .inputs
            .chunks_exact_mut(width)
            .enumerate()
            .filter(|(k, _)| pick(*k))
        {
            for i in (1..width / 2).rev() {
                let j = rng.random_range(0..=i);
                window.swap(2 * i, 2 * j);
                window.swap(2 * i + 1, 2 * j + 1);
            }
        }
    }

    pub fn len(&self) -> usize {
        self.targets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// SHA-256 of every window, target and curve index, in order (hex): what a training card
    /// records, so that a change that alters the windows a recipe collects shows without
    /// training again.
    pub fn sha256(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut hash = Sha256::new();
        for x in self.inputs.iter().chain(&self.targets) {
            hash.update(x.to_le_bytes());
        }
        for c in &self.curve {
            hash.update(c.to_le_bytes());
        }
        hash.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Moves the windows of `other` to the end of these.
    pub fn append(&mut self, mut other: Windows) {
        self.inputs.append(&mut other.inputs);
        self.targets.append(&mut other.targets);
        self.curve.append(&mut other.curve);
    }

    /// Input of window `i`.
    pub fn input(&self, i: usize) -> &[f32] {
        let width = self.inputs.len() / self.targets.len().max(1);
        &self.inputs[i * width..(i + 1) * width]
    }

    /// Mean of the targets.
    pub fn mean_target(&self) -> f64 {
        self.targets.iter().map(|t| f64::from(*t)).sum::<f64>() / self.len() as f64
    }

    /// RMSE of predicting the mean target, the bar a network must clear.
    pub fn rmse_of_mean(&self, mean: f64) -> f64 {
        let sq: f64 = self
            .targets
            .iter()
            .map(|t| (f64::from(*t) - mean).powi(2))
            .sum();
        (sq / self.len() as f64).sqrt()
    }
}

/// Which curves went where.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Split {
    pub train: Vec<usize>,
    pub validation: Vec<usize>,
    pub test: Vec<usize>,
}

/// The whole dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub config: DatasetConfig,
    pub split: Split,
    pub train: Windows,
    pub validation: Windows,
    pub test: Windows,
    /// The reference surfaces, kept out of training.
    pub dry: Windows,
    pub wet: Windows,
    pub snow: Windows,
}

impl DatasetConfig {
    /// Burckhardt parameters of diagonal curve `i`.
    pub fn curve(&self, i: usize) -> Friction {
        let t = i as f64 / (self.curves - 1).max(1) as f64;
        let [a, b] = [self.diagonal_start, self.diagonal_end];
        let lerp = |k: usize| a[k] + t * (b[k] - a[k]);
        Friction::Burckhardt {
            c1: lerp(0),
            c2: lerp(1),
            c3: lerp(2),
        }
    }

    /// Windows per curve.
    pub fn windows_per_curve(&self) -> usize {
        self.points - self.window + 1
    }

    /// Generates the dataset; the same configuration gives the same bytes.
    pub fn generate(&self) -> Dataset {
        let mut rng = StdRng::seed_from_u64(self.seed);
        // The block split draws from the generator even when another rule is used, so that the
        // noise is the same under either rule.
        let blocks = self.split(&mut rng);
        let split = match self.split {
            SplitRule::Blocks => blocks,
            SplitRule::Spaced => self.spaced_split(),
        };

        // Noise is drawn per curve in a fixed order (diagonal, then D, W, S) so that a curve's
        // windows do not depend on the split.
        let noise = Normal::new(0.0, self.friction_noise).expect("finite noise");
        let mut noisy: Vec<Vec<(f32, f32)>> = Vec::with_capacity(self.curves + 3);
        let references = [
            SurfaceCode::DryAsphalt,
            SurfaceCode::WetAsphalt,
            SurfaceCode::Snow,
        ];
        let mut frictions: Vec<Friction> = (0..self.curves).map(|i| self.curve(i)).collect();
        frictions.extend(
            references
                .iter()
                .map(|s| Friction::of_surface(*s).expect("named surface")),
        );
        for friction in &frictions {
            noisy.push(self.sample(friction, &noise, &mut rng));
        }
        let windows = |curves: &[usize]| {
            let mut w = Windows::default();
            for &c in curves {
                self.cut(&noisy[c], frictions[c].optimum().slip, c as u16, &mut w);
            }
            w
        };
        let mut train = windows(&split.train);
        // Its own generator, so that everything else is as without the option.
        self.shuffle_window.apply(
            &mut train,
            &mut StdRng::seed_from_u64(self.seed ^ 0x5348_5546),
        );
        Dataset {
            train,
            validation: windows(&split.validation),
            test: windows(&split.test),
            dry: windows(&[self.curves]),
            wet: windows(&[self.curves + 1]),
            snow: windows(&[self.curves + 2]),
            split,
            config: self.clone(),
        }
    }

    /// Splits the curves by block along the diagonal: the curves are cut into as many
    /// consecutive blocks as there are validation curves, and each block gives one validation
    /// and one test curve drawn at random. The two end curves always train, so every held-out
    /// curve lies between trained ones, as the reference surfaces do; a purely random split can
    /// hold out an end of the diagonal and then scores extrapolation instead.
    fn split(&self, rng: &mut StdRng) -> Split {
        let held_out = self.curves - self.train_curves;
        let test_curves = held_out - self.validation_curves;
        let blocks = self.validation_curves.max(test_curves).max(1);
        let (mut validation, mut test) = (Vec::new(), Vec::new());
        for b in 0..blocks {
            let lo = (b * self.curves / blocks).max(1);
            let hi = ((b + 1) * self.curves / blocks).min(self.curves - 1);
            let mut candidates: Vec<usize> = (lo..hi).collect();
            for i in (1..candidates.len()).rev() {
                candidates.swap(i, rng.random_range(0..=i));
            }
            let mut picks = candidates.into_iter();
            if validation.len() < self.validation_curves {
                validation.extend(picks.next());
            }
            if test.len() < test_curves {
                test.extend(picks.next());
            }
        }
        validation.sort_unstable();
        test.sort_unstable();
        let train = (0..self.curves)
            .filter(|c| !validation.contains(c) && !test.contains(c))
            .collect();
        Split {
            train,
            validation,
            test,
        }
    }

    /// The authors' rule: every `curves / held-out`-th curve from curve 0 is held out, the
    /// middle ones returned to training until as many remain as are held out, and the held-out
    /// curves go to test and validation in turn, test first.
    fn spaced_split(&self) -> Split {
        let held_out = self.curves - self.train_curves;
        let test_curves = held_out - self.validation_curves;
        let step = (self.curves / held_out.max(1)).max(1);
        let mut picked: Vec<usize> = (0..self.curves).step_by(step).collect();
        while picked.len() > held_out {
            picked.remove(picked.len() / 2);
        }
        let turn = (held_out / test_curves.max(1)).max(1);
        let (mut validation, mut test) = (Vec::new(), Vec::new());
        for (k, &c) in picked.iter().enumerate() {
            if k % turn == 0 && test.len() < test_curves {
                test.push(c);
            } else {
                validation.push(c);
            }
        }
        let train = (0..self.curves).filter(|c| !picked.contains(c)).collect();
        Split {
            train,
            validation,
            test,
        }
    }

    fn sample(
        &self,
        friction: &Friction,
        noise: &Normal<f64>,
        rng: &mut StdRng,
    ) -> Vec<(f32, f32)> {
        (0..self.points)
            .map(|k| {
                let slip = k as f64 / (self.points - 1) as f64;
                (slip as f32, (friction.mu(slip) + noise.sample(rng)) as f32)
            })
            .collect()
    }

    /// Cuts windows of consecutive points, stride 1. Each window is laid out like the live
    /// delay line, newest first: the highest slip first, as in a braking transient where the
    /// slip rises through the curve.
    fn cut(&self, curve: &[(f32, f32)], optimal_slip: f64, id: u16, out: &mut Windows) {
        for start in 0..self.windows_per_curve() {
            for &(slip, friction) in curve[start..start + self.window].iter().rev() {
                out.inputs.push(slip);
                out.inputs.push(friction);
            }
            out.targets.push(optimal_slip as f32);
            out.curve.push(id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shuffled_windows_keep_their_pairs_and_nothing_else_changes() {
        let plain = DatasetConfig::default().generate();
        let shuffled = DatasetConfig {
            shuffle_window: WindowShuffle::All,
            ..DatasetConfig::default()
        }
        .generate();
        assert_eq!(plain.validation, shuffled.validation);
        assert_eq!(plain.test, shuffled.test);
        assert_eq!(plain.dry, shuffled.dry);
        assert_eq!(plain.train.targets, shuffled.train.targets);
        let pairs = |w: &[f32]| {
            let mut p: Vec<(u32, u32)> = w
                .chunks_exact(2)
                .map(|p| (p[0].to_bits(), p[1].to_bits()))
                .collect();
            p.sort_unstable();
            p
        };
        let width = plain.train.inputs.len() / plain.train.len();
        let mut reordered = 0;
        for (a, b) in plain
            .train
            .inputs
            .chunks_exact(width)
            .zip(shuffled.train.inputs.chunks_exact(width))
        {
            assert_eq!(pairs(a), pairs(b), "a window lost or split a pair");
            reordered += usize::from(a != b);
        }
        assert!(
            reordered > plain.train.len() * 9 / 10,
            "{reordered} windows reordered"
        );
    }

    #[test]
    fn copy_and_half_keep_windows_in_the_live_order_beside_shuffled_ones() {
        let plain = DatasetConfig::default().generate();
        let all = DatasetConfig {
            shuffle_window: WindowShuffle::All,
            ..DatasetConfig::default()
        }
        .generate();
        let copy = DatasetConfig {
            shuffle_window: WindowShuffle::Copy,
            ..DatasetConfig::default()
        }
        .generate();
        let n = plain.train.len();
        assert_eq!(copy.train.len(), 2 * n);
        assert_eq!(copy.validation, plain.validation);
        assert_eq!(copy.test, plain.test);
        let width = plain.train.inputs.len() / n;
        // The first half is the live order, the second the same windows shuffled as `All` does.
        assert_eq!(copy.train.inputs[..n * width], plain.train.inputs[..]);
        assert_eq!(copy.train.inputs[n * width..], all.train.inputs[..]);
        assert_eq!(copy.train.targets[..n], plain.train.targets[..]);
        assert_eq!(copy.train.targets[n..], plain.train.targets[..]);
        let half = DatasetConfig {
            shuffle_window: WindowShuffle::Half,
            ..DatasetConfig::default()
        }
        .generate();
        assert_eq!(half.train.len(), n);
        assert_eq!(half.train.targets, plain.train.targets);
        let (mut kept, mut moved) = (0, 0);
        for (k, (a, b)) in plain
            .train
            .inputs
            .chunks_exact(width)
            .zip(half.train.inputs.chunks_exact(width))
            .enumerate()
        {
            if k % 2 == 0 {
                assert_eq!(a, b, "window {k} is in the live order");
                kept += 1;
            } else {
                moved += usize::from(a != b);
            }
        }
        assert!(
            moved > kept * 9 / 10,
            "{moved} of {} odd windows reordered",
            n - kept
        );
    }

    #[test]
    fn counts_are_those_of_the_paper() {
        let d = DatasetConfig::default().generate();
        assert_eq!(d.config.windows_per_curve(), 951);
        assert_eq!(
            (d.train.len(), d.validation.len(), d.test.len()),
            (23_775, 4_755, 4_755)
        );
        assert_eq!(d.train.len() + d.validation.len() + d.test.len(), 33_285);
        assert_eq!((d.dry.len(), d.wet.len(), d.snow.len()), (951, 951, 951));
        assert_eq!(d.train.inputs.len(), 23_775 * 100);
    }

    #[test]
    fn no_test_curve_is_trained_on() {
        let d = DatasetConfig::default().generate();
        let trained: std::collections::BTreeSet<u16> = d.train.curve.iter().copied().collect();
        assert_eq!(trained.len(), 25);
        for held_out in d.test.curve.iter().chain(&d.validation.curve) {
            assert!(!trained.contains(held_out));
        }
        // And the windows themselves (same λ grid, so compare the friction values).
        let train_rows: std::collections::HashSet<Vec<u32>> = (0..d.train.len())
            .map(|i| d.train.input(i).iter().map(|x| x.to_bits()).collect())
            .collect();
        assert!((0..d.test.len()).all(|i| !train_rows.contains(
            &d.test
                .input(i)
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        )));
    }

    #[test]
    fn windows_are_newest_first_and_seeded() {
        let config = DatasetConfig::default();
        let d = config.generate();
        let w = d.train.input(0);
        assert_eq!(w.len(), 100);
        assert!(
            w[0] > w[2],
            "slip descends along the window: {} then {}",
            w[0],
            w[2]
        );
        assert_eq!(d.train, config.generate().train);
        let other = DatasetConfig { seed: 2, ..config }.generate();
        assert_ne!(d.split, other.split);
        // The diagonal spans λ* from snow-like to cobblestone-like.
        assert!((config.curve(0).optimum().slip - 0.060).abs() < 1e-3);
        assert!(config.curve(34).optimum().slip > 0.45);
        // Held-out curves are inside the trained range.
        assert!(d.split.train.contains(&0) && d.split.train.contains(&34));
        assert_eq!((d.split.validation.len(), d.split.test.len()), (5, 5));
    }

    #[test]
    fn the_spaced_split_is_the_authors_and_keeps_the_noise() {
        let blocks = DatasetConfig::default();
        let spaced = DatasetConfig {
            split: SplitRule::Spaced,
            ..blocks.clone()
        };
        let d = spaced.generate();
        // The curves of the authors' dataset (35 curves, 5 validation, 5 test).
        assert_eq!(d.split.test, [0, 6, 12, 24, 30]);
        assert_eq!(d.split.validation, [3, 9, 21, 27, 33]);
        assert_eq!(d.split.train.len(), 25);
        assert!(d.split.train.contains(&34) && !d.split.train.contains(&0));
        assert_eq!(
            (d.train.len(), d.validation.len(), d.test.len()),
            (23_775, 4_755, 4_755)
        );
        // The seed moves nothing: no draw.
        assert_eq!(
            DatasetConfig { seed: 7, ..spaced }.generate().split,
            d.split
        );
        // A curve's windows are the same under either rule (the same noise).
        let b = blocks.generate();
        let first = |w: &Windows, curve: u16| {
            let i = w
                .curve
                .iter()
                .position(|&c| c == curve)
                .expect("curve present");
            w.input(i).to_vec()
        };
        assert_eq!(first(&d.train, 34), first(&b.train, 34));
        assert_eq!(d.dry, b.dry);
    }
}
