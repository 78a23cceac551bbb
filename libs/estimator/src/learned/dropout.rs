//! MC dropout (paper eq. 15–16) at real-time cost.
//!
//! Dropout (p = 0.075, inverted scaling 1/(1 − p)) sits after each hidden activation. The
//! input layer is never dropped, so h₁ = relu(W₁x + b₁) is shared by all passes, and so is
//! W₂h₁/(1 − p) + b₂; a pass only subtracts the columns of the ~19 units it drops (those with
//! h₁ = 0 change nothing), and the output drops cost one multiply each. The dropped units are
//! drawn as the gaps between them, Geometric(p), in O(1) from an alias table: the same
//! distribution as a Bernoulli(p) draw per unit, with ~40 draws per pass instead of 500.

use super::network::{axpy, dot, Mlp, HIDDEN};
use super::ModelError;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, SeedableRng};

/// Mean and variance of the stochastic passes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McEstimate {
    pub mean: f64,
    /// Sample variance with 1/S.
    pub variance: f64,
}

/// Draws the gap before the next dropped unit, g ~ Geometric(p) on {0, 1, …}, truncated at
/// `HIDDEN` (a gap that long ends any layer), by Vose's alias method.
#[derive(Debug, Clone)]
pub struct GapSampler {
    /// Acceptance thresholds in [0, 2³²].
    threshold: Vec<u64>,
    alias: Vec<u16>,
}

impl GapSampler {
    pub fn new(p: f64) -> Self {
        let n = HIDDEN + 1;
        let mut weights: Vec<f64> = (0..HIDDEN).map(|g| (1.0 - p).powi(g as i32) * p).collect();
        weights.push((1.0 - p).powi(HIDDEN as i32));
        let mut scaled: Vec<f64> = weights.iter().map(|w| w * n as f64).collect();
        let mut alias = vec![0u16; n];
        let (mut small, mut large): (Vec<usize>, Vec<usize>) =
            (0..n).partition(|&i| scaled[i] < 1.0);
        while let (Some(&s), Some(&l)) = (small.last(), large.last()) {
            small.pop();
            alias[s] = l as u16;
            scaled[l] -= 1.0 - scaled[s];
            if scaled[l] < 1.0 {
                large.pop();
                small.push(l);
            }
        }
        // Leftovers are 1 up to rounding.
        for i in small.into_iter().chain(large) {
            scaled[i] = 1.0;
        }
        let threshold = scaled
            .iter()
            .map(|s| (s.clamp(0.0, 1.0) * 4_294_967_296.0).round() as u64)
            .collect();
        Self { threshold, alias }
    }

    #[inline(always)]
    pub fn gap(&self, rng: &mut Xoshiro256PlusPlus) -> usize {
        let u = rng.next_u64();
        let index = (((u & 0xFFFF_FFFF) * self.threshold.len() as u64) >> 32) as usize;
        if (u >> 32) < self.threshold[index] {
            index
        } else {
            usize::from(self.alias[index])
        }
    }
}

/// The MC-dropout kernel: S passes over preallocated buffers.
#[derive(Debug, Clone)]
pub struct McDropout {
    passes: usize,
    keep: f32,
    gaps: GapSampler,
    rng: Xoshiro256PlusPlus,
    h1: Vec<f32>,
    base: Vec<f32>,
    z: Vec<f32>,
}

impl McDropout {
    pub fn new(net: &Mlp, passes: usize, seed: u64) -> Result<Self, ModelError> {
        let p = net.dropout();
        if !(p > 0.0 && p < 1.0) {
            return Err(ModelError::NoDropout { p });
        }
        if passes < 2 {
            return Err(ModelError::Passes(passes));
        }
        if net.hidden() != HIDDEN {
            return Err(ModelError::DropoutWidth {
                found: net.hidden(),
            });
        }
        Ok(Self {
            passes,
            keep: 1.0 - p,
            gaps: GapSampler::new(f64::from(p)),
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            h1: vec![0.0; HIDDEN],
            base: vec![0.0; HIDDEN],
            z: vec![0.0; HIDDEN],
        })
    }

