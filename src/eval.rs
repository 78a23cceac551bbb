//! `slipstream eval`: the evaluation study's command line (`slipstream_eval` does the work).

use anyhow::{bail, Result};
use slipstream_schemas::{LoopMode, VariantCode};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Closed loop (Table 5: RMSE, distance, time) or open loop (Table 4: RMSE).
    #[arg(long = "loop", value_enum, default_value_t = LoopMode::Closed)]
    loop_mode: LoopMode,
    /// Scenarios, comma separated (default: the whole suite of `slipstream scenarios`).
    #[arg(long, value_delimiter = ',')]
    scenarios: Vec<String>,
    /// Variants, comma separated (default: gt,oracle,fixed,rls,rls-cd,mlp-s,mlp-d,kal,mlp-cl,fuse,
    /// esc,mlp-r in closed loop, rls,rls-cd,mlp-s,mlp-d,kal,mlp-cl,fuse,mlp-r in open loop, where
    /// the set point is not tracked and `esc`'s dither excites nothing).
    #[arg(long, value_enum, value_delimiter = ',')]
    estimators: Vec<VariantCode>,
    /// Where the recordings, report.json, report.md and plots/ go.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Runs at a time (default: one per core).
    #[arg(long, default_value_t = 0)]
    jobs: usize,
    /// Folder with mlp-s.safetensors, mlp-d.safetensors (and card.json); the shipped models
    /// by default.
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Feed the learned variants their window sorted by slip.
    #[arg(long)]
    sort_window: bool,
    /// Another folder of networks (the paper's authors', converted): each learned variant also
    /// runs on them, as VARIANT@NAME, and the report sets the two side by side.
    #[arg(long, value_name = "DIR")]
    compare_models: Option<PathBuf>,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let evaluation = slipstream_eval::run(&slipstream_eval::EvalOptions {
        loop_mode: args.loop_mode,
        scenarios: args.scenarios,
        estimators: args.estimators,
        out: args.out,
        jobs: args.jobs,
        models: args.models,
        sort_window: args.sort_window,
        compare_models: args.compare_models,
    })?;
    crate::emit(&evaluation.markdown)?;
    let report = &evaluation.report;
    eprintln!(
        "{} runs in {:.1} s; report in {}",
        report.rows.len(),
        report.wall_s,
        evaluation.out.join("report.md").display()
    );
    if !report.errors.is_empty() {
        bail!("{} of {} runs failed", report.errors.len(), evaluation.runs);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{Args, Command};

    /// The help names the default lists as `default_variants` has them, in order.
    #[test]
    fn the_help_lists_the_default_variants() {
        let command = EvalArgs::augment_args(Command::new("eval"));
        let help = command
            .get_arguments()
            .find(|a| a.get_id() == "estimators")
            .and_then(|a| a.get_help())
            .map(|h| h.to_string().split_whitespace().collect::<String>())
            .unwrap();
        for mode in [LoopMode::Closed, LoopMode::Open] {
            let names: Vec<String> = slipstream_eval::default_variants(mode)
                .iter()
                .map(|v| v.to_string())
                .collect();
            let list = names.join(",");
            assert!(help.contains(&list), "{mode:?}: {list} not in {help}");
        }
    }
}
