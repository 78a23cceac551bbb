//! `slipstream`: the user's entry point to the braking research stack.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use slipstream_run::{Mode, Overrun, RunSpec};
use slipstream_services::LaunchOptions;
use slipstream_sim::TickSink;
use std::io::Write;
use std::process::ExitCode;

mod eval;
mod models;
mod replay;
mod sweep;
#[cfg(feature = "train")]
mod train;

#[derive(Parser)]
#[command(
    name = "slipstream",
    version,
    about = "Braking control with learned friction estimation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one scenario in-process (plant, estimator and controller in one thread).
    Sim(SimArgs),
    /// Run one scenario on the multi-process stack (plant, estimator, controller processes).
    Run(RunArgs),
    /// Show the topics, counts, duration and run manifest of a recording.
    Inspect {
        /// The MCAP file.
        file: std::path::PathBuf,
    },
    /// Rebuild a valid, indexed MCAP file from a damaged one (a recorder killed mid-run).
    Recover {
        /// The damaged recording.
        input: std::path::PathBuf,
        /// Where to write the recovered file.
        #[arg(short = 'o', long = "output")]
        output: std::path::PathBuf,
    },
    /// Re-feed recorded streams to estimator variants offline and compare their RMSE.
    Replay(replay::ReplayArgs),
    /// Run the scenario suite through the stack and write the paper's tables and figures.
    Eval(eval::EvalArgs),
    /// Monte-Carlo runs over scenarios drawn from a sweep spec, with ratios to gt and a report.
    Sweep(sweep::SweepArgs),
    /// List the scenario suite.
    Scenarios,
    /// The sample layouts for other languages: `--python` prints them as ctypes structures
    /// (the source of python/slipstream_tools/samples.py).
    Schemas {
        #[arg(long, required = true)]
        python: bool,
    },
    /// Networks for the learned variants: `models check DIR` says whether a folder fits.
    #[command(subcommand)]
    Models(models::ModelsCommand),
    /// Train mlp-s and mlp-d on the paper's dataset (docs/learning.md) and write their weights and card.
    #[cfg(feature = "train")]
    Train(train::TrainArgs),
    /// Train the networks (this build has no training: rebuild with `--features train`).
    #[cfg(not(feature = "train"))]
    #[command(disable_help_flag = true)]
    Train {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
        args: Vec<String>,
    },
}

#[derive(clap::Args)]
struct SimArgs {
    #[command(flatten)]
    spec: RunSpec,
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
    // The estimators this process runs are batch ones (the stack's run in processes of their
    // own): their MC-dropout masks are drawn once and read by every run, the same bits faster.
    slipstream_estimator::learned::share_masks_across_runs();
    match cli.command {
        Command::Sim(args) => sim(args),
        Command::Run(args) => run_stack(args),
        Command::Scenarios => scenarios(),
        Command::Schemas { .. } => emit(&slipstream_schemas::python::module()),
        Command::Inspect { file } => inspect(&file),
        Command::Recover { input, output } => {
            let recovery = slipstream_recorder::recover(&input, &output)?;
            emit(&recovery.text(&input, &output))
        }
        #[cfg(feature = "train")]
        Command::Train(args) => train::train(args),
        #[cfg(not(feature = "train"))]
        Command::Train { .. } => anyhow::bail!(
            "this slipstream was built without training; build it with \
             `cargo build --release --features train` and run `slipstream train` again"
        ),
        Command::Replay(args) => replay::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Models(command) => models::run(command),
    }
}

