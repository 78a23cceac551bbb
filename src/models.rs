//! `slipstream models check DIR`: whether a folder of networks fits the model layout
//! (docs/learning.md#model-files), every problem named.

use anyhow::{bail, Result};
use slipstream_estimator::learned::check::{check_dir, NetworkCheck};
use slipstream_estimator::learned::NetworkKind;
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
    let mut kinds: Vec<NetworkKind> = Vec::new();
    for v in &estimators {
        let Some(kind) = NetworkKind::of(*v) else {
            bail!("`{v}` runs on no network; the learned variants are mlp-s, mlp-d, kal, mlp-cl, mlp-r");
        };
        if !kinds.contains(&kind) {
            kinds.push(kind);
        }
    }
    if kinds.is_empty() {
        kinds = NetworkKind::ALL.to_vec();
    }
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
        crate::emit(&checks.iter().map(text).collect::<String>())?;
    }
    let failed = checks.iter().filter(|c| !c.ok()).count();
    // A folder that holds only some kinds of network is a common case (one retrained): say how
    // to check just those.
    let present: Vec<&NetworkCheck> = checks.iter().filter(|c| c.file.exists()).collect();
    let hint = if estimators.is_empty() && !present.is_empty() && present.len() < checks.len() {
        let variants: Vec<&str> = present
            .iter()
            .flat_map(|c| c.variants.iter().copied())
            .collect();
        format!(
            "; to check only the networks it has, name their variants: --estimators {}",
            variants.join(",")
        )
    } else {
        String::new()
    };
    if failed > 0 {
        bail!(
            "{failed} of {} network files in {} cannot run{hint}",
            checks.len(),
            dir.display()
        );
    }
    Ok(())
}

fn text(check: &NetworkCheck) -> String {
    let name = check.file.display();
    let used_by = check.variants.join(", ");
    if check.ok() {
        format!(
            "{name}: ok for {used_by} (dropout {}; on a dry runway's window λ̂* = {:.3}, the true peak 0.17)\n",
            check.dropout.unwrap_or(0.0),
            check.dry_answer.unwrap_or(f32::NAN)
        )
    } else {
        let mut out = format!("{name}: cannot run {used_by}:\n");
        for p in &check.problems {
            out.push_str(&format!("  - {p}\n"));
        }
        out
    }
}
