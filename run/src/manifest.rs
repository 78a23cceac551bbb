//! The run manifest written into every recording: enough to run it again.
//!
//! It travels to the recorder as JSON (serde) and is stored in the MCAP file as the key–value
//! metadata record `slipstream.run`, one key per field, so that Foxglove and `slipstream inspect`
//! show it as a table.

use crate::spec::{Mode, RunSpec};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use slipstream_estimator::learned::{ModelSource, NetworkKind};
use slipstream_sim::RunConfig;
use std::collections::BTreeMap;

/// SHA-256 of a file's bytes as lowercase hex: what `sha256sum` prints for it.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// What a recording keeps of the run that made it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// `slipstream VERSION`.
    pub software: String,
    pub scenario: String,
    /// Where the scenario came from (a suite name's file or the path given).
    pub scenario_file: String,
    /// The scenario's TOML, so the run can be repeated without the file.
    pub scenario_text: String,
    pub estimator: String,
    /// The estimator configuration, in Rust's debug notation.
    pub estimator_config: String,
    /// The controller configuration, in Rust's debug notation.
    pub controller: String,
    #[serde(rename = "loop")]
    pub loop_mode: String,
    pub seed: u64,
    pub mode: String,
    /// The run's start, Unix epoch ns.
    pub start_epoch_ns: u64,
    /// The command that repeats the run.
    pub command_line: String,
    /// The run's arguments, for [`RunSpec::from_args`].
    pub run_args: Vec<String>,
    /// SHA-256 of each model file, by file name (`mlp-s.safetensors`, …).
    pub models: BTreeMap<String, String>,
}

/// Why a metadata record is not a manifest.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ManifestError {
    #[error("the run manifest has no `{0}`")]
    Missing(&'static str),
    #[error("the run manifest's `{field}` is unreadable: {reason}")]
    Bad { field: &'static str, reason: String },
}

impl Manifest {
    /// The manifest of a run about to start.
    pub fn new(spec: &RunSpec, config: &RunConfig, mode: Mode, start_epoch_ns: u64) -> Self {
        let models = NetworkKind::ALL
            .iter()
            .map(|&kind| {
                let hash = match &config.estimator.learned.models {
                    ModelSource::Shipped => sha256_hex(kind.shipped()),
                    ModelSource::Dir(dir) => std::fs::read(dir.join(kind.file_name()))
                        .map_or_else(|e| format!("unreadable: {e}"), |b| sha256_hex(&b)),
                };
                (kind.file_name().to_owned(), hash)
            })
            .collect();
        Self {
            software: format!("slipstream {}", env!("CARGO_PKG_VERSION")),
            scenario: config.scenario.name.clone(),
            scenario_file: config.scenario.file.clone(),
            scenario_text: config.scenario.text.clone(),
            estimator: config.estimator.variant.name().to_owned(),
            estimator_config: format!("{:?}", config.estimator),
            controller: format!("{:?}", config.controller_config()),
            loop_mode: config.loop_mode().name().to_owned(),
            seed: config.seed(),
            mode: mode.name().to_owned(),
            start_epoch_ns,
            command_line: format!(
                "slipstream run --mode {} {}",
                mode.name(),
                spec.to_args().join(" ")
            ),
            run_args: spec.to_args(),
            models,
        }
    }

    /// The manifest as the key–value pairs of an MCAP metadata record: text fields as they
    /// are, numbers in decimal, lists and maps as JSON, each model's hash as `model/FILE`.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            m.insert(k.to_owned(), v);
        };
        put("software", self.software.clone());
        put("scenario", self.scenario.clone());
        put("scenario_file", self.scenario_file.clone());
        put("scenario_text", self.scenario_text.clone());
        put("estimator", self.estimator.clone());
        put("estimator_config", self.estimator_config.clone());
        put("controller", self.controller.clone());
        put("loop", self.loop_mode.clone());
        put("seed", self.seed.to_string());
        put("mode", self.mode.clone());
        put("start_epoch_ns", self.start_epoch_ns.to_string());
        put("command_line", self.command_line.clone());
        put(
            "run_args",
            serde_json::to_string(&self.run_args).unwrap_or_default(),
        );
        for (file, hash) in &self.models {
            put(&format!("model/{file}"), hash.clone());
        }
        m
    }

    /// The manifest back from [`Manifest::to_metadata`]'s pairs.
    pub fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, ManifestError> {
        let text = |field: &'static str| m.get(field).cloned().ok_or(ManifestError::Missing(field));
        let number = |field: &'static str| -> Result<u64, ManifestError> {
            text(field)?
                .parse()
                .map_err(|e: std::num::ParseIntError| ManifestError::Bad {
                    field,
                    reason: e.to_string(),
                })
        };
        let run_args =
            serde_json::from_str(&text("run_args")?).map_err(|e| ManifestError::Bad {
                field: "run_args",
                reason: e.to_string(),
            })?;
        Ok(Self {
            software: text("software")?,
            scenario: text("scenario")?,
            scenario_file: text("scenario_file")?,
            scenario_text: text("scenario_text")?,
            estimator: text("estimator")?,
            estimator_config: text("estimator_config")?,
            controller: text("controller")?,
            loop_mode: text("loop")?,
            seed: number("seed")?,
            mode: text("mode")?,
            start_epoch_ns: number("start_epoch_ns")?,
            command_line: text("command_line")?,
            run_args,
            models: m
                .iter()
                .filter_map(|(k, v)| Some((k.strip_prefix("model/")?.to_owned(), v.clone())))
                .collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use slipstream_estimator::learned::SHIPPED_MLP_D;
    use slipstream_schemas::VariantCode;

    #[test]
    fn sha256_of_a_known_text() {
        // `printf abc | sha256sum`
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn manifest_survives_json_and_metadata() {
        let spec = RunSpec::new("dws", VariantCode::Kal);
        let config = spec.run_config().unwrap();
        let manifest = Manifest::new(&spec, &config, Mode::Realtime, 42);
        let json = serde_json::to_string(&manifest).unwrap();
        assert_eq!(serde_json::from_str::<Manifest>(&json).unwrap(), manifest);
        let back = Manifest::from_metadata(&manifest.to_metadata()).unwrap();
        assert_eq!(back, manifest);
        assert_eq!(back.models["mlp-d.safetensors"], sha256_hex(SHIPPED_MLP_D));
        let mut cut = manifest.to_metadata();
        cut.remove("seed");
        assert_eq!(
            Manifest::from_metadata(&cut),
            Err(ManifestError::Missing("seed"))
        );
    }
}
