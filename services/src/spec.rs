//! What every process of a run is told: the same arguments, so each builds the same run.

use anyhow::{Context, Result};
use slipstream_controller::ControllerProfile;
use slipstream_estimator::learned::{ModelSource, WindowOrder};
use slipstream_estimator::EstimatorConfig;
use slipstream_schemas::{LoopMode, VariantCode};
use slipstream_sim::RunConfig;

/// How the plant paces ticks (SPEC §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The plant waits for command k before integrating: as fast as the chain allows, deterministic.
    Lockstep,
    /// 1 kHz on the wall clock; a command that misses its deadline is replaced by the previous one.
    Realtime,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        }
    }
}

/// The run, as command-line arguments shared by the launcher and the services.
#[derive(Debug, Clone, clap::Args)]
pub struct RunSpec {
    /// Scenario: a suite name (see `slipstream scenarios`) or a path to a TOML file.
    #[arg(long, default_value = "dws")]
    pub scenario: String,
    /// Estimator variant.
    #[arg(long, default_value = "kal")]
    pub estimator: String,
    /// Closed loop (PI on the estimate) or open loop (constant torque); the scenario's by default.
    #[arg(long = "loop", value_parser = parse_loop)]
    pub loop_mode: Option<LoopMode>,
    /// Sensor-noise seed; the scenario's by default.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Controller gains profile (`tuned` or `authors`).
    #[arg(long, default_value = ControllerProfile::DEFAULT.name)]
    pub controller: String,
    /// Folder with mlp-s.safetensors and mlp-d.safetensors; the shipped models by default.
    #[arg(long, value_name = "DIR")]
    pub models: Option<std::path::PathBuf>,
    /// Feed the learned variants their window sorted by slip, highest first.
    #[arg(long)]
    pub sort_window: bool,
}

fn parse_loop(s: &str) -> Result<LoopMode, String> {
    LoopMode::from_name(s).map_err(|e| e.to_string())
}

impl RunSpec {
    /// The variant, or an error listing the valid ones.
    pub fn variant(&self) -> Result<VariantCode> {
        let available = EstimatorConfig::available_names().join(", ");
        VariantCode::from_name(&self.estimator)
            .ok()
            .filter(|v| EstimatorConfig::available().contains(v))
            .ok_or_else(|| {
                anyhow::anyhow!("unknown estimator `{}`; valid: {available}", self.estimator)
            })
    }

    /// The run configuration every process builds from the same arguments.
    pub fn run_config(&self) -> Result<RunConfig> {
        let scenario = slipstream_scenarios::load(&self.scenario)?;
        let mut config = RunConfig::new(scenario, self.estimator_config(self.variant()?));
        config.controller_profile = ControllerProfile::from_name(&self.controller)?;
        config.loop_mode = self.loop_mode;
        config.seed = self.seed;
        Ok(config)
    }

    /// The estimator settings these arguments give `variant` (replay asks this of a recording's
    /// arguments for variants other than the one it ran).
    pub fn estimator_config(&self, variant: VariantCode) -> EstimatorConfig {
        let mut estimator = EstimatorConfig::for_variant(variant);
        if self.sort_window {
            estimator.learned.window_order = WindowOrder::SlipDescending;
        }
        if let Some(dir) = &self.models {
            estimator.learned.models = ModelSource::Dir(dir.clone());
        }
        estimator
    }

    /// The run arguments back from [`RunSpec::to_args`] (as a recording's manifest keeps them).
    pub fn from_args(args: &[String]) -> Result<Self> {
        #[derive(clap::Parser)]
        struct Spec {
            #[command(flatten)]
            spec: RunSpec,
        }
        use clap::Parser;
        let parsed =
            Spec::try_parse_from(std::iter::once("run".to_owned()).chain(args.iter().cloned()))
                .map_err(|e| anyhow::anyhow!("bad run arguments {args:?}: {e}"))?;
        Ok(parsed.spec)
    }

    /// The same run as arguments for a service process.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = vec![
            "--scenario".to_owned(),
            self.scenario.clone(),
            "--estimator".to_owned(),
            self.estimator.clone(),
            "--controller".to_owned(),
            self.controller.clone(),
        ];
        if let Some(mode) = self.loop_mode {
            args.extend(["--loop".to_owned(), mode.name().to_owned()]);
        }
        if let Some(seed) = self.seed {
            args.extend(["--seed".to_owned(), seed.to_string()]);
        }
        if let Some(dir) = &self.models {
            args.extend(["--models".to_owned(), dir.display().to_string()]);
        }
        if self.sort_window {
            args.push("--sort-window".to_owned());
        }
        args
    }
}

/// Arguments of a service process: the run plus where its services live.
#[derive(Debug, Clone, clap::Parser)]
pub struct ServiceArgs {
    #[command(flatten)]
    pub spec: RunSpec,
    /// Namespace of the run's iceoryx2 services.
    #[arg(long)]
    pub namespace: String,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub mode: Mode,
    /// Processes that read every channel (the launcher's observer, the recorder).
    #[arg(long, default_value_t = 1)]
    pub observers: usize,
}

impl ServiceArgs {
    pub fn config(&self) -> Result<RunConfig> {
        self.spec.run_config().context("building the run")
    }
}
