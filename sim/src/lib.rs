//! The in-process loop: one scenario, one estimator, one controller, stepped tick by tick in
//! the order of docs/timing.md#ticks-and-their-order, without any IPC. The multi-process stack must reproduce it bit for bit.

pub mod trace;

pub use trace::{run_traced, TickSink, TraceWriter};

use serde::Serialize;
use slipstream_controller::{
    AntiLock, Caution, ControllerConfig, ControllerError, ControllerEvent, ControllerProfile,
    SlipController,
};
use slipstream_estimator::{BuildError, EstimatorConfig, Rmse};
use slipstream_plant::{Plant, PlantError, PlantStatus};
use slipstream_scenarios::Scenario;
use slipstream_schemas::{Command, Estimate, LoopMode, Measurement, Truth, VariantCode};

/// Everything one run needs.
#[derive(Debug, Clone)]
pub struct RunConfig {
    pub scenario: Scenario,
    pub estimator: EstimatorConfig,
    pub controller_profile: ControllerProfile,
    /// Loop mode; the scenario's when `None`.
    pub loop_mode: Option<LoopMode>,
    /// Sensor-noise seed; the scenario's when `None`.
    pub seed: Option<u64>,
    /// The controller's anti-lock guard (on by default; off gives the paper's plain PI).
    pub anti_lock: bool,
    /// k of the cautious set point λ̂* − k·σ (0: the estimate itself).
    pub caution_k: f64,
}

impl RunConfig {
    /// The default configuration of a variant on a scenario.
    pub fn new(scenario: Scenario, estimator: EstimatorConfig) -> Self {
        Self {
            scenario,
            estimator,
            controller_profile: ControllerProfile::DEFAULT,
            loop_mode: None,
            seed: None,
            anti_lock: true,
            caution_k: Self::DEFAULT_CAUTION_K,
        }
    }

    /// k of the cautious set point unless another is asked for (README, "Anti-lock").
    pub const DEFAULT_CAUTION_K: f64 = 0.0;

    pub fn loop_mode(&self) -> LoopMode {
        self.loop_mode.unwrap_or(self.scenario.loop_mode)
    }

    pub fn seed(&self) -> u64 {
        self.seed.unwrap_or(self.scenario.seed)
    }

    /// The controller configuration this run uses.
    pub fn controller_config(&self) -> ControllerConfig {
        let vehicle = &self.scenario.vehicle;
        let (radius, brake) = (vehicle.wheel_radius_m, vehicle.max_brake_torque_nm);
        let mut config = match self.loop_mode() {
            LoopMode::Closed => ControllerConfig::closed_loop(radius, brake),
            LoopMode::Open => {
                ControllerConfig::open_loop(radius, brake, self.scenario.open_loop_torque_nm())
            }
        };
        config.profile = self.controller_profile;
        config.vehicle = Some(*vehicle);
        config.anti_lock = self.anti_lock.then_some(AntiLock::DEFAULT);
        config.caution = Caution {
            k: self.caution_k,
            ..Caution::NONE
        };
        config
    }
}

/// A run that could not start. Each names its part and carries the part's error in its text,
/// not as a source, so that a report of the whole chain says it once.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("plant: {0}")]
    Plant(PlantError),
    #[error("estimator: {0}")]
    Estimator(BuildError),
    #[error("controller: {0}")]
    Controller(ControllerError),
}

impl From<PlantError> for SimError {
    fn from(e: PlantError) -> Self {
        Self::Plant(e)
    }
}

impl From<BuildError> for SimError {
    fn from(e: BuildError) -> Self {
        Self::Estimator(e)
    }
}

impl From<ControllerError> for SimError {
    fn from(e: ControllerError) -> Self {
        Self::Controller(e)
    }
}

/// The samples of one tick, in the order they were produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRecord {
    pub measurement: Measurement,
    pub truth: Truth,
    pub estimate: Estimate,
    pub command: Command,
    /// Set when the controller entered or left its fallback this tick.
    pub event: Option<ControllerEvent>,
}

/// What a run gives: the fields of `slipstream sim --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    pub scenario: String,
    pub estimator: VariantCode,
    #[serde(rename = "loop")]
    pub loop_mode: LoopMode,
    pub controller: String,
    pub seed: u64,
    /// Ticks executed (commands applied).
    pub ticks: u64,
    /// Whether the ground speed reached the stop speed (rather than the time limit).
    pub stopped: bool,
    /// Whether the wheel locked (slip ≥ 0.99) at any tick.
    pub wheel_locked: bool,
    /// Ticks on which it was locked: a brief lock at a surface change is not a skid to a stop.
    pub locked_ticks: u64,
    /// The longest run of locked ticks.
    pub longest_lock_ticks: u64,
    /// Releases of the anti-lock guard.
    pub releases: u64,
    /// Ticks whose estimate had a σ, and those of them with |λ̂* − λ*| ≤ 2σ: the σ's
    /// calibration (a calibrated σ covers about 95 %).
    pub sigma_ticks: u64,
    pub within_2_sigma_ticks: u64,
    pub stop_distance_m: f64,
    pub stop_time_s: f64,
    /// RMSE of the offered set point λ̂* against the true λ*, over every tick; on a tick
    /// without a valid estimate, of the controller's fallback set point instead.
    pub rmse: f64,
    /// Ticks on which the controller used its fallback set point.
    pub fallback_ticks: u64,
}

