//! MC dropout (paper eq. 15–16) at real-time cost.
//!
//! Dropout (p = 0.075, inverted scaling 1/(1 − p)) sits after each hidden activation. The
//! input layer is never dropped, so h₁ = relu(W₁x + b₁) is shared by all passes, and so is
//! W₂h₁/(1 − p) + b₂; a pass only subtracts the columns of the ~19 units it drops (those with
//! h₁ = 0 change nothing), and the output drops cost one multiply each. The dropped units are
//! drawn as the gaps between them, Geometric(p), in O(1) from an alias table: the same
//! distribution as a Bernoulli(p) draw per unit, with ~40 draws per pass instead of 500.
//!
//! What a pass costs after that, and how it is kept small (each step gives the same bits as
//! the plain pass-by-pass loop, [`passes_reference`], tested so): a dropped unit's column
//! times its weight is the same in every pass, so it is computed once an estimate; a pass
//! sums layer 2 by row blocks held in registers instead of through memory once per dropped
//! unit; the draws take no unpredictable branch (the alias side by a select, the h₁ = 0
//! units by a count that does not move); and in a batch process the masks themselves, which
//! depend on the seed alone, are read from a stream drawn once for every run
//! ([`super::share_masks_across_runs`]).

use super::masks::{MaskStream, StreamReader};
use super::network::{axpy, dot, dot_of, reduce, Mlp, HIDDEN, LANES};
use super::ModelError;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, SeedableRng};
use std::sync::Arc;

/// Mean and variance of the stochastic passes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McEstimate {
    pub mean: f64,
    /// Sample variance with 1/S.
    pub variance: f64,
}

impl McEstimate {
    /// From the sum and the sum of squares of `passes` outputs.
    fn of_sums(sum: f64, sum_sq: f64, passes: usize) -> Self {
        let s = passes as f64;
        let mean = sum / s;
        Self {
            mean,
            variance: (sum_sq / s - mean * mean).max(0.0),
        }
    }
}

/// A pass's output: `y` (the dot product over layer 2) less the dropped hidden-2 units'
/// terms (`z` after the ReLU), scaled and biased.
#[inline(always)]
fn pass_output(net: &Mlp, y: f32, z: &[f32], dropped: &[u16], inv_keep: f32) -> f64 {
    let mut y = y;
    for &unit in dropped {
        let unit = usize::from(unit);
        y -= net.w3[unit] * z[unit].max(0.0);
    }
    f64::from(y * inv_keep + net.b3)
}

/// Outcomes of a gap: 0 to `HIDDEN`.
const OUTCOMES: usize = HIDDEN + 1;
/// The alias table's length, a power of two above [`OUTCOMES`], so that an index taken as a
/// byte is in bounds by its type.
const TABLE: usize = 256;
const _: () = assert!(OUTCOMES <= TABLE && TABLE == u8::MAX as usize + 1);

/// Draws the gap before the next dropped unit, g ~ Geometric(p) on {0, 1, …}, truncated at
/// `HIDDEN` (a gap that long ends any layer), by Vose's alias method.
#[derive(Debug, Clone)]
pub struct GapSampler {
    /// Per outcome: its acceptance threshold in [0, 2³²] in the high bits, its alias in the
    /// low 16: one load a draw.
    table: Box<[u64; TABLE]>,
}

/// Vose's alias table for the truncated Geometric(p): per outcome, the acceptance threshold
/// in [0, 2³²] and the alias.
fn alias_table(p: f64) -> (Vec<u64>, Vec<u16>) {
    let n = OUTCOMES;
    let mut weights: Vec<f64> = (0..HIDDEN).map(|g| (1.0 - p).powi(g as i32) * p).collect();
    weights.push((1.0 - p).powi(HIDDEN as i32));
    let mut scaled: Vec<f64> = weights.iter().map(|w| w * n as f64).collect();
    let mut alias = vec![0u16; n];
    let (mut small, mut large): (Vec<usize>, Vec<usize>) = (0..n).partition(|&i| scaled[i] < 1.0);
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
    (threshold, alias)
}

