//! What every process of a run is told: the same arguments, so each builds the same run.

use anyhow::{anyhow, Result};
use slipstream_controller::ControllerProfile;
use slipstream_estimator::learned::{ModelSource, WindowOrder};
use slipstream_estimator::EstimatorConfig;
use slipstream_schemas::{LoopMode, VariantCode};
use slipstream_sim::RunConfig;
use std::sync::LazyLock;

/// The estimator `sim` and `run` use when none is named: the recommended one, `fuse`, which
/// locks the wheel least and stops closest to `gt` on the generalisation and noise sweeps
/// (README, "Choosing an estimator").
pub const DEFAULT_ESTIMATOR: VariantCode = VariantCode::Fuse;

/// How the plant paces ticks (docs/timing.md#realtime).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    #[default]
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

/// What the realtime plant does when a tick starts a whole period or more late, after a stall
/// of the host or of the plant itself (docs/timing.md#overruns). Either way no tick is published into a
/// deadline that has already passed, so one stall is one overrun, not a run of misses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Overrun {
    /// Skip the ticks whose time has passed: the plant integrates them with the last command
    /// held (as a real wheel would go on turning), publishes nothing for them, and goes on with
    /// the tick of the current time. Simulated time keeps to the wall clock.
    #[default]
    Skip,
    /// Stretch time: the late tick is run as if on time and the tick clock restarts from it.
    /// Every tick is published; simulated time falls behind the wall clock by each stall.
    Stretch,
}

impl Overrun {
    pub fn name(self) -> &'static str {
        match self {
            Self::Skip => "skip",
            Self::Stretch => "stretch",
        }
    }
}

/// A controller gains profile on the command line: one of [`ControllerProfile::ALL`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerArg(pub ControllerProfile);

static PROFILES: LazyLock<Vec<ControllerArg>> = LazyLock::new(|| {
    ControllerProfile::ALL
        .iter()
        .copied()
        .map(ControllerArg)
        .collect()
});

impl clap::ValueEnum for ControllerArg {
    fn value_variants<'a>() -> &'a [Self] {
        &PROFILES
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.0.name))
    }
}

impl Default for ControllerArg {
    fn default() -> Self {
        Self(ControllerProfile::DEFAULT)
    }
}

/// The run, as command-line arguments shared by `sim`, `run`, the services and replay.
#[derive(Debug, Clone, clap::Args)]
pub struct RunSpec {
    /// Scenario: a suite name (see `slipstream scenarios`) or a path to a TOML file.
    #[arg(long, default_value = "dws")]
    pub scenario: String,
    /// Estimator variant.
    #[arg(long, value_enum, default_value_t = DEFAULT_ESTIMATOR)]
    pub estimator: VariantCode,
    /// Closed loop (PI on the estimate) or open loop (constant torque); the scenario's by default.
    #[arg(long = "loop", value_enum)]
    pub loop_mode: Option<LoopMode>,
    /// Sensor-noise seed; the scenario's by default.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Controller gains profile.
    #[arg(long, value_enum, default_value_t = ControllerArg::default())]
    pub controller: ControllerArg,
    /// Folder with mlp-s.safetensors and mlp-d.safetensors; the shipped models by default.
    #[arg(long, value_name = "DIR")]
    pub models: Option<std::path::PathBuf>,
    /// Feed the learned variants their window sorted by slip, highest first.
    #[arg(long)]
    pub sort_window: bool,
    /// The controller's anti-lock guard: off gives the paper's plain PI, which lets the wheel
    /// lock when the runway loses grip.
    #[arg(long, value_enum, default_value_t = Switch::On)]
    pub anti_lock: Switch,
    /// Back the set point off the estimate by K standard deviations (λ̂* − K·σ, never below
    /// half of λ̂*; variants without σ are tracked as they are).
    #[arg(long, value_name = "K", default_value_t = RunConfig::DEFAULT_CAUTION_K)]
    pub caution: f64,
}

/// On or off, on the command line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Switch {
    #[default]
    On,
    Off,
}

impl Switch {
    pub fn name(self) -> &'static str {
        match self {
            Self::On => "on",
            Self::Off => "off",
        }
    }
}

impl std::fmt::Display for ControllerArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0.name)
    }
}

impl RunSpec {
    /// Where a run's recording goes when no file is named:
    /// `runs/SCENARIO-VARIANT-YYYYMMDDTHHMMSSZ.mcap`, stamped with the UTC time now.
    pub fn default_recording(&self) -> std::path::PathBuf {
        let now = time::OffsetDateTime::now_utc();
        let stamp = format!(
            "{:04}{:02}{:02}T{:02}{:02}{:02}Z",
            now.year(),
            u8::from(now.month()),
            now.day(),
            now.hour(),
            now.minute(),
            now.second()
        );
        let stem = std::path::Path::new(&self.scenario)
            .file_stem()
            .map_or_else(
                || self.scenario.clone(),
                |s| s.to_string_lossy().into_owned(),
            );
        std::path::PathBuf::from("runs").join(format!("{stem}-{}-{stamp}.mcap", self.estimator))
    }

    /// The default run of `variant` on `scenario`.
    pub fn new(scenario: &str, variant: VariantCode) -> Self {
        Self {
            scenario: scenario.to_owned(),
            estimator: variant,
            loop_mode: None,
            seed: None,
            controller: ControllerArg::default(),
            models: None,
            sort_window: false,
            anti_lock: Switch::On,
            caution: RunConfig::DEFAULT_CAUTION_K,
        }
    }

    /// The run configuration every process builds from the same arguments.
    pub fn run_config(&self) -> Result<RunConfig> {
        let scenario = slipstream_scenarios::load(&self.scenario)?;
        let mut config = RunConfig::new(scenario, self.estimator_config(self.estimator));
        config.controller_profile = self.controller.0;
        config.loop_mode = self.loop_mode;
        config.seed = self.seed;
        config.anti_lock = self.anti_lock == Switch::On;
        config.caution_k = self.caution;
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
                .map_err(|e| anyhow!("bad run arguments {args:?}: {e}"))?;
        Ok(parsed.spec)
    }

    /// The same run as arguments for a service process.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = vec![
            "--scenario".to_owned(),
            self.scenario.clone(),
            "--estimator".to_owned(),
            self.estimator.name().to_owned(),
            "--controller".to_owned(),
            self.controller.0.name.to_owned(),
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
        if self.anti_lock != Switch::On {
            args.extend(["--anti-lock".to_owned(), self.anti_lock.name().to_owned()]);
        }
        if self.caution != RunConfig::DEFAULT_CAUTION_K {
            args.extend(["--caution".to_owned(), self.caution.to_string()]);
        }
        args
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_round_trip() {
        let mut spec = RunSpec::new("wdw", VariantCode::Rls);
        spec.seed = Some(9);
        spec.loop_mode = Some(LoopMode::Open);
        spec.controller = ControllerArg(ControllerProfile::AUTHORS);
        spec.sort_window = true;
        let back = RunSpec::from_args(&spec.to_args()).unwrap();
        assert_eq!(back.to_args(), spec.to_args());
        assert_eq!(back.estimator, VariantCode::Rls);
        assert_eq!(back.controller, spec.controller);
    }

    #[test]
    fn an_unknown_estimator_names_the_valid_ones() {
        let err = RunSpec::from_args(&["--estimator".into(), "lstm".into()]).unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("lstm") && text.contains("kal"), "{text}");
    }
}
