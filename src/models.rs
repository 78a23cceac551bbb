//! `slipstream models check DIR`: whether a folder of networks fits the model layout
//! (docs/learning.md#model-files), every problem named.

use anyhow::{anyhow, bail, Result};
use slipstream_estimator::learned::check::{check_dir, failure, kinds_for};
use slipstream_schemas::VariantCode;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum ModelsCommand {
    /// Check the networks of a folder (as `--models DIR` would use them): tensor names, shapes,
    /// dtype, values, dropout metadata, and an answer on a dry runway's window.
    Check {
        /// The folder: mlp-s.safetensors, mlp-d.safetensors, mlp-cl.safetensors, mlp-r.safetensors.
        dir: PathBuf,
        /// Check only the files these variants need, comma separated (default: every learned
        /// variant's).
        #[arg(long, value_enum, value_delimiter = ',')]
        estimators: Vec<VariantCode>,
        /// Print one JSON array instead of the readable report.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(command: ModelsCommand) -> Result<()> {
    let ModelsCommand::Check {
        dir,
        estimators,
        json,
    } = command;
    let kinds = kinds_for(&estimators).map_err(|e| anyhow!(e))?;
    if !dir.is_dir() {
        bail!(
            "{} is not a folder; give the folder that holds the .safetensors files",
            dir.display()
        );
    }
    let checks = check_dir(&dir, &kinds);
    if json {
        crate::emit(&(serde_json::to_string_pretty(&checks)? + "\n"))?;
    } else {
        crate::emit(&checks.iter().map(|c| c.text()).collect::<String>())?;
    }
    match failure(&dir, &checks, !estimators.is_empty()) {
        Some(why) => Err(anyhow!(why)),
        None => Ok(()),
    }
}