impl GapSampler {
    pub fn new(p: f64) -> Self {
        let (threshold, alias) = alias_table(p);
        let mut table = Box::new([0u64; TABLE]);
        for ((entry, t), a) in table.iter_mut().zip(threshold).zip(alias) {
            *entry = t << 16 | u64::from(a);
        }
        Self { table }
    }

    #[inline(always)]
    pub fn gap(&self, rng: &mut Xoshiro256PlusPlus) -> usize {
        self.gap_of(rng.next_u64())
    }

    /// The gap that the random word `u` stands for: its low half picks an outcome, its high
    /// half accepts it or takes the outcome's alias.
    #[inline(always)]
    fn gap_of(&self, u: u64) -> usize {
        // (u mod 2³²) · n / 2³² < n ≤ 256: the byte is the whole index.
        let index = (((u & 0xFFFF_FFFF) * OUTCOMES as u64) >> 32) as u8;
        let entry = self.table[usize::from(index)];
        let alias = (entry & 0xFFFF) as usize;
        // A select, not a branch: which side is taken is as good as random.
        std::hint::select_unpredictable((u >> 32) < entry >> 16, usize::from(index), alias)
    }
}

/// Layer 2's length rounded up to whole vectors, as W₂'s padded columns.
const PADDED: usize = HIDDEN.next_multiple_of(LANES);
/// Rows of layer 2 that a pass sums in registers at a time: eight vectors.
const ROWS: usize = 8 * LANES;
const _: () = assert!(PADDED.is_multiple_of(ROWS));

/// One pass's drops, drawn as a pass-by-pass computation draws them: the hidden-1 units, then
/// the hidden-2 units, each in increasing order.
#[inline(always)]
pub(crate) fn draw_pass(
    gaps: &GapSampler,
    rng: &mut Xoshiro256PlusPlus,
    mut hidden1: impl FnMut(usize),
    mut hidden2: impl FnMut(usize),
) {
    let mut unit = gaps.gap(rng);
    while unit < HIDDEN {
        hidden1(unit);
        unit += 1 + gaps.gap(rng);
    }
    let mut unit = gaps.gap(rng);
    while unit < HIDDEN {
        hidden2(unit);
        unit += 1 + gaps.gap(rng);
    }
}

/// The MC-dropout kernel: S passes over preallocated buffers.
#[derive(Debug, Clone)]
pub struct McDropout {
    passes: usize,
    /// The network's drop rate, as its streams of masks are keyed (1 − (1 − p) is not always
    /// p in f32).
    p: f32,
    seed: u64,
    gaps: GapSampler,
    rng: Xoshiro256PlusPlus,
    /// The process's shared masks of this seed, if it shares them
    /// ([`super::share_masks_across_runs`]).
    shared: Option<Arc<MaskStream>>,
    /// Estimates since the last seeding: where this kernel is in its stream of masks.
    estimate: usize,
    /// Fixed-size, so that a unit below `HIDDEN` indexes it without a bounds check.
    h1: Box<[f32; HIDDEN]>,
    /// The undropped layer-2 input, zero past `HIDDEN` up to `PADDED`.
    base: Vec<f32>,
    z: Vec<f32>,
    /// Per unit, its column of W₂ times −h₁/(1 − p) (`PADDED` floats each), for the units
    /// with h₁ > 0 of the current window: what a pass that drops it adds.
    products: Vec<f32>,
    /// The current pass's hidden-1 drops that change something (h₁ > 0), and its hidden-2
    /// drops, in order; indexed by a byte (a layer drops at most `HIDDEN` < 256 units).
    active: Box<[u16; TABLE]>,
    dropped: Box<[u16; TABLE]>,
}

