//! Replay: recorded (v, ω) streams re-fed offline to any estimator variant, with the same
//! library code the live estimator runs.
//!
//! A recording's `/plant/measurement` stream goes through an estimator [`Bank`] (one inverse
//! model, and one set of MC-dropout passes for `mlp-d` and `kal`), and each variant's λ̂* is
//! scored against `/plant/truth`'s λ* with the RMSE the live run reports. The estimator settings
//! come from the run arguments in the recording's manifest, so replaying the variant a file was
//! recorded with reproduces its `/estimator/estimate` bit for bit ([`verify`]).

mod read;

pub use read::{parse, read, ReadError, Recording};

use anyhow::{anyhow, bail, Context, Result};
use slipstream_controller::ControllerConfig;
use slipstream_estimator::{Bank, EstimatorConfig, Rmse};
use slipstream_run::{Manifest, RunSpec};
use slipstream_schemas::{Estimate, Sample, VariantCode};
use slipstream_vehicle::Vehicle;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One variant's replay of one recording.
#[derive(Debug, Clone)]
pub struct Series {
    pub variant: VariantCode,
    /// One estimate per recorded measurement.
    pub estimates: Vec<Estimate>,
    /// RMSE of λ̂* against λ* over the ticks whose truth was recorded (of the controller's
    /// default fallback set point on ticks without a valid estimate).
    pub rmse: f64,
    /// Ticks the RMSE is over.
    pub ticks: u64,
}

/// The run manifest of a recording.
pub fn manifest(recording: &Recording) -> Result<Manifest> {
    Manifest::from_metadata(&recording.manifest).with_context(|| recording.name())
}

/// The run arguments a recording was made with.
fn run_spec(recording: &Recording) -> Result<RunSpec> {
    RunSpec::from_args(&manifest(recording)?.run_args).with_context(|| recording.name())
}

/// The vehicle of the recorded scenario, from the scenario text in the manifest.
pub fn vehicle(recording: &Recording) -> Result<Vehicle> {
    let manifest = manifest(recording)?;
    let scenario = slipstream_scenarios::parse(&manifest.scenario_file, &manifest.scenario_text)
        .with_context(|| format!("{}: the recorded scenario", recording.name()))?;
    Ok(scenario.vehicle)
}

/// The settings `variant` gets on this recording: the defaults with the run's own options
/// (window order, model folder) applied.
pub fn estimator_config(recording: &Recording, variant: VariantCode) -> Result<EstimatorConfig> {
    Ok(run_spec(recording)?.estimator_config(variant))
}

/// The variant the recording was made with.
pub fn recorded_variant(recording: &Recording) -> Result<VariantCode> {
    let name = manifest(recording)?.estimator;
    VariantCode::from_name(&name).map_err(|e| anyhow!("{}: {e}", recording.name()))
}

/// Feeds the recording to each variant; `progress` is called with ticks done now and then.
pub fn replay(
    recording: &Recording,
    variants: &[VariantCode],
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<Series>> {
    let configs = variants
        .iter()
        .map(|v| estimator_config(recording, *v))
        .collect::<Result<Vec<_>>>()?;
    let mut bank = Bank::new(vehicle(recording)?, &configs)
        .with_context(|| format!("{}: building the estimators", recording.name()))?;
    let n = recording.measurements.len();
    let mut series: Vec<Series> = variants
        .iter()
        .map(|v| Series {
            variant: *v,
            estimates: Vec::with_capacity(n),
            rmse: 0.0,
            ticks: 0,
        })
        .collect();
    let mut rmse = vec![Rmse::default(); variants.len()];
    let mut out = vec![Estimate::default(); variants.len()];
    const REPORT_EVERY: usize = 4096;
    for (k, (m, truth)) in recording
        .measurements
        .iter()
        .zip(&recording.optimal_slip)
        .enumerate()
    {
        bank.step(m, *truth, &mut out);
        for ((s, e), r) in series.iter_mut().zip(&out).zip(&mut rmse) {
            s.estimates.push(*e);
            // Where the variant offers no estimate (a learned variant's warm-up) a controller
            // runs on its fallback set point, as the closed-loop summary counts it.
            if truth.is_finite() {
                r.add(
                    e.optimal_slip_or(ControllerConfig::DEFAULT_FALLBACK_SLIP),
                    *truth,
                );
            }
        }
        if (k + 1) % REPORT_EVERY == 0 {
            progress(REPORT_EVERY as u64);
        }
    }
    progress((n % REPORT_EVERY) as u64);
    for (s, r) in series.iter_mut().zip(&rmse) {
        s.rmse = r.value();
        s.ticks = r.ticks();
    }
    Ok(series)
}

/// Where a replayed estimate first differs from the recorded one.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    pub index: usize,
    pub tick: u64,
    pub field: &'static str,
    pub recorded: String,
    pub replayed: String,
}

