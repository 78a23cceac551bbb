//! The run manifest written into every recording: enough to run it again.
//!
//! It travels to the recorder as JSON (serde) and is stored in the MCAP file as the key–value
//! metadata record `slipstream.run`, one key per field, so that Foxglove and `slipstream inspect`
//! show it as a table. The configurations are JSON objects (docs/recording.md#run-manifest);
//! `manifest_version` says which layout a file has, and files of version 1 (configurations as
//! Rust debug text) still read.

use crate::scheduling::Scheduling;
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

/// The layout of [`Manifest`] that this build writes: 2 has the configurations as JSON objects
/// and the scheduling settings; 1 (no `manifest_version` key) had them as Rust debug text.
pub const MANIFEST_VERSION: u32 = 2;

/// What a recording keeps of the run that made it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The layout of this manifest ([`MANIFEST_VERSION`] when written by this build).
    pub manifest_version: u32,
    /// `slipstream VERSION`.
    pub software: String,
    pub scenario: String,
    /// Where the scenario came from (a suite name's file or the path given).
    pub scenario_file: String,
    /// The scenario's TOML, so the run can be repeated without the file.
    pub scenario_text: String,
    pub estimator: String,
    /// The estimator configuration, a JSON object (a string in files of version 1).
    pub estimator_config: serde_json::Value,
    /// The controller configuration, a JSON object (a string in files of version 1).
    pub controller: serde_json::Value,
    /// How the processes were scheduled (the defaults in files of version 1).
    pub scheduling: Scheduling,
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
    /// The vehicle's parameters (mass_kg, wheel_inertia_kgm2, …), a JSON object (null in files
    /// written before it was kept): what a reader needs to invert the measurements.
    #[serde(default)]
    pub vehicle: serde_json::Value,
    /// The command that ran in place of `slipstream-estimator` (`run --estimator-cmd`), if one
    /// did: the run's estimates are that program's, and `estimator` only labels the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimator_cmd: Option<String>,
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
    pub fn new(
        spec: &RunSpec,
        config: &RunConfig,
        mode: Mode,
        scheduling: &Scheduling,
        start_epoch_ns: u64,
    ) -> Self {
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
        // Plain data, so these cannot fail; a null would still leave the manifest readable.
        let json = |v: serde_json::Result<serde_json::Value>| v.unwrap_or_default();
        Self {
            manifest_version: MANIFEST_VERSION,
            software: format!("slipstream {}", env!("CARGO_PKG_VERSION")),
            scenario: config.scenario.name.clone(),
            scenario_file: config.scenario.file.clone(),
            scenario_text: config.scenario.text.clone(),
            estimator: config.estimator.variant.name().to_owned(),
            estimator_config: json(serde_json::to_value(&config.estimator)),
            controller: json(serde_json::to_value(config.controller_config())),
            scheduling: scheduling.clone(),
            loop_mode: config.loop_mode().name().to_owned(),
            seed: config.seed(),
            mode: mode.name().to_owned(),
            start_epoch_ns,
            command_line: std::iter::once(format!("slipstream run --mode {}", mode.name()))
                .chain(spec.to_args())
                .chain(scheduling.to_args())
                .collect::<Vec<_>>()
                .join(" "),
            run_args: spec.to_args(),
            models,
            vehicle: json(serde_json::to_value(config.scenario.vehicle)),
            estimator_cmd: None,
        }
    }

    /// The manifest of a run whose estimator is the program `cmd` (`run --estimator-cmd`).
    pub fn with_estimator_cmd(mut self, cmd: &str) -> Self {
        self.command_line += &format!(" --estimator-cmd '{}'", cmd.replace('\'', "'\\''"));
        self.estimator_cmd = Some(cmd.to_owned());
        self
    }

    /// The manifest as the key–value pairs of an MCAP metadata record: text fields as they
    /// are, numbers in decimal, lists and maps as JSON, each model's hash as `model/FILE`.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            m.insert(k.to_owned(), v);
        };
        let json = |v: &serde_json::Value| match v {
            serde_json::Value::String(text) => text.clone(),
            other => other.to_string(),
        };
        put("manifest_version", self.manifest_version.to_string());
        put("software", self.software.clone());
        put("scenario", self.scenario.clone());
        put("scenario_file", self.scenario_file.clone());
        put("scenario_text", self.scenario_text.clone());
        put("estimator", self.estimator.clone());
        put("estimator_config", json(&self.estimator_config));
        put("controller", json(&self.controller));
        put(
            "scheduling",
            serde_json::to_string(&self.scheduling).unwrap_or_default(),
        );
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
        if !self.vehicle.is_null() {
            put("vehicle", self.vehicle.to_string());
        }
        if let Some(cmd) = &self.estimator_cmd {
            put("estimator_cmd", cmd.clone());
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
        let version = match m.get("manifest_version") {
            None => 1,
            Some(_) => number("manifest_version")? as u32,
        };
        // Version 1 kept the configurations as debug text: kept as the strings they are.
        let config = |field: &'static str| -> Result<serde_json::Value, ManifestError> {
            let text = text(field)?;
            if version < 2 {
                return Ok(serde_json::Value::String(text));
            }
            serde_json::from_str(&text).map_err(|e| ManifestError::Bad {
                field,
                reason: e.to_string(),
            })
        };
        let scheduling = match m.get("scheduling") {
            None => Scheduling::default(),
            Some(text) => serde_json::from_str(text).map_err(|e| ManifestError::Bad {
                field: "scheduling",
                reason: e.to_string(),
            })?,
        };
        Ok(Self {
            manifest_version: version,
            software: text("software")?,
            scenario: text("scenario")?,
            scenario_file: text("scenario_file")?,
            scenario_text: text("scenario_text")?,
            estimator: text("estimator")?,
            estimator_config: config("estimator_config")?,
            controller: config("controller")?,
            scheduling,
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
            vehicle: match m.get("vehicle") {
                None => serde_json::Value::Null,
                Some(text) => serde_json::from_str(text).map_err(|e| ManifestError::Bad {
                    field: "vehicle",
                    reason: e.to_string(),
                })?,
            },
            estimator_cmd: m.get("estimator_cmd").cloned(),
        })
    }
}