impl McDropout {
    pub fn new(net: &Mlp, passes: usize, seed: u64) -> Result<Self, ModelError> {
        let shared = MaskStream::shared(seed, passes, net.dropout());
        Self::with_masks(net, passes, seed, shared)
    }

    /// A kernel that reads its masks from `shared` while it reaches, or draws them all.
    pub(crate) fn with_masks(
        net: &Mlp,
        passes: usize,
        seed: u64,
        shared: Option<Arc<MaskStream>>,
    ) -> Result<Self, ModelError> {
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
            p,
            seed,
            gaps: GapSampler::new(f64::from(p)),
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            shared,
            estimate: 0,
            h1: Box::new([0.0; HIDDEN]),
            base: vec![0.0; PADDED],
            z: vec![0.0; PADDED],
            products: vec![0.0; HIDDEN * PADDED],
            active: Box::new([0; TABLE]),
            dropped: Box::new([0; TABLE]),
        })
    }

    pub fn reseed(&mut self, seed: u64) {
        self.rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        self.estimate = 0;
        if seed != self.seed {
            self.seed = seed;
            self.shared = MaskStream::shared(seed, self.passes, self.p);
        }
    }

    /// S stochastic passes on `x`.
    pub fn run(&mut self, net: &Mlp, x: &[f32]) -> McEstimate {
        let _flush = super::FlushToZero::new();
        self.shared_layers(net, x);
        let stream = self.shared.clone();
        let mut masks = self.masks(stream.as_deref());
        self.estimate += 1;
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { passes_avx2(self, net, &mut masks) };
        }
        passes_body(self, net, &mut masks)
    }

    /// What every pass shares: h₁ and the undropped layer-2 input.
    fn shared_layers(&mut self, net: &Mlp, x: &[f32]) {
        net.hidden1(x, &mut self.h1[..]);
        net.layer2(&self.h1[..], 1.0 / (1.0 - self.p), &mut self.base[..HIDDEN]);
    }

    /// This estimate's masks: read from the shared stream while it reaches, drawn here after.
    fn masks<'a>(&mut self, stream: Option<&'a MaskStream>) -> Masks<'a> {
        let Some(stream) = stream else {
            return Masks::Drawn;
        };
        match stream.estimate(self.estimate) {
            Some(read) => Masks::Read(read),
            None => {
                if self.estimate == stream.len() {
                    // Go on from where the stream stops, as if this kernel had drawn it all.
                    self.rng = stream.end();
                }
                Masks::Drawn
            }
        }
    }

    /// Fills `active` and `dropped` with the next pass's drops; says how many of each.
    #[inline(always)]
    fn next_pass(&mut self, masks: &mut Masks) -> (usize, usize) {
        let (mut kept, mut dropped) = (0, 0);
        let (active, dropped_units, h1) = (&mut self.active, &mut self.dropped, &self.h1);
        // Without a branch on h₁ (half the units are 0, as good as at random, and a
        // mispredicted branch costs more than the draw): every unit is written, and the count
        // moves on only for the kept ones.
        let hidden1 = |unit: usize| {
            active[usize::from(kept as u8)] = unit as u16;
            kept += usize::from(h1[unit] > 0.0);
        };
        let hidden2 = |unit: usize| {
            dropped_units[usize::from(dropped as u8)] = unit as u16;
            dropped += 1;
        };
        match masks {
            Masks::Drawn => draw_pass(&self.gaps, &mut self.rng, hidden1, hidden2),
            Masks::Read(read) => read.next_pass(hidden1, hidden2),
        }
        (kept, dropped)
    }
}

/// Where an estimate's masks come from.
enum Masks<'a> {
    Drawn,
    Read(StreamReader<'a>),
}

