//! SVG figures: time responses (λ*, each λ̂*, σ) and grouped bars (stopping distances).

use anyhow::{anyhow, Result};
use plotters::coord::CoordTranslate;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use slipstream_schemas::{Estimate, VariantCode};
use std::path::Path;

/// Points drawn per line at most; longer series are thinned evenly.
const MAX_POINTS: usize = 2500;

/// One estimator's λ̂*, the slip it asked the controller to hold, and σ over the ticks of a
/// time response.
#[derive(Debug, Clone)]
pub struct Line<'a> {
    pub name: &'a str,
    /// Time of each value [s].
    pub t_s: Vec<f64>,
    pub optimal_slip: Vec<f64>,
    /// `target_slip` (docs/estimators.md#answer-and-target): drawn where it is not λ̂*.
    pub target_slip: Vec<f64>,
    pub sigma: Vec<f64>,
}

impl<'a> Line<'a> {
    pub fn of_estimates(name: &'a str, estimates: &[Estimate]) -> Self {
        Self {
            name,
            t_s: estimates.iter().map(|e| e.t_ns as f64 * 1e-9).collect(),
            optimal_slip: estimates.iter().map(|e| e.optimal_slip).collect(),
            target_slip: estimates.iter().map(|e| e.target_slip).collect(),
            sigma: estimates.iter().map(|e| e.sigma).collect(),
        }
    }

    /// Whether the slip asked for differs from λ̂* on some tick (`fuse`, `esc`).
    fn asks_apart(&self) -> bool {
        self.target_slip
            .iter()
            .zip(&self.optimal_slip)
            .any(|(t, a)| t.is_finite() && a.is_finite() && t != a)
    }
}

const PALETTE: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    // Not black: black is the truth λ*.
    RGBColor(0, 110, 80),
    RGBColor(0, 0, 128),
];

/// The colour of series `i`, named `name`: a variant's own (by its code), the same in every
/// figure whichever variants a figure shows; any other series by its place.
fn colour(name: &str, i: usize) -> RGBColor {
    match VariantCode::from_name(name) {
        Ok(v) => PALETTE[(v.code() as usize).saturating_sub(1) % PALETTE.len()],
        Err(_) => PALETTE[i % PALETTE.len()],
    }
}

fn finite_points(t: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    let step = t.len().div_ceil(MAX_POINTS).max(1);
    t.iter()
        .zip(y)
        .step_by(step)
        .filter(|(_, y)| y.is_finite())
        .map(|(t, y)| (*t, *y))
        .collect()
}

/// Every finite value of every series.
fn finite_values<'a>(series: &'a [(&str, Vec<f64>)]) -> impl Iterator<Item = f64> + 'a {
    series
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .filter(|v| v.is_finite())
}

fn plot_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> anyhow::Error {
    anyhow!("drawing: {e}")
}

fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(position)
        .draw()
        .map_err(plot_error)
}