/// Accumulates a [`RunSummary`] from tick records: shared by the in-process loop and the stack.
impl RunSummary {
    /// The summary as `sim` and `run` print it for a person.
    pub fn text(&self, config: &RunConfig) -> String {
        let s = self;
        let scenario = &config.scenario;
        let outcome = if s.stopped {
            format!("slowed to {} m/s", scenario.stop_speed_mps)
        } else {
            format!("time limit of {} s reached", scenario.time_limit_s)
        };
        let mut text = format!(
            "scenario     {} — {}\n\
             estimator    {} ({} loop, controller `{}`, seed {})\n\
             outcome      {outcome}{}\n\
             distance     {:.1} m\n\
             time         {:.3} s ({} ticks)\n\
             λ* RMSE      {:.4}\n",
            s.scenario,
            scenario.description,
            s.estimator,
            s.loop_mode,
            s.controller,
            s.seed,
            if s.wheel_locked {
                format!(", the wheel locked for {} ms", s.locked_ticks)
            } else {
                String::new()
            },
            s.stop_distance_m,
            s.stop_time_s,
            s.ticks,
            s.rmse,
        );
        if s.releases > 0 {
            let releases = if s.releases == 1 {
                "release"
            } else {
                "releases"
            };
            let lock = match s.longest_lock_ticks {
                0 => "the wheel never locked".to_owned(),
                ms => format!("the longest lock {ms} ms"),
            };
            text += &format!("anti-lock    {} {releases}, {lock}\n", s.releases);
        }
        if s.fallback_ticks > 0 {
            text += &format!(
                "fallback     {} ticks on the conservative set point\n",
                s.fallback_ticks
            );
        }
        text
    }
}

#[derive(Debug, Clone, Default)]
pub struct SummaryBuilder {
    ticks: u64,
    rmse: Rmse,
    locked_ticks: u64,
    lock_run: u64,
    longest_lock_ticks: u64,
    releases: u64,
    sigma_ticks: u64,
    within_2_sigma_ticks: u64,
    fallback_ticks: u64,
}

impl SummaryBuilder {
    pub fn add(&mut self, record: &TickRecord) {
        // While the estimator offers nothing (a learned variant's warm-up) the loop runs on
        // the controller's fallback: that is the set point of the tick.
        let offered = record.estimate.optimal_slip_or(record.command.set_point);
        self.rmse.add(offered, record.truth.optimal_slip);
        self.ticks += 1;
        self.locked_ticks += u64::from(record.truth.wheel_locked);
        self.lock_run = if record.truth.wheel_locked != 0 {
            self.lock_run + 1
        } else {
            0
        };
        self.longest_lock_ticks = self.longest_lock_ticks.max(self.lock_run);
        self.releases = u64::from(record.command.releases);
        let e = &record.estimate;
        if e.valid != 0 && e.sigma.is_finite() && record.truth.optimal_slip.is_finite() {
            self.sigma_ticks += 1;
            let error = (e.optimal_slip - record.truth.optimal_slip).abs();
            self.within_2_sigma_ticks += u64::from(error <= 2.0 * e.sigma);
        }
        self.fallback_ticks += u64::from(record.command.fallback);
    }

    /// The summary, given the truth after the last tick.
    pub fn finish(
        &self,
        config: &RunConfig,
        final_truth: &Truth,
        status: PlantStatus,
    ) -> RunSummary {
        RunSummary {
            scenario: config.scenario.name.clone(),
            estimator: config.estimator.variant,
            loop_mode: config.loop_mode(),
            controller: config.controller_profile.name.to_owned(),
            seed: config.seed(),
            ticks: self.ticks,
            stopped: status == PlantStatus::Stopped,
            wheel_locked: self.locked_ticks > 0 || final_truth.wheel_locked != 0,
            locked_ticks: self.locked_ticks,
            longest_lock_ticks: self.longest_lock_ticks,
            releases: self.releases,
            sigma_ticks: self.sigma_ticks,
            within_2_sigma_ticks: self.within_2_sigma_ticks,
            stop_distance_m: final_truth.position_m,
            stop_time_s: final_truth.t_ns as f64 * 1e-9,
            rmse: self.rmse.value(),
            fallback_ticks: self.fallback_ticks,
        }
    }
}

/// Runs the scenario to its end and calls `observe` with every tick's samples.
pub fn run_with(
    config: &RunConfig,
    mut observe: impl FnMut(&TickRecord),
) -> Result<RunSummary, SimError> {
    let mut plant = Plant::new(config.scenario.plant_config(config.seed()))?;
    let mut estimator = config.estimator.build(config.scenario.vehicle)?;
    let mut controller = SlipController::new(config.controller_config())?;
    let mut summary = SummaryBuilder::default();
    let status = loop {
        let tick = plant.observe();
        let estimate = estimator.step(&tick.measurement, tick.truth.optimal_slip);
        let output = controller.step(&tick.measurement, Some(&estimate));
        let record = TickRecord {
            measurement: tick.measurement,
            truth: tick.truth,
            estimate,
            command: output.command,
            event: output.event,
        };
        summary.add(&record);
        observe(&record);
        let status = plant.advance(output.command.torque_nm);
        if status != PlantStatus::Running {
            break status;
        }
    };
    let final_truth = plant.observe().truth;
    Ok(summary.finish(config, &final_truth, status))
}

/// Runs the scenario to its end.
pub fn run(config: &RunConfig) -> Result<RunSummary, SimError> {
    run_with(config, |_| {})
}