/// [`passes_body`] in AVX2 intrinsics, the same operations on the same values: the compiler
/// vectorises the ReLU inside the dot product badly (128-bit, with shuffles).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn passes_avx2(mc: &mut McDropout, net: &Mlp, masks: &mut Masks) -> McEstimate {
    use std::arch::x86_64::*;
    const WHOLE: usize = HIDDEN / LANES * LANES;
    let inv_keep = 1.0 / (1.0 - mc.p);
    let stride = net.column_stride();
    debug_assert_eq!(stride, PADDED);
    let (mut sum, mut sum_sq) = (0.0f64, 0.0f64);
    // SAFETY (every load and store below): each pointer is taken from a slice of at least
    // `PADDED` floats, bounds-checked when it is taken, and read or written below `PADDED`.
    unsafe {
        let zero = _mm256_setzero_ps();
        // A dropped unit's column times its weight, −h₁/(1 − p) · W₂[:, unit], is the same in
        // every pass that drops it: computed once for every unit with h₁ > 0.
        for unit in 0..HIDDEN {
            let h = mc.h1[unit];
            if h > 0.0 {
                let c = _mm256_set1_ps(-h * inv_keep);
                let w = net.w2_columns[unit * stride..(unit + 1) * stride].as_ptr();
                let p = mc.products[unit * PADDED..(unit + 1) * PADDED].as_mut_ptr();
                for i in (0..PADDED).step_by(LANES) {
                    _mm256_storeu_ps(p.add(i), _mm256_mul_ps(c, _mm256_loadu_ps(w.add(i))));
                }
            }
        }
        // Layer 2 by row blocks of `ROWS`: a block's sum over the pass's dropped units stays in
        // registers, where a whole layer would go through memory once per dropped unit.
        let w3 = net.w3[..HIDDEN].as_ptr();
        for _ in 0..mc.passes {
            let (kept, dropped) = mc.next_pass(masks);
            let mut acc = zero;
            for lo in (0..PADDED).step_by(ROWS) {
                let b = mc.base[lo..lo + ROWS].as_ptr();
                let mut z: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(b.add(i * LANES)));
                for &unit in &mc.active[..kept] {
                    let at = usize::from(unit) * PADDED + lo;
                    let p = mc.products[at..at + ROWS].as_ptr();
                    for (i, v) in z.iter_mut().enumerate() {
                        *v = _mm256_add_ps(*v, _mm256_loadu_ps(p.add(i * LANES)));
                    }
                }
                let out = mc.z[lo..lo + ROWS].as_mut_ptr();
                for (i, v) in z.iter().enumerate() {
                    // max(z, 0) gives 0 for a NaN z, as f32::max does.
                    let relu = _mm256_max_ps(*v, zero);
                    let row = lo + i * LANES;
                    if row < WHOLE {
                        acc = _mm256_add_ps(acc, _mm256_mul_ps(_mm256_loadu_ps(w3.add(row)), relu));
                    }
                    _mm256_storeu_ps(out.add(i * LANES), relu);
                }
            }
            // `mc.z` holds relu(z) now.
            let z = &mc.z[..HIDDEN];
            let mut lanes = [0.0f32; LANES];
            _mm256_storeu_ps(lanes.as_mut_ptr(), acc);
            let mut tail = 0.0;
            for (w, x) in net.w3[WHOLE..].iter().zip(&z[WHOLE..]) {
                tail += w * x;
            }
            // z ≥ 0 already: the ReLU in `pass_output` changes nothing.
            let y = pass_output(
                net,
                reduce(&lanes) + tail,
                z,
                &mc.dropped[..dropped],
                inv_keep,
            );
            sum += y;
            sum_sq += y * y;
        }
    }
    McEstimate::of_sums(sum, sum_sq, mc.passes)
}

