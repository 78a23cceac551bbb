//! Loading trained networks from safetensors files.

use super::network::{Mlp, HIDDEN, INPUT};
use safetensors::{Dtype, SafeTensors};
use slipstream_schemas::VariantCode;
use std::path::{Path, PathBuf};

/// The shipped `models/mlp-s.safetensors`, built into the binary.
pub static SHIPPED_MLP_S: &[u8] = include_bytes!("../../../../models/mlp-s.safetensors");
/// The shipped `models/mlp-d.safetensors`, built into the binary.
pub static SHIPPED_MLP_D: &[u8] = include_bytes!("../../../../models/mlp-d.safetensors");

/// Which trained network a variant needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NetworkKind {
    /// Trained without dropout: `mlp-s`.
    Standard,
    /// Trained with dropout: `mlp-d` and `kal`.
    Dropout,
}

impl NetworkKind {
    pub fn of(variant: VariantCode) -> Option<Self> {
        match variant {
            VariantCode::MlpS => Some(Self::Standard),
            VariantCode::MlpD | VariantCode::Kal => Some(Self::Dropout),
            _ => None,
        }
    }

    /// File name under a models folder.
    pub const fn file_name(self) -> &'static str {
        match self {
            Self::Standard => "mlp-s.safetensors",
            Self::Dropout => "mlp-d.safetensors",
        }
    }
}

/// Where the weights come from.
#[derive(Debug, Clone, PartialEq, Eq)]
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
    #[error("MC dropout needs at least 2 passes, got {0}")]
    Passes(usize),
    #[error("a window of {taps} pairs does not fit a network of {inputs} inputs")]
    Window { taps: usize, inputs: usize },
    #[error("`{0}` is not a learned variant")]
    NotLearned(VariantCode),
}

/// Names and shapes of the tensors (PyTorch/candle `Linear` layout: weight is out × in).
const TENSORS: [(&str, [usize; 2]); 6] = [
    ("fc1.weight", [HIDDEN, INPUT]),
    ("fc1.bias", [HIDDEN, 1]),
    ("fc2.weight", [HIDDEN, HIDDEN]),
    ("fc2.bias", [HIDDEN, 1]),
    ("fc3.weight", [1, HIDDEN]),
    ("fc3.bias", [1, 1]),
];

/// Loads the network a variant needs.
pub fn load(kind: NetworkKind, source: &ModelSource) -> Result<Mlp, ModelError> {
    match source {
        ModelSource::Shipped => {
            let bytes = match kind {
                NetworkKind::Standard => SHIPPED_MLP_S,
                NetworkKind::Dropout => SHIPPED_MLP_D,
            };
            parse(&format!("models/{} (built in)", kind.file_name()), bytes)
        }
        ModelSource::Dir(dir) => load_file(&dir.join(kind.file_name())),
    }
}

/// Loads a network from a file.
pub fn load_file(path: &Path) -> Result<Mlp, ModelError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| ModelError::Read {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    parse(&file, &bytes)
}

/// Parses safetensors bytes; `file` names them in errors.
pub fn parse(file: &str, bytes: &[u8]) -> Result<Mlp, ModelError> {
    let tensors = SafeTensors::deserialize(bytes).map_err(|e| ModelError::Format {
        file: file.to_owned(),
        reason: e.to_string(),
    })?;
    let mut parts: Vec<Vec<f32>> = Vec::with_capacity(TENSORS.len());
    for (name, [rows, cols]) in TENSORS {
        let view = tensors.tensor(name).map_err(|_| ModelError::Missing {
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
        let values = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        parts.push(values);
    }
    let dropout = read_dropout(file, bytes)?;
    let mut parts = parts.into_iter();
    let mut next = || parts.next().unwrap_or_default();
    let (w1, b1, w2, b2, w3, b3) = (next(), next(), next(), next(), next(), next());
    Ok(Mlp::from_parts(w1, b1, w2, b2, w3, b3[0], dropout))
}

fn read_dropout(file: &str, bytes: &[u8]) -> Result<f32, ModelError> {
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