/// The manifest's metadata pairs as `key value` lines for a person: each JSON configuration
/// spread into one line per setting (`controller.profile.kp 1.0`), long texts as a line count.
pub fn readable(metadata: &BTreeMap<String, String>) -> Vec<(String, String)> {
    fn spread(key: &str, value: &serde_json::Value, out: &mut Vec<(String, String)>) {
        match value {
            serde_json::Value::Object(map) if !map.is_empty() => {
                for (k, v) in map {
                    spread(&format!("{key}.{k}"), v, out);
                }
            }
            other => out.push((key.to_owned(), other.to_string())),
        }
    }
    let mut out = Vec::new();
    for (key, value) in metadata {
        match serde_json::from_str::<serde_json::Value>(value) {
            Ok(json @ serde_json::Value::Object(_)) => spread(key, &json, &mut out),
            _ if value.contains('\n') => {
                out.push((key.clone(), format!("({} lines)", value.lines().count())))
            }
            _ => out.push((key.clone(), value.clone())),
        }
    }
    out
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
        let scheduling = Scheduling {
            spin_us: Some(20),
            ..Scheduling::default()
        };
        let manifest = Manifest::new(&spec, &config, Mode::Realtime, &scheduling, 42);
        assert_eq!(manifest.controller["profile"]["kp"], 1.0);
        assert_eq!(manifest.estimator_config["variant"], "kal");
        assert_eq!(manifest.vehicle["wheel_radius_m"], 0.3);
        assert!(
            manifest.command_line.ends_with("--spin-us 20"),
            "{}",
            manifest.command_line
        );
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
        let lines = readable(&manifest.to_metadata());
        assert!(
            lines.contains(&("controller.profile.kp".into(), "1.0".into())),
            "{lines:?}"
        );
        assert!(
            lines.contains(&("scheduling.spin_us".into(), "20".into())),
            "{lines:?}"
        );
    }

    #[test]
    fn an_estimator_command_is_kept_and_repeats_quoted() {
        let spec = RunSpec::new("dws", VariantCode::Fixed);
        let config = spec.run_config().unwrap();
        let plain = Manifest::new(&spec, &config, Mode::Lockstep, &Scheduling::default(), 7);
        assert!(!plain.to_metadata().contains_key("estimator_cmd"));
        let cmd = "python3 -c 'import x' --gain 2";
        let manifest = plain.with_estimator_cmd(cmd);
        assert!(
            manifest
                .command_line
                .ends_with(r#" --estimator-cmd 'python3 -c '\''import x'\'' --gain 2'"#),
            "{}",
            manifest.command_line
        );
        let back = Manifest::from_metadata(&manifest.to_metadata()).unwrap();
        assert_eq!(back.estimator_cmd.as_deref(), Some(cmd));
        assert_eq!(back, manifest);
    }

    #[test]
    fn a_version_1_manifest_still_reads() {
        let spec = RunSpec::new("dws", VariantCode::Kal);
        let config = spec.run_config().unwrap();
        let mut old =
            Manifest::new(&spec, &config, Mode::Lockstep, &Scheduling::default(), 7).to_metadata();
        old.remove("manifest_version");
        old.remove("scheduling");
        old.insert(
            "controller".into(),
            "ControllerConfig { profile: .. }".into(),
        );
        let back = Manifest::from_metadata(&old).unwrap();
        assert_eq!(back.manifest_version, 1);
        assert_eq!(back.controller, "ControllerConfig { profile: .. }");
        assert_eq!(back.scheduling, Scheduling::default());
        assert_eq!(back.run_args, spec.to_args());
    }
}