/// λ* (at times `t_s`) and each line's λ̂* over time above, σ of the lines that have one below.
pub fn time_response(
    path: &Path,
    title: &str,
    t_s: &[f64],
    truth: &[f64],
    lines: &[Line<'_>],
) -> Result<()> {
    let root = SVGBackend::new(path, (1100, 720)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let (upper, lower) = root.split_vertically(470);
    let t_end = lines
        .iter()
        .filter_map(|l| l.t_s.last())
        .chain(t_s.last())
        .fold(1e-3f64, |a, b| a.max(*b));
    draw_estimates(&upper, title, t_end, (t_s, truth), lines)?;
    draw_sigmas(&lower, t_end, lines)?;
    root.present().map_err(plot_error)?;
    Ok(())
}

type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;

/// The upper panel of [`time_response`]: each line's λ̂* and the truth (dashed, on top).
fn draw_estimates(
    area: &Area<'_>,
    title: &str,
    t_end: f64,
    (t_s, truth): (&[f64], &[f64]),
    lines: &[Line<'_>],
) -> Result<()> {
    let y_max = truth
        .iter()
        .chain(lines.iter().flat_map(|l| l.optimal_slip.iter()))
        .chain(
            lines
                .iter()
                .filter(|l| l.asks_apart())
                .flat_map(|l| l.target_slip.iter()),
        )
        .filter(|v| v.is_finite())
        .fold(0.05f64, |a, b| a.max(*b))
        .min(1.0)
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_end, 0.0..y_max)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("time [s]")
        .y_desc("optimal slip λ*")
        .draw()
        .map_err(plot_error)?;
    for (i, line) in lines.iter().enumerate() {
        let c = colour(line.name, i);
        chart
            .draw_series(LineSeries::new(
                finite_points(&line.t_s, &line.optimal_slip),
                c.stroke_width(2),
            ))
            .map_err(plot_error)?
            .label(format!("λ̂* {}", line.name))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
        if line.asks_apart() {
            // Thin and pale under the answer: where the variant asked the slip to be held.
            let pale = c.mix(0.45).stroke_width(1);
            chart
                .draw_series(LineSeries::new(
                    finite_points(&line.t_s, &line.target_slip),
                    pale,
                ))
                .map_err(plot_error)?
                .label(format!("slip asked for, {}", line.name))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], pale));
        }
    }
    // The truth on top, dashed, so that a variant on it (gt) does not hide it.
    chart
        .draw_series(DashedLineSeries::new(
            finite_points(t_s, truth),
            8,
            5,
            BLACK.stroke_width(2),
        ))
        .map_err(plot_error)?
        .label("λ* (truth)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(2)));
    legend(&mut chart, SeriesLabelPosition::UpperRight)
}

