//! Runway scenarios (docs/scenarios.md#the-suite): the 17-scenario suite shipped in this folder, and the parser
//! of scenario files. A bad file gets an error that names the file, the line and the field.
//!
//! ```toml
//! name = "dws"
//! vehicle = "reference"          # a profile of vehicles.toml
//! initial_speed_mps = 80.0
//! stop_speed_mps = 15.0
//! time_limit_s = 120.0
//! loop = "closed"                # optional: closed (default) or open
//! seed = 15                      # optional: sensor-noise seed (default 1)
//!
//! [noise]                        # optional: the authors' 0.0045 by default
//! speed_sigma_mps = 0.0045
//! wheel_speed_sigma_radps = 0.0045
//!
//! [[segments]]                   # by time (start_s/end_s) or position (start_m/end_m)
//! surface = "dry"                # or burckhardt = { c1, c2, c3 } or pacejka = { b, c, d, e }
//! end_s = 3.0
//!
//! [[segments]]
//! surface = "snow"
//! start_s = 3.0                  # must equal the previous end; the last may be open
//! ```

mod parse;

pub use parse::{parse, Source};

use slipstream_plant::{PlantConfig, Runway, SensorFault, SensorNoise, Vehicle};
use slipstream_schemas::LoopMode;

/// A scenario ready to run.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// Where it was read from (a path, or `scenarios/NAME.toml` for the built-in suite).
    pub file: String,
    /// The file's text, for run manifests.
    pub text: String,
    /// Name of the vehicle profile.
    pub vehicle_profile: String,
    pub vehicle: Vehicle,
    pub initial_speed_mps: f64,
    pub stop_speed_mps: f64,
    pub time_limit_s: f64,
    pub noise: SensorNoise,
    /// Seed of the sensor noise unless a run overrides it.
    pub seed: u64,
    /// Loop mode unless a run overrides it.
    pub loop_mode: LoopMode,
    /// Open-loop torque as a fraction of the largest steady torque on the initial surface.
    pub open_loop_torque_fraction: f64,
    pub runway: Runway,
    /// Faults injected into the measurements (`[[sensor_faults]]`; none in the suite).
    pub faults: Vec<SensorFault>,
}

impl Scenario {
    /// Default margin below the largest torque that does not lock the wheel.
    pub const DEFAULT_OPEN_LOOP_TORQUE_FRACTION: f64 = 0.98;

    /// The plant configuration of the scenario, with the given noise seed.
    pub fn plant_config(&self, seed: u64) -> PlantConfig {
        PlantConfig {
            vehicle: self.vehicle,
            runway: self.runway.clone(),
            initial_speed_mps: self.initial_speed_mps,
            stop_speed_mps: self.stop_speed_mps,
            time_limit_s: self.time_limit_s,
            noise: self.noise,
            seed,
            faults: self.faults.clone(),
        }
    }

    /// The open-loop torque (paper §5.2.1): the largest constant torque that does not lock the
    /// wheel on the initial surface, less the scenario's margin.
    pub fn open_loop_torque_nm(&self) -> f64 {
        let initial = &self.runway.segments()[0].friction;
        self.open_loop_torque_fraction
            * slipstream_plant::max_steady_torque_nm(&self.vehicle, initial)
    }
}

/// Why a scenario could not be loaded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("unknown scenario `{name}`: no such file, and the suite has {valid}")]
    Unknown { name: String, valid: String },
    #[error("{file}:{line}:{column}: field `{field}`: {message}")]
    Invalid {
        file: String,
        line: usize,
        column: usize,
        field: String,
        message: String,
    },
}

macro_rules! suite {
    ($($name:literal),+ $(,)?) => {
        /// Names of the built-in suite, in the paper's order.
        pub const SUITE: &[&str] = &[$($name),+];

        fn suite_text(name: &str) -> Option<&'static str> {
            match name {
                $($name => Some(include_str!(concat!("../", $name, ".toml"))),)+
                _ => None,
            }
        }
    };
}

suite!(
    "d", "w", "s", "dsd", "sds", "wdw", "dwd", "wsw", "sws", "swd", "wds", "dsw", "sdw", "wsd",
    "dws", "ds", "dw"
);

/// The vehicle profiles file (docs/physics.md#vehicle-profiles).
pub const VEHICLES_TOML: &str = include_str!("../vehicles.toml");

/// A scenario of the suite by name.
pub fn builtin(name: &str) -> Result<Scenario, ScenarioError> {
    match suite_text(name) {
        Some(text) => parse(&format!("scenarios/{name}.toml"), text),
        None => Err(ScenarioError::Unknown {
            name: name.to_owned(),
            valid: SUITE.join(", "),
        }),
    }
}

/// The whole suite.
pub fn suite() -> Result<Vec<Scenario>, ScenarioError> {
    SUITE.iter().map(|name| builtin(name)).collect()
}

/// `scenarios` as the table `slipstream scenarios` prints: name, vehicle, initial and stop
/// speed, description.
pub fn table(scenarios: &[Scenario]) -> String {
    let mut text = format!(
        "{:<6} {:<10} {:>6} {:>6}  description\n",
        "name", "vehicle", "v0", "stop"
    );
    for s in scenarios {
        text += &format!(
            "{:<6} {:<10} {:>6} {:>6}  {}\n",
            s.name, s.vehicle_profile, s.initial_speed_mps, s.stop_speed_mps, s.description
        );
    }
    text
}

/// A scenario by suite name or by path to a TOML file.
pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
    let path = std::path::Path::new(name_or_path);
    if suite_text(name_or_path).is_some() && !path.is_file() {
        return builtin(name_or_path);
    }
    match std::fs::read_to_string(path) {
        Ok(text) => parse(name_or_path, &text),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound && !name_or_path.ends_with(".toml") => {
            Err(ScenarioError::Unknown {
                name: name_or_path.to_owned(),
                valid: SUITE.join(", "),
            })
        }
        Err(e) => Err(ScenarioError::Read {
            path: name_or_path.to_owned(),
            reason: e.to_string(),
        }),
    }
}
