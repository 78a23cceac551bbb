//! The MLP 100 → H → H → 1 (ReLU) and its deterministic forward pass, in f32 like training:
//! H = 250 for the paper's networks, fewer for the reduced one.

/// Inputs: 50 interleaved (λ, μ) pairs.
pub const INPUT: usize = 100;
/// Units of each hidden layer of the paper's networks.
pub const HIDDEN: usize = 250;
/// Units of each hidden layer of the reduced-complexity network (`mlp-r`).
pub const REDUCED_HIDDEN: usize = 32;

/// Weights of the network, laid out for the kernels: row-major W (out × in) for dot products,
/// and W₂ column-major too, so that MC dropout can subtract one dropped unit's column.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    pub(crate) w1: Vec<f32>,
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
        let mut w2_columns = vec![0.0; hidden * hidden];
        for out in 0..hidden {
            for input in 0..hidden {
                w2_columns[input * hidden + out] = w2[out * hidden + input];
            }
        }
        Self {
            w1,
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

#[inline(always)]
fn hidden1_body(net: &Mlp, x: &[f32], h1: &mut [f32]) {
    for (j, h) in h1.iter_mut().enumerate() {
        *h = (dot(&net.w1[j * INPUT..(j + 1) * INPUT], x) + net.b1[j]).max(0.0);
    }
}

#[inline(always)]
fn layer2_body(net: &Mlp, h1: &[f32], scale: f32, z2: &mut [f32]) {
    z2.fill(0.0);
    let n = net.hidden();
    for (j, &h) in h1.iter().enumerate() {
        if h > 0.0 {
            axpy(z2, h, &net.w2_columns[j * n..(j + 1) * n]);
        }
    }
    for (z, b) in z2.iter_mut().zip(&net.b2) {
        *z = scale * *z + b;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn hidden1_avx2(net: &Mlp, x: &[f32], h1: &mut [f32]) {
    hidden1_body(net, x, h1);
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

/// Dot product with eight independent accumulators, so that it vectorises.
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}