#[derive(clap::Args)]
struct RunArgs {
    #[command(flatten)]
    sim: SimArgs,
    /// lockstep: the plant waits for each command (deterministic, as fast as it goes);
    /// realtime: 1 kHz on the wall clock with a deadline per tick.
    #[arg(long, value_enum, default_value_t = Mode::default())]
    mode: Mode,
    /// Realtime: what the plant does after a stall (a tick a period or more late). skip: the
    /// ticks whose time passed are integrated with the command held, unpublished; stretch:
    /// the tick clock restarts, simulated time falls behind the wall clock.
    #[arg(long, value_enum, default_value_t = Overrun::default())]
    overrun: Overrun,
    /// Record every channel to this MCAP file (default: a new file under runs/).
    #[arg(long, value_name = "FILE.mcap", conflicts_with = "no_record")]
    out: Option<std::path::PathBuf>,
    /// Run without the recorder.
    #[arg(long)]
    no_record: bool,
    /// Serve every channel live to Foxglove (Open connection → Foxglove WebSocket) on
    /// HOST:PORT. Needs slipstream-live: `cargo build --release -p slipstream-live`.
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1,
          default_missing_value = slipstream_run::DEFAULT_LIVE_ADDRESS)]
    live: Option<slipstream_run::LiveAddress>,
    /// Samples a second the live view forwards per topic (logs always go out).
    #[arg(long, value_name = "HZ", default_value_t = slipstream_run::DEFAULT_LIVE_RATE_HZ,
          requires = "live")]
    live_rate: f64,
    /// Run this program in place of slipstream-estimator (through `sh -c`, so it may carry
    /// arguments), say `python3 python/examples/fixed.py`: it reads the run from its environment
    /// and answers each measurement with an estimate (docs/python.md). `--estimator` then only
    /// labels the run.
    #[arg(long, value_name = "CMD")]
    estimator_cmd: Option<String>,
    /// The scheduling study's settings (docs/timing.md#scheduling-and-placement).
    #[command(flatten, next_help_heading = "Scheduling")]
    scheduling: slipstream_run::Scheduling,
}

fn run_stack(args: RunArgs) -> Result<()> {
    let spec = &args.sim.spec;
    let record = if args.no_record {
        None
    } else {
        Some(args.out.clone().unwrap_or_else(|| spec.default_recording()))
    };
    let sink = match &args.sim.trace {
        Some(path) => Some(Box::new(
            slipstream_sim::TraceWriter::create(path)
                .with_context(|| format!("cannot create trace file {}", path.display()))?,
        ) as Box<dyn TickSink>),
        None => None,
    };
    let options = LaunchOptions {
        mode: args.mode,
        overrun: args.overrun,
        scheduling: args.scheduling.clone(),
        sink,
        record,
        live: args
            .live
            .clone()
            .map(|address| slipstream_services::LiveOptions {
                address,
                rate_hz: args.live_rate,
            }),
        estimator_cmd: args.estimator_cmd.clone(),
    };
    let summary = slipstream_services::launch(spec, options)?;
    if args.sim.json {
        return emit(&(serde_json::to_string(&summary)? + "\n"));
    }
    let config = spec.run_config()?;
    emit(&summary.text(&config, args.overrun))
}

fn sim(args: SimArgs) -> Result<()> {
    let config = args.spec.run_config()?;
    let summary = match &args.trace {
        None => slipstream_sim::run(&config),
        Some(path) => slipstream_sim::run_traced(&config, path)
            .with_context(|| format!("cannot write trace file {}", path.display()))?,
    }
    .with_context(|| format!("scenario `{}`", config.scenario.name))?;
    if args.json {
        emit(&(serde_json::to_string(&summary)? + "\n"))
    } else {
        emit(&summary.text(&config))
    }
}

/// Writes to stdout; a reader that went away (`| head`) is not an error.
fn emit(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(e).context("cannot write to stdout")
        }
        _ => Ok(()),
    }
}

fn inspect(file: &std::path::Path) -> Result<()> {
    let inspection = slipstream_recorder::inspect(file)?;
    emit(&inspection.text(file, slipstream_run::manifest::readable))
}

fn scenarios() -> Result<()> {
    emit(&slipstream_scenarios::table(&slipstream_scenarios::suite()?))
}
