//! Whether a folder's networks fit the model layout (docs/learning.md#model-files), and
//! exactly what does not: every problem of every file, each naming its tensor and what to do,
//! where loading stops at the first.

use super::model::{parse, read_dropout, tensors, NetworkKind};
use safetensors::{Dtype, SafeTensors};
use slipstream_schemas::VariantCode;
use std::path::{Path, PathBuf};

/// What [`check_dir`] found of one network file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NetworkCheck {
    pub file: PathBuf,
    /// The variants that run on this file.
    pub variants: Vec<&'static str>,
    /// Each thing wrong with it, in words; empty when it is fit to run.
    pub problems: Vec<String>,
    /// The dropout probability of its metadata, where it is readable.
    pub dropout: Option<f32>,
    /// λ̂* the loaded network gives on a window of a dry runway's braking (true λ* 0.17), a
    /// sanity check of the window order; `None` where it did not load.
    pub dry_answer: Option<f32>,
}

impl NetworkCheck {
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }

    /// The check for a person: one line when the file is fit to run, else a line per problem.
    pub fn text(&self) -> String {
        let name = self.file.display();
        let used_by = self.variants.join(", ");
        if self.ok() {
            return format!(
                "{name}: ok for {used_by} (dropout {}; on a dry runway's window λ̂* = {:.3}, the \
                 true peak 0.17)\n",
                self.dropout.unwrap_or(0.0),
                self.dry_answer.unwrap_or(f32::NAN)
            );
        }
        let mut out = format!("{name}: cannot run {used_by}:\n");
        for p in &self.problems {
            out.push_str(&format!("  - {p}\n"));
        }
        out
    }
}

/// The kinds of network the learned ones of `variants` run on, each once, in their order.
pub fn kinds_of(variants: &[VariantCode]) -> Vec<NetworkKind> {
    let mut kinds: Vec<NetworkKind> = Vec::new();
    for kind in variants.iter().filter_map(|v| NetworkKind::of(*v)) {
        if !kinds.contains(&kind) {
            kinds.push(kind);
        }
    }
    kinds
}

/// The kinds of network `variants` run on ([`kinds_of`]); every kind when `variants` is
/// empty. A variant that runs on no network is an error that names it.
pub fn kinds_for(variants: &[VariantCode]) -> Result<Vec<NetworkKind>, String> {
    if let Some(v) = variants.iter().find(|v| NetworkKind::of(**v).is_none()) {
        let learned: Vec<&str> = VariantCode::ALL
            .iter()
            .filter(|v| NetworkKind::of(**v).is_some())
            .map(|v| v.name())
            .collect();
        return Err(format!(
            "`{v}` runs on no network; these variants do: {}",
            learned.join(", ")
        ));
    }
    Ok(if variants.is_empty() {
        NetworkKind::ALL.to_vec()
    } else {
        kinds_of(variants)
    })
}

/// Why the folder `dir` cannot serve, when some of its `checks` failed; `None` when all pass.
/// Where the folder holds only some of the networks and `named` is false (every kind was
/// checked), it says how to check just those it has — the common case of one retrained.
pub fn failure(dir: &Path, checks: &[NetworkCheck], named: bool) -> Option<String> {
    let failed = checks.iter().filter(|c| !c.ok()).count();
    if failed == 0 {
        return None;
    }
    let present: Vec<&NetworkCheck> = checks.iter().filter(|c| c.file.exists()).collect();
    let hint = if !named && !present.is_empty() && present.len() < checks.len() {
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
    Some(format!(
        "{failed} of {} network files in {} cannot run{hint}",
        checks.len(),
        dir.display()
    ))
}

/// The variants that run on a network of `kind`.
pub fn variants_of(kind: NetworkKind) -> Vec<&'static str> {
    VariantCode::ALL
        .iter()
        .filter(|v| NetworkKind::of(**v) == Some(kind))
        .map(|v| v.name())
        .collect()
}

/// Checks the files of `kinds` in `dir`.
pub fn check_dir(dir: &Path, kinds: &[NetworkKind]) -> Vec<NetworkCheck> {
    kinds
        .iter()
        .map(|&kind| {
            let file = dir.join(kind.file_name());
            let mut check = NetworkCheck {
                variants: variants_of(kind),
                file: file.clone(),
                problems: Vec::new(),
                dropout: None,
                dry_answer: None,
            };
            match std::fs::read(&file) {
                Ok(bytes) => check_bytes(kind, &bytes, &mut check),
                Err(e) => check.problems.push(format!(
                    "cannot read {} ({e}), needed by {}. Train one with `slipstream train`, \
                     or convert a PyTorch network with `slipstream-convert-checkpoint` (README, \
                     \"Bring your own network\")",
                    file.display(),
                    check.variants.join(", ")
                )),
            }
            check
        })
        .collect()
}

