//! The house rules a reader relies on: no function of the shipped code (tests aside) runs
//! longer than a screen and a half, so each can be read whole, and the command (`src/`) stays
//! argument wiring — parse, call one library function, print — with the work in the crates.

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const MAX_LINES: usize = 80;
/// The command's whole size: what grows past it is work that belongs in a library crate.
const MAX_COMMAND_LINES: usize = 700;

/// The Rust sources of the shipped crates: everything but tests, benches and build output.
fn shipped_sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            let skip = name.starts_with('.')
                || [
                    "target",
                    "runs",
                    "node_modules",
                    "tests",
                    "benches",
                    "python",
                ]
                .contains(&name.as_str());
            if !skip {
                shipped_sources(&path, out);
            }
        } else if name.ends_with(".rs") {
            out.push(path);
        }
    }
}

/// The code of `text` with comments, strings and character literals blanked out (newlines
/// kept), so that only the code's own braces remain.
fn code_only(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    let keep_newline = |c: char| if c == '\n' { '\n' } else { ' ' };
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            i += 2;
            while i < chars.len() && !(chars[i] == '*' && chars.get(i + 1) == Some(&'/')) {
                out.push(keep_newline(chars[i]));
                i += 1;
            }
            i += 2;
        } else if c == 'r' && (next == Some('"') || next == Some('#')) && !ident_before(&chars, i) {
            // A raw string: r"…", r#"…"#, …
            let mut j = i + 1;
            let mut hashes = 0;
            while chars.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if chars.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                match chars.get(j) {
                    None => break,
                    Some('"') if (0..hashes).all(|h| chars.get(j + 1 + h) == Some(&'#')) => {
                        j += 1 + hashes;
                        break;
                    }
                    Some(&ch) => out.push(keep_newline(ch)),
                }
                j += 1;
            }
            i = j;
        } else if c == '"' {
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                if chars[i] == '\\' {
                    i += 1;
                }
                if let Some(&ch) = chars.get(i) {
                    out.push(keep_newline(ch));
                }
                i += 1;
            }
            i += 1;
        } else if c == '\'' {
            // A character literal ('{', '\n', '\u{7b}'); a lifetime has no closing quote.
            let end = if next == Some('\\') {
                (i + 2..chars.len().min(i + 12)).find(|&j| chars[j] == '\'')
            } else {
                (chars.get(i + 2) == Some(&'\'')).then_some(i + 2)
            };
            match end {
                Some(end) => i = end + 1,
                None => {
                    out.push(c);
                    i += 1;
                }
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn ident_before(chars: &[char], i: usize) -> bool {
    i > 0 && (chars[i - 1].is_alphanumeric() || chars[i - 1] == '_')
}

/// (name, first line, lines) of every function with a body in `code`, before its tests.
fn functions(code: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = code.lines().collect();
    let end = lines
        .iter()
        .position(|l| l.starts_with("#[cfg(test)]"))
        .unwrap_or(lines.len());
    let mut found = Vec::new();
    for start in 0..end {
        let words: Vec<&str> = lines[start].split_whitespace().collect();
        let Some(at) = words.iter().position(|w| *w == "fn") else {
            continue;
        };
        let Some(name) = words.get(at + 1).map(|w| {
            w.split(|c: char| !(c.is_alphanumeric() || c == '_'))
                .next()
                .unwrap_or("")
                .to_owned()
        }) else {
            continue;
        };
        // From the `fn` line to the brace that closes its body (none: a declaration).
        let mut depth = 0i32;
        let mut opened = false;
        'body: for (offset, line) in lines[start..end].iter().enumerate() {
            for c in line.chars() {
                match c {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    ';' if !opened => break 'body,
                    _ => {}
                }
                if opened && depth == 0 {
                    found.push((name.clone(), start + 1, offset + 1));
                    break 'body;
                }
            }
        }
    }
    found
}

#[test]
fn no_shipped_function_is_longer_than_80_lines() {
    let mut files = Vec::new();
    shipped_sources(Path::new(ROOT), &mut files);
    files.sort();
    assert!(
        files.len() > 50,
        "the walk found only {} files",
        files.len()
    );
    let mut long = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (name, line, lines) in functions(&code_only(&text)) {
            if lines > MAX_LINES {
                let file = file
                    .strip_prefix(ROOT)
                    .unwrap_or(file)
                    .display()
                    .to_string();
                long.push(format!("{file}:{line} `{name}`: {lines} lines"));
            }
        }
    }
    assert!(
        long.is_empty(),
        "functions over {MAX_LINES} lines (split them):\n{}",
        long.join("\n")
    );
}

#[test]
fn the_command_stays_argument_wiring() {
    let mut files = Vec::new();
    shipped_sources(&Path::new(ROOT).join("src"), &mut files);
    assert!(files.len() >= 2, "the walk found only {files:?}");
    let mut sizes: Vec<(usize, String)> = files
        .iter()
        .map(|f| {
            let lines = std::fs::read_to_string(f).unwrap().lines().count();
            (
                lines,
                f.strip_prefix(ROOT).unwrap_or(f).display().to_string(),
            )
        })
        .collect();
    let total: usize = sizes.iter().map(|(n, _)| n).sum();
    sizes.sort();
    sizes.reverse();
    assert!(
        total <= MAX_COMMAND_LINES,
        "src/ has {total} lines, over {MAX_COMMAND_LINES}: move the work (text, tables, rules) \
         into the crate the command calls; by file: {sizes:?}"
    );
}

#[test]
fn the_counter_sees_a_long_function_and_ignores_braces_in_text() {
    let body: String = (0..90)
        .map(|i| format!("    let _x{i} = \"}}\";\n"))
        .collect();
    let code = format!("fn long() {{\n{body}}}\nfn short() {{ let c = '}}'; }}\n");
    let found = functions(&code_only(&code));
    assert_eq!(
        found,
        vec![("long".to_owned(), 1, 92), ("short".to_owned(), 93, 1)]
    );
    let tested =
        format!("fn a() {{}}\n#[cfg(test)]\nmod tests {{\n    fn b() {{\n{body}    }}\n}}\n");
    assert_eq!(functions(&code_only(&tested)), vec![("a".to_owned(), 1, 1)]);
}
