//! What the studies show a person, in one place: the SVG figures of eval, sweep and replay
//! ([`plot`]), the Markdown tables of their reports ([`Table`]) and the progress bars of long
//! work ([`progress_bar`]).

pub mod plot;

use indicatif::{ProgressBar, ProgressStyle};
use slipstream_replay::{Figures, Recording, Series};
use std::path::Path;

/// How a column of a [`Table`] is aligned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Align {
    Left,
    Right,
}

/// A Markdown (GitHub) table, written row by row.
#[derive(Debug, Clone)]
pub struct Table {
    header: Vec<String>,
    align: Vec<Align>,
    rows: Vec<Vec<String>>,
}

impl Table {
    /// A table with these column headings.
    pub fn new<S: Into<String>>(columns: impl IntoIterator<Item = (S, Align)>) -> Self {
        let (header, align) = columns.into_iter().map(|(h, a)| (h.into(), a)).unzip();
        Self {
            header,
            align,
            rows: Vec::new(),
        }
    }

    /// Left-aligned columns.
    pub fn left<S: Into<String>>(columns: impl IntoIterator<Item = S>) -> Self {
        Self::new(columns.into_iter().map(|c| (c, Align::Left)))
    }

    /// One row; a row with fewer cells than columns is padded with empty cells.
    pub fn row<S: Into<String>>(&mut self, cells: impl IntoIterator<Item = S>) -> &mut Self {
        let mut row: Vec<String> = cells.into_iter().map(Into::into).collect();
        debug_assert!(row.len() <= self.header.len(), "more cells than columns");
        row.resize(self.header.len(), String::new());
        self.rows.push(row);
        self
    }

    /// The table as Markdown, one line per row, ending in a newline.
    pub fn render(&self) -> String {
        let line = |cells: &[String]| format!("| {} |\n", cells.join(" | "));
        let mut md = line(&self.header);
        md.push('|');
        for a in &self.align {
            md.push_str(match a {
                Align::Left => "---|",
                Align::Right => "---:|",
            });
        }
        md.push('\n');
        for row in &self.rows {
            md.push_str(&line(row));
        }
        md
    }
}

/// The project's progress bar: `[elapsed] [=====>    ] ` then `what` (an indicatif template
/// tail such as `"{pos}/{len} runs ({eta} left)"`). Hidden without a terminal, where callers
/// print a line now and then instead.
pub fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let style = ProgressStyle::with_template(&format!("{{elapsed_precise}} [{{bar:32}}] {what}"))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    ProgressBar::new(len).with_style(style)
}

/// Replay's figures: λ* and each variant's λ̂* over time.
pub struct ReplayFigures;

impl Figures for ReplayFigures {
    fn time_response(
        &self,
        out: &Path,
        title: &str,
        recording: &Recording,
        series: &[Series],
    ) -> anyhow::Result<()> {
        let lines: Vec<plot::Line<'_>> = series
            .iter()
            .map(|s| plot::Line::of_estimates(s.variant.name(), &s.estimates))
            .collect();
        plot::time_response(
            out,
            title,
            &recording.times_s(),
            &recording.optimal_slip,
            &lines,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_renders_as_github_markdown() {
        let mut t = Table::new([("name", Align::Left), ("value", Align::Right)]);
        t.row(["a", "1.0"]).row(["b"]);
        assert_eq!(
            t.render(),
            "| name | value |\n|---|---:|\n| a | 1.0 |\n| b |  |\n"
        );
    }
}
