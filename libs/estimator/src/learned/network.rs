//! The MLP 100 → H → H → 1 (ReLU) and its deterministic forward pass, in f32 like training:
//! H = 250 for the paper's networks, fewer for the reduced one.

/// Inputs: 50 interleaved (λ, μ) pairs.
pub const INPUT: usize = 100;
/// Units of each hidden layer of the paper's networks.
pub const HIDDEN: usize = 250;
/// Units of each hidden layer of the reduced-complexity network (`mlp-r`).
pub const REDUCED_HIDDEN: usize = 32;

/// Weights of the network, laid out for the kernels: row-major W (out × in) for dot products,
/// and W₂ column-major too, so that MC dropout can subtract one dropped unit's column. Each
/// column of `w2_columns` is padded with zeros to a multiple of eight floats
/// ([`Mlp::column_stride`]), so that a kernel can read it in whole vectors.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    pub(crate) w1: Vec<f32>,
    /// W₁'s columns past the last whole vector of an input row, transposed (column-major).
    pub(crate) w1_tail: Vec<f32>,
    pub(crate) b1: Vec<f32>,
    pub(crate) w2: Vec<f32>,
    pub(crate) w2_columns: Vec<f32>,
    pub(crate) b2: Vec<f32>,
    pub(crate) w3: Vec<f32>,
    pub(crate) b3: f32,
    /// Dropout probability the network was trained with (0 for `mlp-s`).
    pub(crate) dropout: f32,
    /// Scratch of the deterministic pass, so it allocates nothing.
    scratch_h1: Vec<f32>,
    scratch_h2: Vec<f32>,
}

impl Mlp {
    /// A network from row-major (out × in) weights, its width that of `b1`; the caller has
    /// checked the shapes.
    pub fn from_parts(
        w1: Vec<f32>,
        b1: Vec<f32>,
        w2: Vec<f32>,
        b2: Vec<f32>,
        w3: Vec<f32>,
        b3: f32,
        dropout: f32,
    ) -> Self {
        let hidden = b1.len();
        debug_assert_eq!(
            (w1.len(), w2.len(), b2.len(), w3.len()),
            (hidden * INPUT, hidden * hidden, hidden, hidden)
        );
        let whole = INPUT / LANES * LANES;
        let mut w1_tail = vec![0.0; hidden * (INPUT - whole)];
        for out in 0..hidden {
            for input in whole..INPUT {
                w1_tail[(input - whole) * hidden + out] = w1[out * INPUT + input];
            }
        }
        let stride = hidden.next_multiple_of(LANES);
        let mut w2_columns = vec![0.0; hidden * stride];
        for out in 0..hidden {
            for input in 0..hidden {
                w2_columns[input * stride + out] = w2[out * hidden + input];
            }
        }
        Self {
            w1,
            w1_tail,
            b1,
            w2,
            w2_columns,
            b2,
            w3,
            b3,
            dropout,
            scratch_h1: vec![0.0; hidden],
            scratch_h2: vec![0.0; hidden],
        }
    }

    /// Units of each hidden layer.
    pub fn hidden(&self) -> usize {
        self.b1.len()
    }

    /// Floats from one column of `w2_columns` to the next: the width, rounded up to whole
    /// vectors of [`LANES`].
    pub fn column_stride(&self) -> usize {
        self.hidden().next_multiple_of(LANES)
    }

    /// Dropout probability of training.
    pub fn dropout(&self) -> f32 {
        self.dropout
    }

