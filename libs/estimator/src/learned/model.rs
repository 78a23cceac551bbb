//! Loading trained networks from safetensors files.

use super::network::{Mlp, HIDDEN, INPUT, REDUCED_HIDDEN};
use safetensors::{Dtype, SafeTensors};
use slipstream_schemas::VariantCode;
use std::path::{Path, PathBuf};

/// The shipped `models/mlp-s.safetensors`, built into the binary.
pub static SHIPPED_MLP_S: &[u8] = include_bytes!("../../../../models/mlp-s.safetensors");
/// The shipped `models/mlp-d.safetensors`, built into the binary.
pub static SHIPPED_MLP_D: &[u8] = include_bytes!("../../../../models/mlp-d.safetensors");
/// The shipped `models/mlp-cl.safetensors`, built into the binary.
pub static SHIPPED_MLP_CL: &[u8] = include_bytes!("../../../../models/mlp-cl.safetensors");
/// The shipped `models/mlp-r.safetensors`, built into the binary.
pub static SHIPPED_MLP_R: &[u8] = include_bytes!("../../../../models/mlp-r.safetensors");

/// Which trained network a variant needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NetworkKind {
    /// Trained without dropout: `mlp-s`.
    Standard,
    /// Trained with dropout: `mlp-d` and `kal`.
    Dropout,
    /// Trained on closed-loop windows: `mlp-cl`.
    ClosedLoop,
    /// `mlp-cl`'s training at reduced width ([`REDUCED_HIDDEN`] units a layer): `mlp-r`.
    Reduced,
}

impl NetworkKind {
    pub fn of(variant: VariantCode) -> Option<Self> {
        match variant {
            VariantCode::MlpS => Some(Self::Standard),
            VariantCode::MlpD | VariantCode::Kal => Some(Self::Dropout),
            VariantCode::MlpCl | VariantCode::Fuse => Some(Self::ClosedLoop),
            VariantCode::MlpR => Some(Self::Reduced),
            _ => None,
        }
    }

    pub const ALL: &'static [Self] = &[
        Self::Standard,
        Self::Dropout,
        Self::ClosedLoop,
        Self::Reduced,
    ];

    /// Units of each hidden layer.
    pub const fn hidden(self) -> usize {
        match self {
            Self::Reduced => REDUCED_HIDDEN,
            _ => HIDDEN,
        }
    }

    /// The shipped weights, built into the binary.
    pub fn shipped(self) -> &'static [u8] {
        match self {
            Self::Standard => SHIPPED_MLP_S,
            Self::Dropout => SHIPPED_MLP_D,
            Self::ClosedLoop => SHIPPED_MLP_CL,
            Self::Reduced => SHIPPED_MLP_R,
        }
    }

    /// File name under a models folder.
    pub const fn file_name(self) -> &'static str {
        match self {
            Self::Standard => "mlp-s.safetensors",
            Self::Dropout => "mlp-d.safetensors",
            Self::ClosedLoop => "mlp-cl.safetensors",
            Self::Reduced => "mlp-r.safetensors",
        }
    }
}

/// Where the weights come from.
#[derive(serde::Serialize, Debug, Clone, PartialEq, Eq)]
pub enum ModelSource {
    /// The models shipped in `models/`, built into the binary.
    Shipped,
    /// `mlp-s.safetensors` and `mlp-d.safetensors` in this folder.
    Dir(PathBuf),
}