fn check_bytes(kind: NetworkKind, bytes: &[u8], check: &mut NetworkCheck) {
    let file = match SafeTensors::deserialize(bytes) {
        Ok(t) => t,
        Err(e) => {
            check.problems.push(format!(
                "not a safetensors file ({e}); save it with `safetensors.torch.save_file` \
                 (or `safetensors.numpy.save_file`)"
            ));
            return;
        }
    };
    let missing = check_tensors(&file, kind.hidden(), &mut check.problems);
    let problems = &mut check.problems;
    let known: Vec<&str> = tensors(kind.hidden()).iter().map(|(n, _)| *n).collect();
    let mut extra: Vec<String> = file
        .names()
        .into_iter()
        .filter(|n| !known.contains(n))
        .map(str::to_owned)
        .collect();
    extra.sort();
    if !extra.is_empty() {
        let hint = if missing {
            "; name the three Linear layers fc1, fc2, fc3 (`slipstream-convert-checkpoint` \
             renames them)"
        } else {
            ""
        };
        problems.push(format!(
            "tensors the layout does not have: {} (it has only fc1, fc2, fc3 weight and bias){hint}",
            extra.join(", ")
        ));
    }
    check_dropout(kind, bytes, check);
    if check.problems.is_empty() {
        probe(bytes, kind.hidden(), check);
    }
}

/// Loads the network and runs it on [`dry_window`]; an answer outside (0, 1) is a problem.
fn probe(bytes: &[u8], hidden: usize, check: &mut NetworkCheck) {
    match parse(&check.file.display().to_string(), bytes, hidden) {
        Ok(mut net) => {
            let answer = net.forward(&dry_window());
            check.dry_answer = Some(answer);
            if !(answer.is_finite() && answer > 0.0 && answer < 1.0) {
                check.problems.push(format!(
                    "on a dry runway's window the network answers λ̂* = {answer}, outside \
                     (0, 1): is its input the window of docs/learning.md#window-layout \
                     (50 pairs, λ and μ interleaved, newest first)?"
                ));
            }
        }
        Err(e) => check.problems.push(e.to_string()),
    }
}

/// The layout's tensors (of a network `hidden` units wide) in `file`: each one's name, dtype,
/// shape and values; whether one was missing.
fn check_tensors(file: &SafeTensors<'_>, hidden: usize, problems: &mut Vec<String>) -> bool {
    let present: Vec<String> = {
        let mut names: Vec<(String, Vec<usize>)> = file
            .tensors()
            .into_iter()
            .map(|(name, view)| (name, view.shape().to_vec()))
            .collect();
        names.sort();
        names.iter().map(|(n, s)| format!("{n} {s:?}")).collect()
    };
    let mut missing = false;
    for (name, [rows, cols]) in tensors(hidden) {
        let expected = if cols == 1 {
            vec![rows]
        } else {
            vec![rows, cols]
        };
        let Ok(view) = file.tensor(name) else {
            problems.push(format!(
                "no tensor `{name}` (F32 {expected:?}); the file has: {}",
                present.join(", ")
            ));
            missing = true;
            continue;
        };
        if view.dtype() != Dtype::F32 {
            problems.push(format!(
                "tensor `{name}` is {:?}, expected F32 (in PyTorch, `model.float()` before saving)",
                view.dtype()
            ));
            continue;
        }
        if view.shape() != expected.as_slice() {
            problems.push(format!(
                "tensor `{name}` has shape {:?}, expected {expected:?} (a Linear layer's weight is out × in)",
                view.shape()
            ));
            continue;
        }
        let values = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
        let (mut bad, mut subnormal) = (0usize, 0usize);
        for v in values {
            bad += usize::from(!v.is_finite());
            subnormal += usize::from(v.is_subnormal());
        }
        if bad > 0 {
            problems.push(format!(
                "tensor `{name}` holds {bad} values that are NaN or infinite"
            ));
        }
        if subnormal > 0 {
            problems.push(format!(
                "tensor `{name}` holds {subnormal} subnormal values (|w| < 1.2e-38): they change \
                 no output but cost a microcode assist per multiply on many Intel CPUs; set them \
                 to zero before saving (`w[w.abs() < 1.1754944e-38] = 0`)"
            ));
        }
    }
    missing
}

fn check_dropout(kind: NetworkKind, bytes: &[u8], check: &mut NetworkCheck) {
    let p = match read_dropout(&check.file.display().to_string(), bytes) {
        Ok(p) => p,
        Err(e) => {
            check.problems.push(e.to_string());
            return;
        }
    };
    check.dropout = Some(p);
    if kind == NetworkKind::Dropout && p == 0.0 {
        check.problems.push(
            "mlp-d and kal draw MC-dropout passes, so they need a network trained with dropout: \
             give its probability in the metadata (`save_file(…, metadata={\"dropout\": \"0.075\"})`)"
                .to_owned(),
        );
    }
}