    /// The first hidden layer, relu(W₁ x + b₁).
    #[inline]
    pub(crate) fn hidden1(&self, x: &[f32], h1: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { hidden1_avx2(self, x, h1) };
        }
        hidden1_body(self, x, h1);
    }

    /// `scale` · W₂ h + b₂, as a sum of the columns of the units with h > 0: after a ReLU about
    /// half are 0, and skipping them halves the work of a dense product.
    #[inline]
    pub(crate) fn layer2(&self, h1: &[f32], scale: f32, z2: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { layer2_avx2(self, h1, scale, z2) };
        }
        layer2_body(self, h1, scale, z2);
    }

    /// W₂ h + b₂ as plain dense dot products, for the reference computations.
    pub(crate) fn layer2_dense(&self, h1: &[f32], z2: &mut [f32]) {
        for (k, z) in z2.iter_mut().enumerate() {
            let n = self.hidden();
            *z = dot(&self.w2[k * n..(k + 1) * n], h1) + self.b2[k];
        }
    }

    /// The deterministic pass (no dropout), unclipped, with subnormals read as zero.
    pub fn forward(&mut self, x: &[f32]) -> f32 {
        debug_assert_eq!(x.len(), INPUT);
        let _flush = super::FlushToZero::new();
        let mut h1 = std::mem::take(&mut self.scratch_h1);
        let mut h2 = std::mem::take(&mut self.scratch_h2);
        self.hidden1(x, &mut h1);
        self.layer2(&h1, 1.0, &mut h2);
        for h in h2.iter_mut() {
            *h = h.max(0.0);
        }
        let y = dot(&self.w3, &h2) + self.b3;
        (self.scratch_h1, self.scratch_h2) = (h1, h2);
        y
    }
}

/// relu(W₁x + b₁), row by row.
#[inline(always)]
fn hidden1_body(net: &Mlp, x: &[f32], h1: &mut [f32]) {
    hidden1_rows(net, x, h1, 0);
}

/// Rows `first..first + h1.len()` of relu(W₁x + b₁), each by [`dot`].
#[inline(always)]
fn hidden1_rows(net: &Mlp, x: &[f32], h1: &mut [f32], first: usize) {
    for (j, h) in (first..).zip(h1.iter_mut()) {
        *h = (dot(&net.w1[j * INPUT..(j + 1) * INPUT], x) + net.b1[j]).max(0.0);
    }
}

#[inline(always)]
fn layer2_body(net: &Mlp, h1: &[f32], scale: f32, z2: &mut [f32]) {
    z2.fill(0.0);
    let (n, stride) = (net.hidden(), net.column_stride());
    for (j, &h) in h1.iter().enumerate() {
        if h > 0.0 {
            axpy(z2, h, &net.w2_columns[j * stride..j * stride + n]);
        }
    }
    for (z, b) in z2.iter_mut().zip(&net.b2) {
        *z = scale * *z + b;
    }
}

/// [`hidden1_body`] in AVX2 intrinsics, eight rows at a time: each row's sum keeps [`dot`]'s
/// operations and their order (so the result is the same to the bit), but eight rows'
/// accumulators advance together in eight registers, where one row alone waits on its own
/// additions; their sums taken as [`reduce`] takes them by a 128-bit add and two horizontal
/// adds, the tail from a transposed copy of W₁'s last columns.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn hidden1_avx2(net: &Mlp, x: &[f32], h1: &mut [f32]) {
    use std::arch::x86_64::*;
    const CHUNKS: usize = INPUT / LANES;
    const TAIL: usize = INPUT - CHUNKS * LANES;
    let rows = h1.len();
    let grouped = rows - rows % LANES;
    // SAFETY (every load and store below): each pointer is taken from a slice of at least
    // the floats read or written, bounds-checked when it is taken.
    unsafe {
        let xs: [__m256; CHUNKS] =
            std::array::from_fn(|c| _mm256_loadu_ps(x[c * LANES..(c + 1) * LANES].as_ptr()));
        let zero = _mm256_setzero_ps();
        for g in (0..grouped).step_by(LANES) {
            let w = net.w1[g * INPUT..(g + LANES) * INPUT].as_ptr();
            let mut acc = [zero; LANES];
            for (c, xc) in xs.iter().enumerate() {
                for (r, a) in acc.iter_mut().enumerate() {
                    let wr = _mm256_loadu_ps(w.add(r * INPUT + c * LANES));
                    *a = _mm256_add_ps(*a, _mm256_mul_ps(wr, *xc));
                }
            }
            // Per row: (a0 + a4, a1 + a5, a2 + a6, a3 + a7), then pairs, then the pairs' sum.
            let halves: [__m128; LANES] = std::array::from_fn(|r| {
                _mm_add_ps(
                    _mm256_castps256_ps128(acc[r]),
                    _mm256_extractf128_ps::<1>(acc[r]),
                )
            });
            let pairs = [
                _mm_hadd_ps(halves[0], halves[1]),
                _mm_hadd_ps(halves[2], halves[3]),
                _mm_hadd_ps(halves[4], halves[5]),
                _mm_hadd_ps(halves[6], halves[7]),
            ];
            let sums = _mm256_set_m128(
                _mm_hadd_ps(pairs[2], pairs[3]),
                _mm_hadd_ps(pairs[0], pairs[1]),
            );
            let mut tail = zero;
            for t in 0..TAIL {
                let wt = _mm256_loadu_ps(net.w1_tail[t * rows + g..t * rows + g + LANES].as_ptr());
                let xt = _mm256_set1_ps(x[CHUNKS * LANES + t]);
                tail = _mm256_add_ps(tail, _mm256_mul_ps(wt, xt));
            }
            let b = _mm256_loadu_ps(net.b1[g..g + LANES].as_ptr());
            let h = _mm256_max_ps(_mm256_add_ps(_mm256_add_ps(sums, tail), b), zero);
            _mm256_storeu_ps(h1[g..g + LANES].as_mut_ptr(), h);
        }
    }
    hidden1_rows(net, x, &mut h1[grouped..], grouped);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn layer2_avx2(net: &Mlp, h1: &[f32], scale: f32, z2: &mut [f32]) {
    layer2_body(net, h1, scale, z2);
}