/// What [`verify`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Verification {
    pub variant: VariantCode,
    /// Estimates compared.
    pub compared: usize,
    /// The first difference, if any (`None`: identical bit for bit).
    pub difference: Option<Difference>,
}

/// Compares every field but `compute_ns` (the live estimator's clock), floats bit for bit.
fn first_difference(
    recorded: &Estimate,
    replayed: &Estimate,
) -> Option<(&'static str, String, String)> {
    let floats = [
        ("slip", recorded.slip, replayed.slip),
        ("friction", recorded.friction, replayed.friction),
        ("optimal_slip", recorded.optimal_slip, replayed.optimal_slip),
        (
            "raw_optimal_slip",
            recorded.raw_optimal_slip,
            replayed.raw_optimal_slip,
        ),
        ("target_slip", recorded.target_slip, replayed.target_slip),
        ("sigma", recorded.sigma, replayed.sigma),
    ];
    let integers = [
        ("tick", recorded.tick, replayed.tick),
        ("t_ns", recorded.t_ns, replayed.t_ns),
        ("variant", recorded.variant.into(), replayed.variant.into()),
        ("valid", recorded.valid.into(), replayed.valid.into()),
    ];
    integers
        .into_iter()
        .find(|(_, a, b)| a != b)
        .map(|(f, a, b)| (f, a.to_string(), b.to_string()))
        .or_else(|| {
            floats
                .into_iter()
                .find(|(_, a, b)| a.to_bits() != b.to_bits())
                .map(|(f, a, b)| (f, format!("{a:e}"), format!("{b:e}")))
        })
}

/// Replays the variant the file was recorded with and compares its estimates with the recorded
/// `/estimator/estimate`, bit for bit.
pub fn verify(recording: &Recording) -> Result<Verification> {
    let variant = recorded_variant(recording)?;
    if recording.estimates.is_empty() {
        bail!(
            "{}: no `{}` messages to verify against",
            recording.name(),
            Estimate::TOPIC
        );
    }
    let replayed = replay(recording, &[variant], &|_| {})?.remove(0);
    let mut difference = None;
    let recorded_ticks: BTreeMap<u64, &Estimate> =
        recording.estimates.iter().map(|e| (e.tick, e)).collect();
    let mut compared = 0;
    for (index, e) in replayed.estimates.iter().enumerate() {
        let Some(recorded) = recorded_ticks.get(&e.tick) else {
            continue;
        };
        compared += 1;
        if let Some((field, recorded, replayed)) = first_difference(recorded, e) {
            difference = Some(Difference {
                index,
                tick: e.tick,
                field,
                recorded,
                replayed,
            });
            break;
        }
    }
    if difference.is_none() && compared < recording.estimates.len() {
        bail!(
            "{}: {} recorded estimates have no measurement of their tick",
            recording.name(),
            recording.estimates.len() - compared
        );
    }
    Ok(Verification {
        variant,
        compared,
        difference,
    })
}