    pub fn reseed(&mut self, seed: u64) {
        self.rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    }

    /// S stochastic passes on `x`.
    pub fn run(&mut self, net: &Mlp, x: &[f32]) -> McEstimate {
        let _flush = super::FlushToZero::new();
        net.hidden1(x, &mut self.h1);
        net.layer2(&self.h1, 1.0 / self.keep, &mut self.base);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { passes_avx2(self, net) };
        }
        passes_body(self, net)
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn passes_avx2(mc: &mut McDropout, net: &Mlp) -> McEstimate {
    passes_body(mc, net)
}

/// The passes, once h₁ and the undropped layer-2 input are in `mc.h1` and `mc.base`.
#[inline(always)]
fn passes_body(mc: &mut McDropout, net: &Mlp) -> McEstimate {
    let inv_keep = 1.0 / mc.keep;
    let (mut sum, mut sum_sq) = (0.0f64, 0.0f64);
    for _ in 0..mc.passes {
        mc.z.copy_from_slice(&mc.base);
        let mut unit = mc.gaps.gap(&mut mc.rng);
        while unit < HIDDEN {
            let h = mc.h1[unit];
            if h > 0.0 {
                axpy(
                    &mut mc.z,
                    -h * inv_keep,
                    &net.w2_columns[unit * HIDDEN..(unit + 1) * HIDDEN],
                );
            }
            unit += 1 + mc.gaps.gap(&mut mc.rng);
        }
        for z in mc.z.iter_mut() {
            *z = z.max(0.0);
        }
        let mut y = dot(&net.w3, &mc.z);
        let mut unit = mc.gaps.gap(&mut mc.rng);
        while unit < HIDDEN {
            y -= net.w3[unit] * mc.z[unit];
            unit += 1 + mc.gaps.gap(&mut mc.rng);
        }
        let y = f64::from(y * inv_keep + net.b3);
        sum += y;
        sum_sq += y * y;
    }
    let s = mc.passes as f64;
    let mean = sum / s;
    McEstimate {
        mean,
        variance: (sum_sq / s - mean * mean).max(0.0),
    }
}

/// Plain MC dropout, as a general framework computes it: a Bernoulli(p) draw per unit and the
/// full dense layers for every pass. The reference the kernel is checked against.
pub fn dense_mc_dropout(net: &Mlp, x: &[f32], passes: usize, seed: u64) -> McEstimate {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let p = net.dropout();
    let keep = 1.0 - p;
    let mut uniform = move || (rng.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0);
    let mut h1 = vec![0.0; HIDDEN];
    net.hidden1(x, &mut h1);
    let (mut sum, mut sum_sq) = (0.0, 0.0);
    for _ in 0..passes {
        let dropped1: Vec<f32> = h1
            .iter()
            .map(|h| if uniform() < p { 0.0 } else { h / keep })
            .collect();
        let mut h2 = vec![0.0; HIDDEN];
        net.layer2_dense(&dropped1, &mut h2);
        let dropped2: Vec<f32> = h2
            .iter()
            .map(|h| {
                if uniform() < p {
                    0.0
                } else {
                    h.max(0.0) / keep
                }
            })
            .collect();
        let y = f64::from(dot(&net.w3, &dropped2) + net.b3);
        sum += y;
        sum_sq += y * y;
    }
    let mean = sum / passes as f64;
    McEstimate {
        mean,
        variance: (sum_sq / passes as f64 - mean * mean).max(0.0),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::learned::{INPUT, REDUCED_HIDDEN};

    #[test]
    fn mc_dropout_refuses_a_network_of_another_width() {
        let h = REDUCED_HIDDEN;
        let narrow = Mlp::from_parts(
            vec![0.1; h * INPUT],
            vec![0.0; h],
            vec![0.1; h * h],
            vec![0.0; h],
            vec![0.1; h],
            0.0,
            0.075,
        );
        let err = McDropout::new(&narrow, 100, 1).unwrap_err();
        assert_eq!(err, ModelError::DropoutWidth { found: h });
        assert!(err.to_string().contains("250 hidden units"), "{err}");
    }

    /// A network with random weights of a trained one's scale, and a window of plausible pairs.
    pub(crate) fn random_net(seed: u64) -> (Mlp, Vec<f32>) {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut uniform = |n: usize, bound: f32| -> Vec<f32> {
            (0..n)
                .map(|_| ((rng.next_u32() >> 8) as f32 / 16_777_216.0 * 2.0 - 1.0) * bound)
                .collect()
        };
        let w1 = uniform(HIDDEN * INPUT, 0.3);
        let b1 = uniform(HIDDEN, 0.1);
        let w2 = uniform(HIDDEN * HIDDEN, 0.12);
        let b2 = uniform(HIDDEN, 0.1);
        let w3 = uniform(HIDDEN, 0.12);
        let x: Vec<f32> = uniform(INPUT, 1.0).iter().map(|v| v.abs()).collect();
        (Mlp::from_parts(w1, b1, w2, b2, w3, 0.05, 0.075), x)
    }

    #[test]
    fn kernel_draws_the_dense_mc_dropout_distribution() {
        let (net, x) = random_net(11);
        let seeds = 300u64;
        let (mut kernel_means, mut dense_means, mut kernel_vars, mut dense_vars) =
            (vec![], vec![], vec![], vec![]);
        for seed in 0..seeds {
            let mut mc = McDropout::new(&net, 100, seed).unwrap();
            let k = mc.run(&net, &x);
            let d = dense_mc_dropout(&net, &x, 100, 1_000_000 + seed);
            kernel_means.push(k.mean);
            dense_means.push(d.mean);
            kernel_vars.push(k.variance);
            dense_vars.push(d.variance);
        }
        let stats = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
            (m, (var / v.len() as f64).sqrt())
        };
        let (km, kse) = stats(&kernel_means);
        let (dm, dse) = stats(&dense_means);
        assert!(
            (km - dm).abs() < 4.0 * (kse * kse + dse * dse).sqrt(),
            "mean {km} ± {kse} vs {dm} ± {dse}"
        );
        let (kv, kvse) = stats(&kernel_vars);
        let (dv, dvse) = stats(&dense_vars);
        assert!(
            (kv - dv).abs() < 4.0 * (kvse * kvse + dvse * dvse).sqrt(),
            "variance {kv} ± {kvse} vs {dv} ± {dvse}"
        );
        // The spread is real: dropout moves the output.
        assert!(dv > 1e-6, "{dv}");
        // A wrong drop rate would show: p = 0.15 gives a clearly larger variance.
        let (mut wide, _) = random_net(11);
        wide.dropout = 0.15;
        let wide_var: f64 = (0..seeds)
            .map(|s| dense_mc_dropout(&wide, &x, 100, s).variance)
            .sum::<f64>()
            / seeds as f64;
        assert!(wide_var > dv + 8.0 * dvse, "{wide_var} vs {dv}");
    }

    #[test]
    fn kernel_is_deterministic_for_a_seed() {
        let (net, x) = random_net(5);
        let run = |seed| McDropout::new(&net, 100, seed).unwrap().run(&net, &x);
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn gaps_have_the_geometric_distribution() {
        let p = 0.075;
        let sampler = GapSampler::new(p);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let n = 2_000_000;
        let mut counts = vec![0u64; HIDDEN + 1];
        for _ in 0..n {
            counts[sampler.gap(&mut rng)] += 1;
        }
        for g in [0usize, 1, 5, 12, 30] {
            let expected = (1.0 - p).powi(g as i32) * p;
            let observed = counts[g] as f64 / n as f64;
            let sd = (expected * (1.0 - expected) / n as f64).sqrt();
            assert!(
                (observed - expected).abs() < 5.0 * sd,
                "gap {g}: {observed} vs {expected}"
            );
        }
        // Per-unit drop rate: units dropped per unit of layer walked.
        let mean_gap: f64 = counts
            .iter()
            .enumerate()
            .map(|(g, c)| g as f64 * *c as f64)
            .sum::<f64>()
            / n as f64;
        assert!(
            (1.0 / (1.0 + mean_gap) - p).abs() < 1e-3,
            "mean gap {mean_gap}"
        );
    }
}