/// y += c x.
#[inline(always)]
pub(crate) fn axpy(y: &mut [f32], c: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += c * x;
    }
}

/// Floats in one vector of the kernels (AVX2: 8 × f32).
pub(crate) const LANES: usize = 8;

/// Dot product with eight independent accumulators, so that it vectorises. The kernels that
/// reorder this work for speed ([`hidden1_avx2`], MC dropout's passes) keep its operations and
/// their order for every output, so that they give the same bits.
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    dot_of(a, b, |x| x)
}

/// [`dot`]`(a, f(b))` without storing f(b): the same operations in the same order.
#[inline(always)]
pub(crate) fn dot_of(a: &[f32], b: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..LANES {
            acc[i] += x[i] * f(y[i]);
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * f(*y);
    }
    reduce(&acc) + tail
}

/// [`dot`]'s sum of its eight accumulators.
#[inline(always)]
pub(crate) fn reduce(acc: &[f32; LANES]) -> f32 {
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_layer_eight_rows_at_a_time_is_each_rows_dot_product_to_the_bit() {
        for hidden in [HIDDEN, REDUCED_HIDDEN, 13] {
            let mut state = 0x9E37_79B9_7F4A_7C15u64 ^ hidden as u64;
            let mut next = move || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                ((state >> 40) as f32 / 16_777_216.0 - 0.5) * 0.6
            };
            let mut draw = |n: usize| (0..n).map(|_| next()).collect::<Vec<f32>>();
            let mut w1 = draw(hidden * INPUT);
            // A NaN weight must give what the plain sum gives too (0 after the ReLU).
            w1[3 * INPUT + 98] = f32::NAN;
            let net = Mlp::from_parts(
                w1,
                draw(hidden),
                draw(hidden * hidden),
                draw(hidden),
                draw(hidden),
                0.0,
                0.0,
            );
            let x = draw(INPUT);
            let (mut h1, mut portable) = (vec![0.0; hidden], vec![0.0; hidden]);
            net.hidden1(&x, &mut h1);
            hidden1_body(&net, &x, &mut portable);
            for (j, (h, p)) in h1.iter().zip(&portable).enumerate() {
                let row = (dot(&net.w1[j * INPUT..(j + 1) * INPUT], &x) + net.b1[j]).max(0.0);
                assert_eq!(h.to_bits(), row.to_bits(), "width {hidden}, row {j}");
                assert_eq!(
                    p.to_bits(),
                    row.to_bits(),
                    "portable, width {hidden}, row {j}"
                );
            }
            assert!(h1.iter().any(|&h| h > 0.0) && h1.contains(&0.0));
        }
    }
}