/// Writes the recording's channels, metadata and messages again, with each replayed variant's
/// estimates on `/replay/<variant>/estimate` beside its measurement (same log time).
pub fn write_mcap(recording: &Recording, series: &[Series], out: &Path) -> Result<()> {
    let file =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let options = slipstream_recorder::write_options(concat!(
        "slipstream-replay ",
        env!("CARGO_PKG_VERSION")
    ));
    let mut writer = options.create(std::io::BufWriter::new(file))?;
    for record in mcap::read::LinearReader::new(&recording.bytes)? {
        if let mcap::records::Record::Metadata(m) = record? {
            writer.write_metadata(&m)?;
        }
    }
    let schema = writer.add_schema(
        Estimate::SCHEMA_NAME,
        "ros2msg",
        Estimate::ROS2MSG.as_bytes(),
    )?;
    let none = BTreeMap::new();
    let channels = series
        .iter()
        .map(|s| {
            let topic = format!("/replay/{}/estimate", s.variant.name());
            writer.add_channel(schema, &topic, "cdr", &none)
        })
        .collect::<Result<Vec<u16>, _>>()?;
    let mut measurement = 0usize;
    let mut scratch = Vec::with_capacity(128);
    // The original channels, registered the same way as the new ones.
    let mut copied: BTreeMap<u16, u16> = BTreeMap::new();
    for message in mcap::MessageStream::new(&recording.bytes)? {
        let message = message?;
        let channel = &message.channel;
        let id = match copied.get(&channel.id) {
            Some(id) => *id,
            None => {
                let schema = match &channel.schema {
                    Some(s) => writer.add_schema(&s.name, &s.encoding, &s.data)?,
                    None => 0,
                };
                let id = writer.add_channel(
                    schema,
                    &channel.topic,
                    &channel.message_encoding,
                    &channel.metadata,
                )?;
                copied.insert(channel.id, id);
                id
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: message.sequence,
            log_time: message.log_time,
            publish_time: message.publish_time,
        };
        writer.write_to_known_channel(&header, &message.data)?;
        let is_measurement = channel.topic == slipstream_schemas::Measurement::TOPIC;
        if !is_measurement {
            continue;
        }
        for (s, channel) in series.iter().zip(&channels) {
            let Some(estimate) = s.estimates.get(measurement) else {
                continue;
            };
            scratch.clear();
            estimate.write_cdr(&mut scratch);
            let header = mcap::records::MessageHeader {
                channel_id: *channel,
                sequence: measurement as u32,
                log_time: message.log_time,
                publish_time: message.log_time,
            };
            writer.write_to_known_channel(&header, &scratch)?;
        }
        measurement += 1;
    }
    writer.finish()?;
    Ok(())
}

/// Draws a replayed file's figure. Replay computes, the studies' figures draw: the command
/// passes its figure writer, and a caller that plots nothing passes [`NoFigures`].
pub trait Figures: Sync {
    /// λ*, and each series' λ̂* (with its σ band), over the recording's time.
    fn time_response(
        &self,
        out: &Path,
        title: &str,
        recording: &Recording,
        series: &[Series],
    ) -> Result<()>;
}

/// For callers that draw nothing (`ReplayOptions::plot` unset).
pub struct NoFigures;

impl Figures for NoFigures {
    fn time_response(&self, out: &Path, _: &str, _: &Recording, _: &[Series]) -> Result<()> {
        bail!("{}: this caller draws no figures", out.display())
    }
}

/// Options of [`replay_files`].
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Write `<stem>.replay.mcap` per input here (`<stem>-N` where two inputs share a stem).
    pub out: Option<PathBuf>,
    /// Draw `<stem>.svg` per input here, with the [`Figures`] given to [`replay_files`].
    pub plot: Option<PathBuf>,
    /// Also check each file's own variant against its recorded estimates.
    pub verify: bool,
    /// Worker threads; all cores when 0.
    pub threads: usize,
}