/// The lower panel of [`time_response`]: σ of the lines that report one.
fn draw_sigmas(area: &Area<'_>, t_end: f64, lines: &[Line<'_>]) -> Result<()> {
    let with_sigma: Vec<(usize, &Line<'_>)> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l.sigma.iter().any(|s| s.is_finite() && *s > 0.0))
        .collect();
    let s_max = with_sigma
        .iter()
        .flat_map(|(_, l)| l.sigma.iter())
        .filter(|v| v.is_finite())
        .fold(1e-3f64, |a, b| a.max(*b))
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_end, 0.0..s_max)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("time [s]")
        .y_desc("σ of λ̂*")
        .draw()
        .map_err(plot_error)?;
    for (i, line) in &with_sigma {
        let c = colour(line.name, *i);
        chart
            .draw_series(LineSeries::new(
                finite_points(&line.t_s, &line.sigma),
                c.stroke_width(2),
            ))
            .map_err(plot_error)?
            .label(format!("σ {}", line.name))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    if !with_sigma.is_empty() {
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    Ok(())
}

/// Cumulative distributions, one line per series: the share of values ≤ x (an empirical CDF),
/// for distributions such as a sweep's stop-distance ratios. With `zoom` = Some(z) and values
/// beyond z, a second panel beside the whole range shows the values up to z: a few long tails
/// stretch the axis so far that the lines near 1 all but merge.
pub fn cumulative(
    path: &Path,
    title: &str,
    x_desc: &str,
    series: &[(&str, Vec<f64>)],
    zoom: Option<f64>,
) -> Result<()> {
    let root = SVGBackend::new(path, (1300, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(plot_error)?;
    let lo = finite_values(series).fold(f64::INFINITY, f64::min);
    let hi = finite_values(series).fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (0.99, 1.01)
    };
    match zoom.filter(|&z| z > lo && z < hi) {
        Some(z) => {
            let (whole, near) = root.split_horizontally(560);
            cdf_panel(&whole, "all runs", x_desc, (lo, hi), series, false)?;
            let caption = format!("ratios up to {z}");
            cdf_panel(&near, &caption, x_desc, (lo, z), series, true)?;
        }
        None => cdf_panel(&root, "", x_desc, (lo, hi), series, true)?,
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

/// One panel of [`cumulative`]: the lines over x in `range` (padded by 2 %), with the legend if
/// `legend_here`. A line leaves the panel at its edge where its values go beyond the range.
fn cdf_panel(
    area: &Area<'_>,
    caption: &str,
    x_desc: &str,
    (lo, hi): (f64, f64),
    series: &[(&str, Vec<f64>)],
    legend_here: bool,
) -> Result<()> {
    let pad = 0.02 * (hi - lo);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(lo - pad..hi + pad, 0.0..1.0)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc(x_desc)
        .y_desc("share of runs ≤ x")
        .draw()
        .map_err(plot_error)?;
    for (i, (name, values)) in series.iter().enumerate() {
        let mut sorted: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len().max(1) as f64;
        let step = sorted.len().div_ceil(MAX_POINTS).max(1);
        let points: Vec<(f64, f64)> = sorted
            .iter()
            .enumerate()
            .step_by(step)
            .map(|(k, x)| (*x, (k + 1) as f64 / n))
            .collect();
        // Up to the first point past the panel's edge, where the line leaves it.
        let inside = points.partition_point(|(x, _)| *x <= hi + pad);
        let points = &points[..(inside + 1).min(points.len())];
        let c = colour(name, i);
        chart
            .draw_series(LineSeries::new(points.iter().copied(), c.stroke_width(2)))
            .map_err(plot_error)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    if legend_here {
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    }
    Ok(())
}

/// Grouped bars: for each group (a scenario), one bar per series (a variant); NaN leaves a gap.
pub fn grouped_bars(
    path: &Path,
    title: &str,
    y_desc: &str,
    groups: &[String],
    series: &[(&str, Vec<f64>)],
) -> Result<()> {
    let root = SVGBackend::new(path, (1300, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let y_max = finite_values(series).fold(1e-9f64, f64::max) * 1.12;
    // Bars below zero (a ratio's shortfall) get room too.
    let y_min = finite_values(series).fold(0.0f64, f64::min) * 1.12;
    let n = series.len().max(1);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..groups.len() as f64, y_min..y_max)
        .map_err(plot_error)?;
    // Counts (every value whole) are labelled as counts: 120, not 120.0.
    let counts = finite_values(series).all(|v| v.fract() == 0.0);
    bar_axes(&mut chart, groups, y_desc, counts)?;
    let width = 0.8 / n as f64;
    // A count of 1 or 2 is a sliver of a bar: its number says it.
    let count_font = ("sans-serif", 11).into_font().color(&BLACK);
    let count_font = count_font.pos(Pos::new(HPos::Center, VPos::Bottom));
    for (j, (name, values)) in series.iter().enumerate() {
        let c = colour(name, j);
        // Each finite value's bar: its left edge and height.
        let bars: Vec<(f64, f64)> = values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(i, v)| (i as f64 + 0.1 + j as f64 * width, *v))
            .collect();
        chart
            .draw_series(
                bars.iter().map(|&(x0, v)| {
                    Rectangle::new([(x0, 0.0), (x0 + width * 0.92, v)], c.filled())
                }),
            )
            .map_err(plot_error)?
            .label(*name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], c.filled()));
        if counts {
            chart
                .draw_series(bars.iter().map(|&(x0, v)| {
                    Text::new(
                        format!("{v:.0}"),
                        (x0 + width * 0.46, v),
                        count_font.clone(),
                    )
                }))
                .map_err(plot_error)?;
        }
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present().map_err(plot_error)?;
    Ok(())
}

/// The chart [`grouped_bars`] draws on.
type BarChart<'a> = ChartContext<
    'a,
    SVGBackend<'a>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The axes of [`grouped_bars`]: a group's name under its middle, and for `counts` whole
/// numbers only on the y axis (120, not 120.0, and no 0.5).
fn bar_axes(chart: &mut BarChart<'_>, groups: &[String], y_desc: &str, counts: bool) -> Result<()> {
    let labels = groups.to_vec();
    let x_label = move |x: &f64| {
        let i = x.floor() as usize;
        if (x - i as f64 - 0.5).abs() < 1e-6 {
            labels.get(i).cloned().unwrap_or_default()
        } else {
            String::new()
        }
    };
    let count_label = |y: &f64| {
        if (y - y.round()).abs() < 1e-9 {
            format!("{y:.0}")
        } else {
            String::new()
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.disable_x_mesh()
        .light_line_style(WHITE)
        .x_labels(groups.len() * 2 + 1)
        .x_label_formatter(&x_label)
        .y_desc(y_desc);
    if counts {
        mesh.y_label_formatter(&count_label);
    }
    mesh.draw().map_err(plot_error)
}

/// What one estimator was fed: its (λ̂, μ̂) pairs.
#[derive(Debug, Clone)]
pub struct Pairs<'a> {
    pub name: &'a str,
    pub points: Vec<(f64, f64)>,
}

impl<'a> Pairs<'a> {
    /// The pairs of the estimates a learned estimator's delay line takes (every `every` ticks),
    /// or all of them with `every` = 1.
    pub fn of_estimates(name: &'a str, estimates: &[Estimate], every: u64) -> Self {
        Self {
            name,
            points: estimates
                .iter()
                .filter(|e| e.tick % every.max(1) == 0)
                .filter(|e| e.slip.is_finite() && e.friction.is_finite())
                .map(|e| (e.slip, e.friction))
                .collect(),
        }
    }
}

/// The (λ̂, μ̂) pairs each estimator was fed, one panel per estimator, over the true friction
/// curves (label, points) of the run's surfaces: where on the curve its windows lay.
pub fn windows(
    path: &Path,
    title: &str,
    curves: &[(String, Vec<(f64, f64)>)],
    pairs: &[Pairs<'_>],
) -> Result<()> {
    let columns = pairs.len().clamp(1, 4);
    let rows = pairs.len().div_ceil(columns).max(1);
    let root =
        SVGBackend::new(path, (340 * columns as u32, 40 + 300 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(plot_error)?;
    let mu_max = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.1))
        .fold(0.2f64, f64::max)
        * 1.25;
    for (i, (panel, p)) in root
        .split_evenly((rows, columns))
        .iter()
        .zip(pairs)
        .enumerate()
    {
        let mut chart = ChartBuilder::on(panel)
            .caption(p.name, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d(0.0..0.6f64, -0.1..mu_max)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .x_desc("λ̂")
            .y_desc("μ̂")
            .draw()
            .map_err(plot_error)?;
        let step = p.points.len().div_ceil(MAX_POINTS).max(1);
        let c = colour(p.name, i);
        chart
            .draw_series(
                p.points
                    .iter()
                    .step_by(step)
                    .filter(|(x, y)| (0.0..0.6).contains(x) && (-0.1..mu_max).contains(y))
                    .map(|&xy| Circle::new(xy, 1, c.mix(0.5).filled())),
            )
            .map_err(plot_error)?;
        // Each surface's curve in its own grey, darkest first.
        for (j, (label, curve)) in curves.iter().enumerate() {
            let level = (j * 70).min(180) as u8;
            let grey = RGBColor(level, level, level);
            chart
                .draw_series(LineSeries::new(curve.iter().copied(), grey.stroke_width(2)))
                .map_err(plot_error)?
                .label(label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], grey.stroke_width(2))
                });
        }
        if i == 0 && !curves.is_empty() {
            legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_variant_keeps_its_colour_and_no_two_variants_share_one() {
        assert_eq!(colour("kal", 0), colour("kal", 7));
        let colours: Vec<RGBColor> = VariantCode::ALL
            .iter()
            .enumerate()
            .map(|(i, v)| colour(v.name(), i))
            .collect();
        for (i, a) in colours.iter().enumerate() {
            assert_ne!(*a, BLACK, "{}: black is the truth", VariantCode::ALL[i]);
            for b in &colours[i + 1..] {
                assert_ne!(a, b);
            }
        }
        // Anything else by its place.
        assert_eq!(colour("ratio", 2), PALETTE[2]);
    }

    #[test]
    fn the_slip_asked_for_is_drawn_only_where_it_is_not_the_answer() {
        let estimates = |apart: f64| -> Vec<Estimate> {
            (0..100)
                .map(|k| Estimate {
                    t_ns: k * 1_000_000,
                    optimal_slip: 0.1,
                    target_slip: 0.1 + apart * (k as f64 * 0.1).sin(),
                    sigma: 0.02,
                    valid: 1,
                    ..Estimate::default()
                })
                .collect()
        };
        let (asking, plain) = (estimates(0.02), estimates(0.0));
        let lines = [
            Line::of_estimates("fuse", &asking),
            Line::of_estimates("rls-cd", &plain),
        ];
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 1e-3).collect();
        let svg = svg_of(|p| time_response(p, "test", &t, &vec![0.12; 100], &lines));
        assert!(svg.contains("slip asked for, fuse"), "{svg}");
        assert!(!svg.contains("slip asked for, rls-cd"));
    }

    /// The SVG `draw` writes, read back from a file of this test's own.
    fn svg_of(draw: impl FnOnce(&Path) -> Result<()>) -> String {
        let path = std::env::temp_dir().join(format!(
            "slipstream-plot-{}-{:?}.svg",
            std::process::id(),
            std::thread::current().id()
        ));
        draw(&path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        svg
    }

    /// The text of every `<text>` element of an SVG.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let body = &t[t.find('>')? + 1..];
                Some(body[..body.find("</text>")?].trim().to_owned())
            })
            .collect()
    }

    #[test]
    fn a_long_tail_gets_a_zoomed_panel_and_a_short_one_does_not() {
        let tail = vec![("fuse", vec![0.99, 1.0, 1.01, 1.02, 2.5])];
        let svg = svg_of(|p| cumulative(p, "t", "ratio", &tail, Some(1.1)));
        assert!(svg.contains("ratios up to 1.1") && svg.contains("all runs"));
        let short = vec![("fuse", vec![0.99, 1.0, 1.01, 1.02])];
        let svg = svg_of(|p| cumulative(p, "t", "ratio", &short, Some(1.1)));
        assert!(!svg.contains("ratios up to") && !svg.contains("all runs"));
        // Without a zoom, one panel whatever the tail.
        let svg = svg_of(|p| cumulative(p, "t", "ratio", &tail, None));
        assert!(!svg.contains("ratios up to"));
    }

    #[test]
    fn counts_are_labelled_as_whole_numbers_and_other_values_are_not() {
        let groups = vec!["gt".to_owned(), "fuse".to_owned()];
        let counts = vec![
            ("runs locked", vec![96.0, 85.0]),
            ("over 1 s", vec![0.0, 1.0]),
        ];
        let counted = texts(&svg_of(|p| grouped_bars(p, "t", "runs", &groups, &counts)));
        let has = |t: &str| counted.iter().any(|x| x == t);
        assert!(
            has("96") && has("85") && has("1"),
            "each bar's count: {counted:?}"
        );
        assert!(
            has("20") && !has("20.0"),
            "whole-number axis labels: {counted:?}"
        );
        let ratios = vec![("fuse", vec![1.25, 1.5])];
        let labels = texts(&svg_of(|p| grouped_bars(p, "t", "ratio", &groups, &ratios)));
        assert!(
            !labels.iter().any(|x| x == "1.25"),
            "no bar labels: {labels:?}"
        );
        assert!(
            labels.iter().any(|x| x == "1.0"),
            "decimal axis labels: {labels:?}"
        );
    }
}