/// The passes, once h₁ and the undropped layer-2 input are in `mc.h1` and `mc.base`: what
/// [`passes_reference`] computes, with the same operations on the same values, so the same
/// bits, and less memory traffic: the first dropped column is added to the base as it is
/// copied, and the ReLU is taken inside the output's dot product instead of being stored.
fn passes_body(mc: &mut McDropout, net: &Mlp, masks: &mut Masks) -> McEstimate {
    let inv_keep = 1.0 / (1.0 - mc.p);
    let stride = net.column_stride();
    let (mut sum, mut sum_sq) = (0.0f64, 0.0f64);
    for _ in 0..mc.passes {
        let (kept, dropped) = mc.next_pass(masks);
        for k in 0..kept {
            let unit = usize::from(mc.active[k]);
            let c = -mc.h1[unit] * inv_keep;
            let column = &net.w2_columns[unit * stride..unit * stride + HIDDEN];
            if k == 0 {
                for ((z, b), w) in mc.z.iter_mut().zip(&mc.base[..HIDDEN]).zip(column) {
                    *z = b + c * w;
                }
            } else {
                axpy(&mut mc.z[..HIDDEN], c, column);
            }
        }
        let z = if kept == 0 {
            &mc.base[..HIDDEN]
        } else {
            &mc.z[..HIDDEN]
        };
        let y = dot_of(&net.w3, z, |z| z.max(0.0));
        let y = pass_output(net, y, z, &mc.dropped[..dropped], inv_keep);
        sum += y;
        sum_sq += y * y;
    }
    McEstimate::of_sums(sum, sum_sq, mc.passes)
}