impl Report {
    /// Why the replay of `files` inputs failed, when some could not be replayed in full.
    pub fn failure(&self, files: usize) -> Option<String> {
        if self.errors.is_empty() {
            return None;
        }
        let failed: std::collections::BTreeSet<&str> =
            self.errors.iter().map(|e| e.file.as_str()).collect();
        Some(format!(
            "{} of {files} files could not be replayed in full",
            failed.len()
        ))
    }

    /// The replay table as `slipstream replay` prints it: a row per (file, variant), the
    /// verification of each file, and the totals (`files` inputs in `elapsed_s`).
    pub fn text(&self, files: usize, elapsed_s: f64) -> String {
        let elapsed = elapsed_s;
        let mut text = format!(
            "{:<40} {:<8} {:<9} {:>9} {:>8}\n",
            "file", "scenario", "estimator", "rmse", "ticks"
        );
        for r in &self.rows {
            text += &format!(
                "{:<40} {:<8} {:<9} {:>9.4} {:>8}\n",
                r.file, r.scenario, r.estimator, r.rmse, r.ticks
            );
        }
        for v in &self.verified {
            text += &format!(
                "verify {}: `{}` {} over {} estimates\n",
                v.file,
                v.estimator,
                if v.identical {
                    "reproduced bit for bit"
                } else {
                    "DIFFERS"
                },
                v.compared
            );
        }
        let ticks: u64 = self.rows.iter().map(|r| r.ticks).sum();
        text += &format!(
            "{} files, {} rows, {ticks} estimator ticks in {elapsed:.2} s\n",
            files,
            self.rows.len()
        );
        text
    }
}

/// One row of the replay table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Row {
    pub file: String,
    pub scenario: String,
    pub estimator: String,
    pub rmse: f64,
    pub ticks: u64,
}

/// A file that could not be replayed, and why.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FileError {
    pub file: String,
    pub error: String,
}

/// The outcome of [`verify`] for one file, as reported.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VerifyRow {
    pub file: String,
    pub estimator: String,
    pub compared: usize,
    pub identical: bool,
    /// Where it first differs: `tick T, field: recorded X, replayed Y`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_difference: Option<String>,
}

/// Everything `slipstream replay` reports.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Report {
    pub rows: Vec<Row>,
    pub errors: Vec<FileError>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub verified: Vec<VerifyRow>,
}

/// Progress callbacks of [`replay_files`].
pub trait Progress: Sync {
    /// The number of ticks of a file just read (the work ahead grows by that much per variant).
    fn add_work(&self, _ticks: u64) {}
    /// Ticks replayed.
    fn advance(&self, _ticks: u64) {}
    /// A file is done (with or without error).
    fn file_done(&self, _file: &str) {}
}

/// No progress shown.
pub struct Quiet;
impl Progress for Quiet {}

/// Replays every file with every variant on all cores: a worker takes one file at a time and
/// runs all variants on it (so `mlp-d` and `kal` share passes). Files that fail are reported in
/// [`Report::errors`] and the others still run.
pub fn replay_files(
    files: &[PathBuf],
    variants: &[VariantCode],
    options: &ReplayOptions,
    progress: &dyn Progress,
    figures: &dyn Figures,
) -> Report {
    // rayon's own meaning of 0: one thread per core.
    let threads = options.threads;
    let names = output_names(files);
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
        Ok(pool) => pool,
        Err(e) => {
            let mut report = Report::default();
            report.errors.push(FileError {
                file: String::new(),
                error: format!(
                    "cannot start the replay's threads ({threads}; 0 is one per core): {e}"
                ),
            });
            return report;
        }
    };
    // In input order; each file on whichever thread is free.
    let results: Vec<(usize, Result<FileOutcome, String>)> = pool.install(|| {
        use rayon::prelude::*;
        files
            .par_iter()
            .enumerate()
            .map(|(i, file)| {
                // A bug must not take the other files down with it.
                let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    one_file(file, &names[i], variants, options, progress, figures)
                }))
                .unwrap_or_else(|panic| {
                    let what = panic
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| panic.downcast_ref::<String>().cloned())
                        .unwrap_or_default();
                    Err(anyhow!(
                        "{}: internal error while replaying: {what}",
                        file.display()
                    ))
                })
                .map_err(|e| format!("{e:#}"));
                progress.file_done(&file.display().to_string());
                (i, outcome)
            })
            .collect()
    });
    let mut report = Report::default();
    for (i, outcome) in results {
        let file = files[i].display().to_string();
        match outcome {
            Ok(outcome) => report.add(file, outcome),
            Err(error) => report.errors.push(FileError { file, error }),
        }
    }
    report
}

