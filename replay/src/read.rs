//! Reading a recording: the streams replay needs, or an error that says what is wrong.

use slipstream_schemas::{Estimate, Measurement, Sample, Truth};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The 8 bytes every MCAP file starts and ends with.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Why a recording cannot be replayed. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap { path: String },
    #[error(
        "{path}: truncated: the file ends before the MCAP footer (a recorder killed mid-run?); \
         `slipstream recover {path} -o FIXED.mcap` saves what it holds"
    )]
    Truncated { path: String },
    #[error("{path}: corrupt MCAP: {reason}")]
    Corrupt { path: String, reason: String },
    #[error("{path}: no `{topic}` channel with messages; replay needs `/plant/measurement` and `/plant/truth`")]
    MissingTopic { path: String, topic: &'static str },
    #[error("{path}: message {index} on `{topic}`: {reason}")]
    BadMessage {
        path: String,
        topic: &'static str,
        index: u64,
        reason: String,
    },
    #[error("{path}: no `slipstream.run` metadata record, so its vehicle and estimator settings are unknown; only recordings of `slipstream run` can be replayed")]
    NoManifest { path: String },
}

/// The streams of one recording that replay works from.
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    /// The bytes of the file, kept for `--out`, which copies every message.
    pub bytes: Vec<u8>,
    /// The `slipstream.run` metadata record.
    pub manifest: BTreeMap<String, String>,
    /// `/plant/measurement`, in recorded order.
    pub measurements: Vec<Measurement>,
    /// log_time of each measurement message [Unix epoch ns].
    pub measurement_log_times: Vec<u64>,
    /// λ* of each measurement's tick (NaN where the truth of that tick was not recorded).
    pub optimal_slip: Vec<f64>,
    /// `/estimator/estimate` as recorded (empty if the file has none).
    pub estimates: Vec<Estimate>,
}

impl Recording {
    /// The file's name, for messages.
    pub fn name(&self) -> String {
        self.path.display().to_string()
    }

    /// The suite name (or file) of the scenario the run played.
    pub fn scenario(&self) -> &str {
        self.manifest.get("scenario").map_or("?", String::as_str)
    }

    /// Simulated time of each measurement [s].
    pub fn times_s(&self) -> Vec<f64> {
        self.measurements
            .iter()
            .map(|m| m.t_ns as f64 * 1e-9)
            .collect()
    }
}

/// Reads `path` into a [`Recording`]; CRCs are checked.
pub fn read(path: &Path) -> Result<Recording, ReadError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: name.clone(),
        source,
    })?;
    parse(path, bytes)
}

/// [`read`] on bytes already in memory; `path` names them in errors.
pub fn parse(path: &Path, bytes: Vec<u8>) -> Result<Recording, ReadError> {
    let name = path.display().to_string();
    if !bytes.starts_with(MAGIC) {
        return Err(ReadError::NotMcap { path: name });
    }
    if bytes.len() < 2 * MAGIC.len() || !bytes.ends_with(MAGIC) {
        return Err(ReadError::Truncated { path: name });
    }
    let corrupt = |e: mcap::McapError| ReadError::Corrupt {
        path: name.clone(),
        reason: e.to_string(),
    };
    let manifest = manifest(&bytes)
        .map_err(corrupt)?
        .ok_or(ReadError::NoManifest { path: name.clone() })?;

    let mut measurements: Vec<Measurement> = Vec::new();
    let mut measurement_log_times = Vec::new();
    let mut truths: Vec<Truth> = Vec::new();
    let mut estimates: Vec<Estimate> = Vec::new();
    let mut bad_message = None;
    // One pass, each chunk decompressed once and checked before anything in it is parsed.
    slipstream_recorder::for_each_checked_message(&bytes, |message| {
        if bad_message.is_some() {
            return;
        }
        let decoded = match message.channel.topic.as_str() {
            t if t == Measurement::TOPIC => decode(&name, message, measurements.len()).map(|m| {
                measurements.push(m);
                measurement_log_times.push(message.log_time);
            }),
            t if t == Truth::TOPIC => decode(&name, message, truths.len()).map(|t| truths.push(t)),
            t if t == Estimate::TOPIC => {
                decode(&name, message, estimates.len()).map(|e| estimates.push(e))
            }
            _ => Ok(()),
        };
        bad_message = decoded.err();
    })
    .map_err(|problem| ReadError::Corrupt {
        path: name.clone(),
        reason: problem.to_string(),
    })?;
    if let Some(e) = bad_message {
        return Err(e);
    }
    for (topic, count) in [
        (Measurement::TOPIC, measurements.len()),
        (Truth::TOPIC, truths.len()),
    ] {
        if count == 0 {
            return Err(ReadError::MissingTopic { path: name, topic });
        }
    }
    // Samples of one topic are recorded in tick order; pair each measurement with the truth of
    // its tick.
    let by_tick: BTreeMap<u64, f64> = truths.iter().map(|t| (t.tick, t.optimal_slip)).collect();
    let optimal_slip = measurements
        .iter()
        .map(|m| by_tick.get(&m.tick).copied().unwrap_or(f64::NAN))
        .collect();
    Ok(Recording {
        path: path.to_owned(),
        bytes,
        manifest,
        measurements,
        measurement_log_times,
        optimal_slip,
        estimates,
    })
}

/// The `slipstream.run` metadata record, if there is one.
fn manifest(bytes: &[u8]) -> Result<Option<BTreeMap<String, String>>, mcap::McapError> {
    match mcap::Summary::read(bytes)? {
        Some(summary) => slipstream_recorder::manifest_in(bytes, &summary),
        None => Ok(None),
    }
}

fn decode<T: Sample>(
    path: &str,
    message: &mcap::Message<'_>,
    index: usize,
) -> Result<T, ReadError> {
    let bad = |reason: String| ReadError::BadMessage {
        path: path.to_owned(),
        topic: T::TOPIC,
        index: index as u64,
        reason,
    };
    let schema = message.channel.schema.as_ref().map(|s| s.name.as_str());
    if schema != Some(T::SCHEMA_NAME) {
        return Err(bad(format!(
            "schema `{}`, expected `{}`",
            schema.unwrap_or("(none)"),
            T::SCHEMA_NAME
        )));
    }
    T::from_cdr(&message.data).map_err(|e| bad(e.to_string()))
}