/// A model that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read model file {file}: {reason}")]
    Read { file: String, reason: String },
    #[error("model file {file} is not a valid safetensors file ({reason}); is it truncated? Retrain with `slipstream train` or restore it")]
    Format { file: String, reason: String },
    #[error("model file {file} has no tensor `{tensor}`")]
    Missing { file: String, tensor: &'static str },
    #[error("model file {file}: tensor `{tensor}` has shape {found:?}, expected {expected:?}")]
    Shape {
        file: String,
        tensor: &'static str,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("model file {file}: tensor `{tensor}` is {found}, expected F32")]
    Dtype {
        file: String,
        tensor: &'static str,
        found: String,
    },
    #[error("model file {file}: metadata `dropout` = {value:?} is not a probability in [0, 1)")]
    Dropout { file: String, value: String },
    #[error("MC dropout needs a network trained with dropout (p = {p}); use mlp-d.safetensors")]
    NoDropout { p: f32 },
    #[error("MC dropout needs a network of {HIDDEN} hidden units a layer, this one has {found}")]
    DropoutWidth { found: usize },
    #[error("MC dropout needs at least 2 passes, got {0}")]
    Passes(usize),
    #[error("a window of {taps} pairs does not fit a network of {inputs} inputs")]
    Window { taps: usize, inputs: usize },
    #[error("`{0}` is not a learned variant")]
    NotLearned(VariantCode),
}

/// Names and shapes of the tensors of a network of `hidden` units a layer (PyTorch/candle
/// `Linear` layout: weight is out × in).
pub(crate) const fn tensors(hidden: usize) -> [(&'static str, [usize; 2]); 6] {
    [
        ("fc1.weight", [hidden, INPUT]),
        ("fc1.bias", [hidden, 1]),
        ("fc2.weight", [hidden, hidden]),
        ("fc2.bias", [hidden, 1]),
        ("fc3.weight", [1, hidden]),
        ("fc3.bias", [1, 1]),
    ]
}

/// Loads the network a variant needs.
pub fn load(kind: NetworkKind, source: &ModelSource) -> Result<Mlp, ModelError> {
    match source {
        ModelSource::Shipped => parse(
            &format!("models/{} (built in)", kind.file_name()),
            kind.shipped(),
            kind.hidden(),
        ),
        ModelSource::Dir(dir) => load_file(&dir.join(kind.file_name()), kind.hidden()),
    }
}

/// Loads a network of `hidden` units a layer from a file.
pub fn load_file(path: &Path, hidden: usize) -> Result<Mlp, ModelError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| ModelError::Read {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    parse(&file, &bytes, hidden)
}

/// Parses the safetensors bytes of a network of `hidden` units a layer; `file` names them in
/// errors.
pub fn parse(file: &str, bytes: &[u8], hidden: usize) -> Result<Mlp, ModelError> {
    let contents = SafeTensors::deserialize(bytes).map_err(|e| ModelError::Format {
        file: file.to_owned(),
        reason: e.to_string(),
    })?;
    let mut parts: Vec<Vec<f32>> = Vec::with_capacity(6);
    for (name, [rows, cols]) in tensors(hidden) {
        let view = contents.tensor(name).map_err(|_| ModelError::Missing {
            file: file.to_owned(),
            tensor: name,
        })?;
        if view.dtype() != Dtype::F32 {
            return Err(ModelError::Dtype {
                file: file.to_owned(),
                tensor: name,
                found: format!("{:?}", view.dtype()),
            });
        }
        // Biases are stored 1-D.
        let expected = if cols == 1 {
            vec![rows]
        } else {
            vec![rows, cols]
        };
        if view.shape() != expected.as_slice() {
            return Err(ModelError::Shape {
                file: file.to_owned(),
                tensor: name,
                expected,
                found: view.shape().to_vec(),
            });
        }
        let mut values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        // A file trained elsewhere may hold subnormals: they change no output, and cost a
        // microcode assist per multiply on Intel CPUs.
        flush_subnormals(&mut values);
        parts.push(values);
    }
    let dropout = read_dropout(file, bytes)?;
    let mut parts = parts.into_iter();
    let mut next = || parts.next().unwrap_or_default();
    let (w1, b1, w2, b2, w3, b3) = (next(), next(), next(), next(), next(), next());
    Ok(Mlp::from_parts(w1, b1, w2, b2, w3, b3[0], dropout))
}

/// Sets every subnormal value to zero (keeping its sign): what flush-to-zero hardware does.
pub fn flush_subnormals(values: &mut [f32]) {
    for v in values {
        if v.is_subnormal() {
            *v = 0.0_f32.copysign(*v);
        }
    }
}

pub(crate) fn read_dropout(file: &str, bytes: &[u8]) -> Result<f32, ModelError> {
    let (_, metadata) = SafeTensors::read_metadata(bytes).map_err(|e| ModelError::Format {
        file: file.to_owned(),
        reason: e.to_string(),
    })?;
    let value = metadata
        .metadata()
        .as_ref()
        .and_then(|m| m.get("dropout"))
        .cloned()
        .unwrap_or_else(|| "0".to_owned());
    match value.parse::<f32>() {
        Ok(p) if (0.0..1.0).contains(&p) => Ok(p),
        _ => Err(ModelError::Dropout {
            file: file.to_owned(),
            value,
        }),
    }
}

#[cfg(test)]
mod subnormal_tests {
    use super::*;

    fn raw_values(bytes: &[u8]) -> Vec<f32> {
        let tensors = SafeTensors::deserialize(bytes).unwrap();
        tensors
            .tensors()
            .into_iter()
            .flat_map(|(_, view)| {
                view.data()
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    #[test]
    fn no_shipped_weight_is_subnormal() {
        for &kind in NetworkKind::ALL {
            let (name, values) = (kind.file_name(), raw_values(kind.shipped()));
            let hidden = kind.hidden();
            let count = hidden * (INPUT + hidden + 3) + 1;
            assert_eq!(values.len(), count, "{name}: {} values", values.len());
            let subnormal = values.iter().filter(|v| v.is_subnormal()).count();
            assert_eq!(subnormal, 0, "{name}: {subnormal} subnormal weights");
        }
    }

    #[test]
    fn subnormal_weights_change_no_output_and_are_flushed_at_load() {
        let mut net = load(NetworkKind::Standard, &ModelSource::Shipped).unwrap();
        // The same network with every zero weight made the smallest subnormals, as training
        // left them before they were flushed.
        let tiny = |w: &[f32]| -> Vec<f32> {
            w.iter()
                .enumerate()
                .map(|(i, &x)| {
                    if x == 0.0 {
                        f32::from_bits(1 + (i as u32 % 1000))
                    } else {
                        x
                    }
                })
                .collect()
        };
        let mut dirty = Mlp::from_parts(
            tiny(&net.w1),
            net.b1.clone(),
            tiny(&net.w2),
            net.b2.clone(),
            tiny(&net.w3),
            net.b3,
            net.dropout,
        );
        assert!(dirty.w2.iter().any(|w| w.is_subnormal()));
        for k in 0..50 {
            let window: Vec<f32> = (0..INPUT)
                .map(|i| {
                    let slip = 0.002 * (i / 2 + k) as f32;
                    if i % 2 == 0 {
                        slip
                    } else {
                        0.8 * slip / (0.05 + slip)
                    }
                })
                .collect();
            assert_eq!(
                net.forward(&window).to_bits(),
                dirty.forward(&window).to_bits()
            );
        }
        let mut values = vec![
            f32::from_bits(3),
            -f32::from_bits(7),
            1.0,
            f32::MIN_POSITIVE,
        ];
        flush_subnormals(&mut values);
        assert_eq!(values, [0.0, -0.0, 1.0, f32::MIN_POSITIVE]);
        assert!(values[1].is_sign_negative());
    }

    /// A pass whose first layer makes subnormal activations (subnormal weights times ones),
    /// which a huge second layer would turn into a visible output: the kernel must read them
    /// as zero, as on the flushed network.
    #[test]
    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    fn subnormals_made_inside_a_pass_are_zero() {
        let tiny = f32::from_bits(1 << 10);
        assert!(tiny.is_subnormal());
        let build = |w1: f32| {
            Mlp::from_parts(
                vec![w1; HIDDEN * INPUT],
                vec![0.0; HIDDEN],
                vec![1e30; HIDDEN * HIDDEN],
                vec![0.0; HIDDEN],
                vec![1.0; HIDDEN],
                0.0,
                0.0,
            )
        };
        let (mut dirty, mut clean) = (build(tiny), build(0.0));
        let x = vec![1.0f32; INPUT];
        assert_eq!(clean.forward(&x), 0.0);
        assert_eq!(
            dirty.forward(&x),
            0.0,
            "subnormal activations must count as zero"
        );
        // The same layer without the mode keeps a (subnormal) activation.
        let mut h1 = vec![0.0; HIDDEN];
        dirty.hidden1(&x, &mut h1);
        assert!(
            h1[0] > 0.0,
            "the arithmetic underneath keeps subnormals: {}",
            h1[0]
        );
    }
}