/// The window of a braking transient on dry asphalt (Burckhardt 1.2801, 23.99, 0.52; its peak
/// at λ* ≈ 0.17): 50 pairs with the slip rising to 0.2, newest first.
pub fn dry_window() -> Vec<f32> {
    let (c1, c2, c3) = (1.2801, 23.99, 0.52);
    (0..50)
        .flat_map(|i| {
            let slip = 0.2 * (50 - i) as f64 / 50.0;
            let friction = c1 * (1.0 - (-c2 * slip).exp()) - c3 * slip;
            [slip as f32, friction as f32]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::tensor::TensorView;
    use std::collections::HashMap;

    /// The shipped network's tensors as (name, dtype, shape, bytes), to be spoiled one way.
    /// (name, dtype, shape, bytes).
    type Tensor = (String, Dtype, Vec<usize>, Vec<u8>);

    fn shipped(kind: NetworkKind) -> (Vec<Tensor>, String) {
        let t = SafeTensors::deserialize(kind.shipped()).unwrap();
        let mut out: Vec<_> = t
            .tensors()
            .into_iter()
            .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
            .collect();
        out.sort_by(|a, b| a.0.cmp(&b.0));
        let (_, meta) = SafeTensors::read_metadata(kind.shipped()).unwrap();
        let dropout = meta.metadata().as_ref().unwrap()["dropout"].clone();
        (out, dropout)
    }

    fn write(
        dir: &Path,
        kind: NetworkKind,
        tensors: &[(String, Dtype, Vec<usize>, Vec<u8>)],
        dropout: &str,
    ) {
        let views: Vec<(String, TensorView<'_>)> = tensors
            .iter()
            .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
            .collect();
        let meta = HashMap::from([("dropout".to_owned(), dropout.to_owned())]);
        let bytes = safetensors::serialize(views, Some(meta)).unwrap();
        std::fs::write(dir.join(kind.file_name()), bytes).unwrap();
    }

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("slipstream-check-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn problems_after(
        name: &str,
        spoil: impl Fn(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>),
    ) -> Vec<String> {
        let dir = scratch(name);
        let (mut tensors, dropout) = shipped(NetworkKind::Standard);
        spoil(&mut tensors);
        write(&dir, NetworkKind::Standard, &tensors, &dropout);
        let checks = check_dir(&dir, &[NetworkKind::Standard]);
        std::fs::remove_dir_all(&dir).unwrap();
        checks[0].problems.clone()
    }

    #[test]
    fn the_shipped_networks_pass_and_answer_near_the_dry_peak() {
        let dir = scratch("shipped");
        for &kind in NetworkKind::ALL {
            let (tensors, dropout) = shipped(kind);
            write(&dir, kind, &tensors, &dropout);
        }
        for check in check_dir(&dir, NetworkKind::ALL) {
            assert!(check.ok(), "{check:?}");
            let answer = check.dry_answer.unwrap();
            assert!((0.08..0.3).contains(&answer), "{check:?}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_network_of_the_other_width_is_refused_with_the_shape_it_should_have() {
        let dir = scratch("width");
        // The paper's 250-wide mlp-s written where mlp-r's 32-wide network belongs, and back.
        let (wide, dropout) = shipped(NetworkKind::Standard);
        write(&dir, NetworkKind::Reduced, &wide, &dropout);
        let (narrow, dropout) = shipped(NetworkKind::Reduced);
        write(&dir, NetworkKind::ClosedLoop, &narrow, &dropout);
        let checks = check_dir(&dir, &[NetworkKind::Reduced, NetworkKind::ClosedLoop]);
        std::fs::remove_dir_all(&dir).unwrap();
        let (reduced, closed_loop) = (&checks[0].problems, &checks[1].problems);
        assert!(
            reduced
                .iter()
                .any(|p| p.contains("`fc1.weight` has shape [250, 100], expected [32, 100]")),
            "{reduced:?}"
        );
        assert!(
            closed_loop
                .iter()
                .any(|p| p.contains("`fc2.weight` has shape [32, 32], expected [250, 250]")),
            "{closed_loop:?}"
        );
        assert_eq!(checks[0].variants, ["mlp-r"]);
    }

    #[test]
    fn each_problem_is_named() {
        let p = problems_after("shape", |t| {
            // fc2.weight cut to 250 × 100.
            let w = t.iter_mut().find(|x| x.0 == "fc2.weight").unwrap();
            w.2 = vec![250, 100];
            w.3.truncate(250 * 100 * 4);
        });
        assert!(
            p.iter()
                .any(|p| p.contains("`fc2.weight` has shape [250, 100], expected [250, 250]")),
            "{p:?}"
        );

        let p = problems_after("name", |t| {
            for x in t.iter_mut() {
                x.0 = x.0.replace("fc", "l");
            }
        });
        assert!(p.iter().any(|p| p.contains("no tensor `fc1.weight`") && p.contains("l1.weight [250, 100]")), "{p:?}");
        assert!(
            p.iter()
                .any(|p| p.contains("name the three Linear layers fc1, fc2, fc3")),
            "{p:?}"
        );

        let p = problems_after("dtype", |t| {
            let b = t.iter_mut().find(|x| x.0 == "fc3.bias").unwrap();
            let v = f32::from_le_bytes(b.3[..4].try_into().unwrap()) as f64;
            b.1 = Dtype::F64;
            b.3 = v.to_le_bytes().to_vec();
        });
        assert!(
            p.iter()
                .any(|p| p.contains("`fc3.bias` is F64, expected F32")),
            "{p:?}"
        );

        let p = problems_after("subnormal", |t| {
            let w = t.iter_mut().find(|x| x.0 == "fc1.weight").unwrap();
            w.3[..4].copy_from_slice(&f32::from_bits(5).to_le_bytes());
        });
        assert!(
            p.iter()
                .any(|p| p.contains("`fc1.weight` holds 1 subnormal values")),
            "{p:?}"
        );

        let p = problems_after("nan", |t| {
            let w = t.iter_mut().find(|x| x.0 == "fc2.bias").unwrap();
            w.3[..4].copy_from_slice(&f32::NAN.to_le_bytes());
        });
        assert!(
            p.iter()
                .any(|p| p.contains("`fc2.bias` holds 1 values that are NaN")),
            "{p:?}"
        );

        let dir = scratch("missing");
        let checks = check_dir(&dir, &[NetworkKind::Dropout]);
        assert!(
            checks[0].problems[0].contains("mlp-d.safetensors")
                && checks[0].problems[0].contains("mlp-d, kal"),
            "{checks:?}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn mc_dropout_variants_need_a_dropout_probability() {
        let dir = scratch("dropout");
        let (tensors, _) = shipped(NetworkKind::Dropout);
        write(&dir, NetworkKind::Dropout, &tensors, "0");
        let checks = check_dir(&dir, &[NetworkKind::Dropout]);
        assert!(
            checks[0]
                .problems
                .iter()
                .any(|p| p.contains("need a network trained with dropout")),
            "{checks:?}"
        );
        write(&dir, NetworkKind::Dropout, &tensors, "1.5");
        let checks = check_dir(&dir, &[NetworkKind::Dropout]);
        assert!(
            checks[0]
                .problems
                .iter()
                .any(|p| p.contains("\"1.5\" is not a probability")),
            "{checks:?}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_kinds_checked_follow_the_variants_named() {
        assert_eq!(kinds_for(&[]).unwrap(), NetworkKind::ALL.to_vec());
        // kal runs on mlp-d's network: named with it, that network is checked once.
        let kinds = kinds_for(&[VariantCode::MlpD, VariantCode::Kal, VariantCode::MlpS]).unwrap();
        assert_eq!(kinds, vec![NetworkKind::Dropout, NetworkKind::Standard]);
        let e = kinds_for(&[VariantCode::Rls]).unwrap_err();
        assert!(
            e.contains("`rls` runs on no network") && e.contains("mlp-cl"),
            "{e}"
        );
    }

    #[test]
    fn a_folder_with_some_networks_is_told_how_to_check_just_those() {
        let dir = scratch("some");
        let (tensors, dropout) = shipped(NetworkKind::Standard);
        write(&dir, NetworkKind::Standard, &tensors, &dropout);
        let checks = check_dir(&dir, NetworkKind::ALL);
        let why = failure(&dir, &checks, false).unwrap();
        assert!(
            why.starts_with(&format!(
                "{} of {} network files",
                checks.len() - 1,
                checks.len()
            )),
            "{why}"
        );
        assert!(why.ends_with("--estimators mlp-s"), "{why}");
        // Named variants get no hint, and a folder that passes no failure.
        assert!(!failure(&dir, &checks, true)
            .unwrap()
            .contains("--estimators"));
        let only = check_dir(&dir, &[NetworkKind::Standard]);
        assert_eq!(failure(&dir, &only, true), None);
        assert!(
            only[0].text().contains(": ok for mlp-s (dropout"),
            "{}",
            only[0].text()
        );
        assert!(
            checks[1].text().contains("cannot run"),
            "{}",
            checks[1].text()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