/// The passes one at a time, drawing as they go, as the kernel computed them before it was made
/// faster: the reference it must equal bit for bit.
pub fn passes_reference(net: &Mlp, x: &[f32], passes: usize, seed: u64) -> McEstimate {
    let _flush = super::FlushToZero::new();
    let keep = 1.0 - net.dropout();
    let inv_keep = 1.0 / keep;
    let gaps = GapSampler::new(f64::from(net.dropout()));
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let (mut h1, mut base) = (vec![0.0; HIDDEN], vec![0.0; HIDDEN]);
    net.hidden1(x, &mut h1);
    net.layer2(&h1, inv_keep, &mut base);
    let stride = net.column_stride();
    let mut z = vec![0.0; HIDDEN];
    let (mut sum, mut sum_sq) = (0.0f64, 0.0f64);
    for _ in 0..passes {
        z.copy_from_slice(&base);
        let mut unit = gaps.gap(&mut rng);
        while unit < HIDDEN {
            let h = h1[unit];
            if h > 0.0 {
                axpy(
                    &mut z,
                    -h * inv_keep,
                    &net.w2_columns[unit * stride..unit * stride + HIDDEN],
                );
            }
            unit += 1 + gaps.gap(&mut rng);
        }
        for z in z.iter_mut() {
            *z = z.max(0.0);
        }
        let mut y = dot(&net.w3, &z);
        let mut unit = gaps.gap(&mut rng);
        while unit < HIDDEN {
            y -= net.w3[unit] * z[unit];
            unit += 1 + gaps.gap(&mut rng);
        }
        let y = f64::from(y * inv_keep + net.b3);
        sum += y;
        sum_sq += y * y;
    }
    McEstimate::of_sums(sum, sum_sq, passes)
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
    McEstimate::of_sums(sum, sum_sq, passes)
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

    fn shipped_dropout() -> Mlp {
        crate::learned::load(
            crate::learned::NetworkKind::Dropout,
            &crate::learned::ModelSource::Shipped,
        )
        .unwrap()
    }

    /// Windows of a braking wheel: slips rising to a peak and past it, μ on a curve.
    fn windows(count: usize) -> Vec<Vec<f32>> {
        (0..count)
            .map(|k| {
                (0..INPUT / 2)
                    .flat_map(|i| {
                        let slip = 0.01 + 0.004 * ((i + 3 * k) % 60) as f32;
                        [slip, 0.8 * (1.0 - (-20.0 * slip).exp()) - 0.3 * slip]
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn kernel_equals_the_pass_by_pass_reference_to_the_bit() {
        let mut cases = vec![(shipped_dropout(), windows(40))];
        for seed in [1, 2, 3] {
            let (net, x) = random_net(seed);
            cases.push((net, vec![x]));
        }
        for (n, (net, xs)) in cases.iter().enumerate() {
            for (k, x) in xs.iter().enumerate() {
                for passes in [2, 7, 100] {
                    let seed = 1000 * n as u64 + k as u64;
                    let kernel = McDropout::new(net, passes, seed).unwrap().run(net, x);
                    let portable = {
                        let mut mc = McDropout::new(net, passes, seed).unwrap();
                        let _flush = crate::learned::FlushToZero::new();
                        mc.shared_layers(net, x);
                        passes_body(&mut mc, net, &mut Masks::Drawn)
                    };
                    let reference = passes_reference(net, x, passes, seed);
                    let bits = |e: McEstimate| (e.mean.to_bits(), e.variance.to_bits());
                    assert_eq!(
                        bits(kernel),
                        bits(reference),
                        "network {n}, window {k}, {passes} passes: {kernel:?} vs {reference:?}"
                    );
                    assert_eq!(bits(portable), bits(reference), "portable, network {n}");
                }
            }
        }
        // One kernel over consecutive windows draws on from where it stopped: its second answer
        // is not a freshly seeded kernel's.
        let (net, xs) = &cases[0];
        let mut mc = McDropout::new(net, 100, 5).unwrap();
        let first = mc.run(net, &xs[0]);
        let second = mc.run(net, &xs[1]);
        assert_eq!(first, passes_reference(net, &xs[0], 100, 5));
        assert_ne!(
            second,
            passes_reference(net, &xs[1], 100, 5),
            "the stream went on"
        );
    }

    #[test]
    fn masks_read_from_a_shared_stream_give_the_answers_drawn_masks_give() {
        let net = shipped_dropout();
        let xs = windows(7);
        // Two chunks: 128 estimates read, then drawn from where the stream stops.
        let stream = Arc::new(MaskStream::new(1, 100, net.dropout(), 2));
        let estimates = stream.len() + 40;
        let mut drawn = McDropout::with_masks(&net, 100, 1, None).unwrap();
        let mut restarted = McDropout::with_masks(&net, 100, 1, None).unwrap();
        let mut first = McDropout::with_masks(&net, 100, 1, Some(Arc::clone(&stream))).unwrap();
        let mut second = McDropout::with_masks(&net, 100, 1, Some(stream)).unwrap();
        for k in 0..estimates {
            let x = &xs[k % xs.len()];
            assert_eq!(first.run(&net, x), drawn.run(&net, x), "estimate {k}");
            // A second run over the same stream, started again halfway through the first's
            // chunk, reads the masks from the start.
            if k == 50 {
                second.reseed(1);
                restarted.reseed(1);
            }
            assert_eq!(second.run(&net, x), restarted.run(&net, x), "estimate {k}");
        }
    }

    #[test]
    fn kernel_is_deterministic_for_a_seed() {
        let (net, x) = random_net(5);
        let run = |seed| McDropout::new(&net, 100, seed).unwrap().run(&net, &x);
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn the_packed_table_draws_what_the_two_tables_draw() {
        let p = 0.075;
        let (threshold, alias) = alias_table(p);
        let sampler = GapSampler::new(p);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(17);
        let mut aliased = 0;
        for _ in 0..1_000_000 {
            let u = rng.next_u64();
            let index = (((u & 0xFFFF_FFFF) * OUTCOMES as u64) >> 32) as usize;
            let expected = if (u >> 32) < threshold[index] {
                index
            } else {
                aliased += 1;
                usize::from(alias[index])
            };
            assert_eq!(sampler.gap_of(u), expected, "u = {u:#x}");
        }
        assert!(aliased > 100_000, "the alias side is exercised: {aliased}");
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
