//! The design is in the repository: every `docs/FILE.md#section` that the code, the README or
//! BENCHMARKS.md cites names a file of `docs/` with a heading of that anchor, and nothing cites
//! a document outside the repository.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// GitHub's anchor of a Markdown heading: lowercase, spaces to `-`, punctuation dropped.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

fn anchors(doc: &Path) -> BTreeSet<String> {
    let text = std::fs::read_to_string(doc).unwrap_or_default();
    let mut fenced = false;
    text.lines()
        .filter(|l| {
            if l.starts_with("```") {
                fenced = !fenced;
            }
            !fenced && l.starts_with('#')
        })
        .map(|l| anchor(l.trim_start_matches('#')))
        .collect()
}

/// The project's own text files: sources, manifests, scripts, Markdown.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            if !name.starts_with('.')
                && name != "target"
                && name != "runs"
                && name != "node_modules"
            {
                sources(&path, out);
            }
        } else if ["rs", "toml", "md", "py", "mjs", "sh"]
            .iter()
            .any(|ext| name.ends_with(&format!(".{ext}")))
            || dir.ends_with("scripts")
        {
            out.push(path);
        }
    }
}

/// (file, line, cited file, cited anchor) of every `docs/NAME.md#anchor` in `text`.
fn citations(text: &str) -> Vec<(usize, String, String)> {
    let mut found = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let mut rest = line;
        while let Some(at) = rest.find("docs/") {
            rest = &rest[at + 5..];
            let end = rest
                .find(|c: char| !(c.is_alphanumeric() || "-_.#".contains(c)))
                .unwrap_or(rest.len());
            let cited = rest[..end].trim_end_matches('.');
            if let Some((file, section)) = cited.split_once(".md#") {
                found.push((i + 1, format!("{file}.md"), section.to_owned()));
            }
        }
    }
    found
}

#[test]
fn every_cited_section_exists() {
    let mut files = Vec::new();
    sources(Path::new(ROOT), &mut files);
    assert!(files.len() > 50, "{} files", files.len());
    let mut cited = 0;
    let mut broken = Vec::new();
    for file in files.iter().filter(|f| !f.ends_with("tests/docs.rs")) {
        let text = std::fs::read_to_string(file).unwrap_or_default();
        for (line, doc, section) in citations(&text) {
            cited += 1;
            let path = Path::new(ROOT).join("docs").join(&doc);
            if !anchors(&path).contains(&section) {
                broken.push(format!(
                    "{}:{line}: docs/{doc}#{section}",
                    file.strip_prefix(ROOT).unwrap_or(file).display()
                ));
            }
        }
    }
    assert!(cited >= 20, "only {cited} citations of docs/ found");
    assert!(
        broken.is_empty(),
        "citations of sections that do not exist:\n{}",
        broken.join("\n")
    );
}

#[test]
fn nothing_cites_a_document_outside_the_repository() {
    let mut files = Vec::new();
    sources(Path::new(ROOT), &mut files);
    let outside: Vec<String> = files
        .iter()
        .filter(|f| !f.ends_with("tests/docs.rs"))
        .flat_map(|f| {
            let text = std::fs::read_to_string(f).unwrap_or_default();
            text.lines()
                .enumerate()
                .filter(|(_, l)| l.contains("SPEC §") || l.contains("SPEC.md"))
                .map(|(i, _)| format!("{}:{}", f.strip_prefix(ROOT).unwrap_or(f).display(), i + 1))
                .collect::<Vec<_>>()
        })
        .collect();
    assert!(
        outside.is_empty(),
        "citations of a document not in the repository: {outside:?}"
    );
}

#[test]
fn the_anchor_rule_is_githubs() {
    assert_eq!(anchor(" Ticks and their order"), "ticks-and-their-order");
    assert_eq!(anchor("mlp-s and mlp-cl"), "mlp-s-and-mlp-cl");
    assert_eq!(
        anchor("Codes (Surface codes, roles)"),
        "codes-surface-codes-roles"
    );
    assert!(citations("see docs/timing.md#overruns.").contains(&(
        1,
        "timing.md".into(),
        "overruns".into()
    )));
}
