//! `slipstream`: the user's entry point to the braking research stack.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use slipstream_controller::ControllerProfile;
use slipstream_estimator::EstimatorConfig;
use slipstream_schemas::{LoopMode, VariantCode};
use slipstream_sim::{RunConfig, RunSummary};
use std::process::ExitCode;

mod trace;

#[derive(Parser)]
#[command(name = "slipstream", version, about = "Braking control with learned friction estimation")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one scenario in-process (plant, estimator and controller in one thread).
    Sim(SimArgs),
    /// List the scenario suite.
    Scenarios,
}

#[derive(Clone, Copy, ValueEnum)]
enum LoopArg {
    Closed,
    Open,
}

#[derive(clap::Args)]
struct SimArgs {
    /// Scenario: a suite name (see `slipstream scenarios`) or a path to a TOML file.
    #[arg(long, default_value = "dws")]
    scenario: String,
    /// Estimator variant.
    #[arg(long, default_value = "rls")]
    estimator: String,
    /// Closed loop (PI on the estimate) or open loop (constant torque); the scenario's by default.
    #[arg(long = "loop", value_enum)]
    loop_mode: Option<LoopArg>,
    /// Sensor-noise seed; the scenario's by default.
    #[arg(long)]
    seed: Option<u64>,
    /// Controller gains profile (`tuned` or `authors`).
    #[arg(long, default_value = ControllerProfile::DEFAULT.name)]
    controller: String,
    /// Print one JSON object instead of the readable summary.
    #[arg(long)]
    json: bool,
    /// Also write every tick (truth, estimate, command) to this CSV file.
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<std::path::PathBuf>,
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Sim(args) => sim(args),
        Command::Scenarios => scenarios(),
    }
}

/// A variant this build can run, or an error listing those it can.
fn variant(name: &str) -> Result<VariantCode> {
    let available = EstimatorConfig::available_names().join(", ");
    let variant = VariantCode::from_name(name)
        .ok()
        .filter(|v| EstimatorConfig::available().contains(v))
        .ok_or_else(|| anyhow::anyhow!("unknown estimator `{name}`; valid: {available}"))?;
    Ok(variant)
}

fn sim(args: SimArgs) -> Result<()> {
    let scenario = slipstream_scenarios::load(&args.scenario)?;
    let estimator = EstimatorConfig::for_variant(variant(&args.estimator)?);
    let mut config = RunConfig::new(scenario, estimator);
    config.controller_profile = ControllerProfile::from_name(&args.controller)?;
    config.loop_mode = args.loop_mode.map(|l| match l {
        LoopArg::Closed => LoopMode::Closed,
        LoopArg::Open => LoopMode::Open,
    });
    config.seed = args.seed;
    let summary = match &args.trace {
        None => slipstream_sim::run(&config),
        Some(path) => trace::run_traced(&config, path)?,
    }
    .with_context(|| format!("scenario `{}`", config.scenario.name))?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_summary(&config, &summary);
    }
    Ok(())
}

fn print_summary(config: &RunConfig, s: &RunSummary) {
    let scenario = &config.scenario;
    println!("scenario     {} — {}", s.scenario, scenario.description);
    println!("estimator    {} ({} loop, controller `{}`, seed {})", s.estimator, s.loop_mode, s.controller, s.seed);
    let outcome = if s.stopped {
        format!("slowed to {} m/s", scenario.stop_speed_mps)
    } else {
        format!("time limit of {} s reached", scenario.time_limit_s)
    };
    println!("outcome      {outcome}{}", if s.wheel_locked { ", WHEEL LOCKED" } else { "" });
    println!("distance     {:.1} m", s.stop_distance_m);
    println!("time         {:.3} s ({} ticks)", s.stop_time_s, s.ticks);
    println!("λ* RMSE      {:.4}", s.rmse);
    if s.fallback_ticks > 0 {
        println!("fallback     {} ticks on the conservative set point", s.fallback_ticks);
    }
}

fn scenarios() -> Result<()> {
    println!("{:<6} {:<10} {:>6} {:>6}  description", "name", "vehicle", "v0", "stop");
    for s in slipstream_scenarios::suite()? {
        println!("{:<6} {:<10} {:>6} {:>6}  {}", s.name, s.vehicle_profile, s.initial_speed_mps, s.stop_speed_mps, s.description);
    }
    Ok(())
}