/// Output names: each input's stem, numbered where two inputs share one.
fn output_names(files: &[PathBuf]) -> Vec<String> {
    let stems: Vec<String> = files
        .iter()
        .map(|f| {
            f.file_stem().map_or_else(
                || "recording".to_owned(),
                |s| s.to_string_lossy().into_owned(),
            )
        })
        .collect();
    stems
        .iter()
        .enumerate()
        .map(|(i, stem)| {
            if stems.iter().filter(|s| *s == stem).count() > 1 {
                format!("{stem}-{}", i + 1)
            } else {
                stem.clone()
            }
        })
        .collect()
}

impl Report {
    /// One file's rows, its verification (an error where it differs) and its output errors.
    fn add(&mut self, file: String, outcome: FileOutcome) {
        self.rows.extend(outcome.rows);
        if let Some(v) = outcome.verified {
            if !v.identical {
                self.errors.push(FileError {
                    file: file.clone(),
                    error: format!(
                        "{file}: replaying `{}` does not reproduce the recorded estimates: {}",
                        v.estimator,
                        v.first_difference.as_deref().unwrap_or("?")
                    ),
                });
            }
            self.verified.push(v);
        }
        self.errors
            .extend(outcome.errors.into_iter().map(|error| FileError {
                file: file.clone(),
                error,
            }));
    }
}

struct FileOutcome {
    rows: Vec<Row>,
    verified: Option<VerifyRow>,
    /// Outputs (MCAP, plot) that could not be written; the rows stand.
    errors: Vec<String>,
}

fn one_file(
    file: &Path,
    stem: &str,
    variants: &[VariantCode],
    options: &ReplayOptions,
    progress: &dyn Progress,
    figures: &dyn Figures,
) -> Result<FileOutcome> {
    let recording = read(file)?;
    let ticks = recording.measurements.len() as u64;
    progress.add_work(ticks * (variants.len() as u64 + u64::from(options.verify)));
    let advance = |n: u64| progress.advance(n);
    let series = replay(&recording, variants, &advance)?;
    let name = recording.name();
    let rows = series
        .iter()
        .map(|s| Row {
            file: name.clone(),
            scenario: recording.scenario().to_owned(),
            estimator: s.variant.name().to_owned(),
            rmse: s.rmse,
            ticks: s.ticks,
        })
        .collect();
    let verified = if options.verify {
        let v = verify(&recording)?;
        advance(ticks);
        Some(VerifyRow {
            file: name.clone(),
            estimator: v.variant.name().to_owned(),
            compared: v.compared,
            identical: v.difference.is_none(),
            first_difference: v.difference.map(|d| {
                format!(
                    "tick {}, {}: recorded {}, replayed {}",
                    d.tick, d.field, d.recorded, d.replayed
                )
            }),
        })
    } else {
        None
    };
    let mut errors = Vec::new();
    if let Some(dir) = &options.out {
        let out = dir.join(format!("{stem}.replay.mcap"));
        if let Err(e) = write_mcap(&recording, &series, &out) {
            errors.push(format!("{}: {e:#}", out.display()));
        }
    }
    if let Some(dir) = &options.plot {
        let out = dir.join(format!("{stem}.svg"));
        let title = format!("{} — {}", recording.scenario(), stem);
        if let Err(e) = figures.time_response(&out, &title, &recording, &series) {
            errors.push(format!("{}: {e:#}", out.display()));
        }
    }
    Ok(FileOutcome {
        rows,
        verified,
        errors,
    })
}
