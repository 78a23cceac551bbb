//! The sweep spec: TOML, refused with the file, line and field of what is wrong.

use serde::Deserialize;
use slipstream_scenarios::{ScenarioError, Source};
use slipstream_schemas::{SurfaceCode, VariantCode};
use toml::Spanned;

/// Why a spec was refused.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("cannot read sweep spec {path}: {reason}")]
    Read { path: String, reason: String },
    #[error(transparent)]
    Invalid(#[from] ScenarioError),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    name: Spanned<String>,
    #[serde(default)]
    description: String,
    estimators: Spanned<Vec<Spanned<String>>>,
    runs: Spanned<u64>,
    #[serde(default = "one")]
    seed: u64,
    suite: Option<Spanned<RawSuite>>,
    draw: Option<Spanned<RawDraw>>,
}

fn one() -> u64 {
    1
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSuite {
    /// Scenarios of the suite (all by default).
    scenarios: Option<Vec<Spanned<String>>>,
    /// Multiples of each scenario's sensor noise to run it at (`[1]` by default).
    noise_scales: Option<Spanned<Vec<f64>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDraw {
    segments: Spanned<[u32; 2]>,
    #[serde(default = "both_bases")]
    boundaries: Vec<Spanned<String>>,
    segment_s: Spanned<[f64; 2]>,
    segment_m: Spanned<[f64; 2]>,
    #[serde(default)]
    weights: RawWeights,
    named: Option<Vec<Spanned<String>>>,
    burckhardt: Spanned<RawBurckhardt>,
    pacejka: Spanned<RawPacejka>,
    initial_speed_mps: Spanned<[f64; 2]>,
    #[serde(default = "unit_range")]
    noise_scale: Spanned<[f64; 2]>,
    #[serde(default = "reference")]
    vehicles: Vec<Spanned<String>>,
    #[serde(default = "stop_speed")]
    stop_speed_mps: f64,
    #[serde(default = "time_limit")]
    time_limit_s: f64,
    min_locked_share: Option<Spanned<f64>>,
}

fn both_bases() -> Vec<Spanned<String>> {
    ["time", "position"]
        .map(|b| Spanned::new(0..0, b.to_owned()))
        .into()
}
fn unit_range() -> Spanned<[f64; 2]> {
    Spanned::new(0..0, [1.0, 1.0])
}
fn reference() -> Vec<Spanned<String>> {
    vec![Spanned::new(0..0, "reference".to_owned())]
}
fn stop_speed() -> f64 {
    15.0
}
fn time_limit() -> f64 {
    120.0
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWeights {
    named: f64,
    burckhardt: f64,
    pacejka: f64,
}

impl Default for RawWeights {
    fn default() -> Self {
        Self {
            named: 1.0,
            burckhardt: 1.0,
            pacejka: 1.0,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBurckhardt {
    c1: [f64; 2],
    c2: [f64; 2],
    c3: [f64; 2],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPacejka {
    b: [f64; 2],
    c: [f64; 2],
    d: [f64; 2],
    e: [f64; 2],
}

/// How each run's scenario is drawn.
#[derive(Debug, Clone, PartialEq)]
pub enum Draw {
    /// The suite's scenarios in turn at each noise scale in turn, each with a new sensor-noise
    /// seed: run `i` is scenario `i mod n` at scale `(i / n) mod m` with seed `seed + i / (n m)`
    /// (docs/sweeps.md#suite-draws).
    Suite {
        scenarios: Vec<String>,
        noise_scales: Vec<f64>,
    },
    /// Random runways.
    Random(Box<RandomDraw>),
}

/// The distributions of a random draw; every range is `[low, high]`, drawn uniformly.
#[derive(Debug, Clone, PartialEq)]
pub struct RandomDraw {
    /// Number of segments, inclusive, within 1–4.
    pub segments: [u32; 2],
    /// Whether segment boundaries may be by time and by position (drawn per run).
    pub by_time: bool,
    pub by_position: bool,
    /// Length of a bounded segment [s] or [m].
    pub segment_s: [f64; 2],
    pub segment_m: [f64; 2],
    /// Relative weights of a named surface, a random Burckhardt curve, a random Pacejka curve.
    pub weights: [f64; 3],
    pub named: Vec<SurfaceCode>,
    pub burckhardt: [[f64; 2]; 3],
    pub pacejka: [[f64; 2]; 4],
    pub initial_speed_mps: [f64; 2],
    /// Multiplies the default sensor noise.
    pub noise_scale: [f64; 2],
    pub vehicles: Vec<String>,
    pub stop_speed_mps: f64,
    pub time_limit_s: f64,
    /// A drawn curve must keep at least this share of its peak friction at a locked wheel
    /// (`Friction::locked_share`); `None` draws any curve with a usable peak.
    pub min_locked_share: Option<f64>,
}

/// A parsed sweep spec.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    pub name: String,
    pub description: String,
    /// The estimators compared; `gt` also runs on every scenario (the ratios' reference).
    pub estimators: Vec<VariantCode>,
    pub runs: u64,
    pub seed: u64,
    pub draw: Draw,
}

impl Spec {
    /// Reads and parses a spec file.
    pub fn load(path: &std::path::Path) -> Result<Self, SpecError> {
        let text = std::fs::read_to_string(path).map_err(|e| SpecError::Read {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::parse(&path.display().to_string(), &text)
    }

    /// Parses a spec; `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<Self, SpecError> {
        let src = Source { file, text };
        let raw: RawSpec = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let named = raw
            .estimators
            .get_ref()
            .iter()
            .map(|name| {
                VariantCode::from_name(name.get_ref()).map_err(|e| src.at(name, e.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let estimators = VariantCode::each_once(&named);
        if estimators.is_empty() {
            return Err(src
                .at(&raw.estimators, "name at least one estimator")
                .into());
        }
        if *raw.runs.get_ref() == 0 {
            return Err(src.at(&raw.runs, "a sweep needs at least one run").into());
        }
        let draw = match (raw.suite, raw.draw) {
            (Some(suite), None) => suite_draw(&src, suite.get_ref())?,
            (None, Some(draw)) => Draw::Random(Box::new(random_draw(&src, draw.get_ref())?)),
            _ => {
                return Err(src
                    .error(
                        0..0,
                        Some("draw"),
                        "give exactly one of `[suite]` or `[draw]`",
                    )
                    .into())
            }
        };
        Ok(Self {
            name: raw.name.into_inner(),
            description: raw.description,
            estimators,
            runs: *raw.runs.get_ref(),
            seed: raw.seed,
            draw,
        })
    }
}

fn suite_draw(src: &Source<'_>, raw: &RawSuite) -> Result<Draw, ScenarioError> {
    let scenarios = match &raw.scenarios {
        None => slipstream_scenarios::SUITE
            .iter()
            .map(|s| s.to_string())
            .collect(),
        Some(names) => {
            let mut out = Vec::new();
            for name in names {
                if !slipstream_scenarios::SUITE.contains(&name.get_ref().as_str()) {
                    let valid = slipstream_scenarios::SUITE.join(", ");
                    return Err(src.at(
                        name,
                        format!(
                            "`{}` is not a suite scenario; valid: {valid}",
                            name.get_ref()
                        ),
                    ));
                }
                out.push(name.get_ref().clone());
            }
            out
        }
    };
    if scenarios.is_empty() {
        return Err(src.error(0..0, Some("suite.scenarios"), "name at least one scenario"));
    }
    let noise_scales = match &raw.noise_scales {
        None => vec![1.0],
        Some(scales) => {
            let valid = |x: &f64| x.is_finite() && (0.0..=100.0).contains(x);
            if scales.get_ref().is_empty() || !scales.get_ref().iter().all(valid) {
                return Err(src.at(
                    scales,
                    "noise_scales must list at least one multiple of the scenario's noise, each in [0, 100]",
                ));
            }
            scales.get_ref().clone()
        }
    };
    Ok(Draw::Suite {
        scenarios,
        noise_scales,
    })
}

/// A `[low, high]` range with `low ≤ high`, both finite and within `bounds`.
fn range(
    src: &Source<'_>,
    value: &Spanned<[f64; 2]>,
    what: &str,
    bounds: (f64, f64),
) -> Result<[f64; 2], ScenarioError> {
    let [lo, hi] = *value.get_ref();
    if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo >= bounds.0 && hi <= bounds.1) {
        return Err(src.at(
            value,
            format!(
                "{what} must be [low, high] with {} ≤ low ≤ high ≤ {}, got [{lo}, {hi}]",
                bounds.0, bounds.1
            ),
        ));
    }
    Ok([lo, hi])
}

/// Bounds of a range that only has to be positive (and not absurdly large).
const POSITIVE: (f64, f64) = (1e-6, 1e6);

/// Checks a `[draw]` table. The checks keep one order (counts, boundaries, weights, surfaces,
/// vehicles, then the ranges field by field): in a spec with several mistakes, the one reported
/// stays the same.
fn random_draw(src: &Source<'_>, raw: &RawDraw) -> Result<RandomDraw, ScenarioError> {
    let segments = segment_counts(src, &raw.segments)?;
    let (by_time, by_position) = boundaries(src, &raw.boundaries)?;
    let weights = surface_weights(src, &raw.weights)?;
    let named = named_surfaces(src, raw.named.as_deref())?;
    check_vehicles(src, &raw.vehicles)?;
    Ok(RandomDraw {
        segments,
        by_time,
        by_position,
        segment_s: range(src, &raw.segment_s, "segment_s", POSITIVE)?,
        segment_m: range(src, &raw.segment_m, "segment_m", POSITIVE)?,
        weights,
        named,
        burckhardt: burckhardt_ranges(src, &raw.burckhardt)?,
        pacejka: pacejka_ranges(src, &raw.pacejka)?,
        initial_speed_mps: range(
            src,
            &raw.initial_speed_mps,
            "initial_speed_mps",
            (1.0, 200.0),
        )?,
        noise_scale: range(src, &raw.noise_scale, "noise_scale", (0.0, 100.0))?,
        vehicles: raw.vehicles.iter().map(|v| v.get_ref().clone()).collect(),
        stop_speed_mps: raw.stop_speed_mps,
        time_limit_s: raw.time_limit_s,
        min_locked_share: locked_share(src, raw.min_locked_share.as_ref())?,
    })
}

/// The least share of its peak a drawn curve keeps at a locked wheel: below 1.
fn locked_share(
    src: &Source<'_>,
    raw: Option<&Spanned<f64>>,
) -> Result<Option<f64>, ScenarioError> {
    let Some(raw) = raw else { return Ok(None) };
    let share = *raw.get_ref();
    if !(share.is_finite() && share < 1.0) {
        return Err(src.at(
            raw,
            format!("min_locked_share must be a share of the peak friction below 1 (0.3: a locked wheel keeps 30 % of the peak), got {share}"),
        ));
    }
    Ok(Some(share))
}

/// The `[low, high]` number of segments, within 1–4.
fn segment_counts(src: &Source<'_>, raw: &Spanned<[u32; 2]>) -> Result<[u32; 2], ScenarioError> {
    let [lo, hi] = *raw.get_ref();
    if !(1 <= lo && lo <= hi && hi <= 4) {
        return Err(src.at(
            raw,
            format!("segments must be [low, high] within 1–4, got [{lo}, {hi}]"),
        ));
    }
    Ok([lo, hi])
}

/// Whether boundaries may be by time and by position; at least one of them.
fn boundaries(src: &Source<'_>, raw: &[Spanned<String>]) -> Result<(bool, bool), ScenarioError> {
    let (mut by_time, mut by_position) = (false, false);
    for b in raw {
        match b.get_ref().as_str() {
            "time" => by_time = true,
            "position" => by_position = true,
            other => {
                return Err(src.at(
                    b,
                    format!("unknown boundary `{other}`; valid: time, position"),
                ))
            }
        }
    }
    if !(by_time || by_position) {
        return Err(src.error(0..0, Some("draw.boundaries"), "name time, position or both"));
    }
    Ok((by_time, by_position))
}

/// The weights of a named surface, a Burckhardt curve and a Pacejka curve: ≥ 0, not all 0.
fn surface_weights(src: &Source<'_>, w: &RawWeights) -> Result<[f64; 3], ScenarioError> {
    let weights = [w.named, w.burckhardt, w.pacejka];
    if weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) || weights.iter().sum::<f64>() <= 0.0 {
        return Err(src.error(
            0..0,
            Some("draw.weights"),
            format!("weights must be ≥ 0 and not all 0, got {weights:?}"),
        ));
    }
    Ok(weights)
}

/// The named surfaces a segment may take (all but `custom` by default).
fn named_surfaces(
    src: &Source<'_>,
    raw: Option<&[Spanned<String>]>,
) -> Result<Vec<SurfaceCode>, ScenarioError> {
    match raw {
        None => Ok(SurfaceCode::ALL
            .iter()
            .copied()
            .filter(|c| *c != SurfaceCode::Custom)
            .collect()),
        Some(names) => names
            .iter()
            .map(|n| {
                SurfaceCode::from_name(n.get_ref())
                    .ok()
                    .filter(|c| *c != SurfaceCode::Custom)
                    .ok_or_else(|| src.at(n, format!("unknown surface `{}`", n.get_ref())))
            })
            .collect(),
    }
}

/// Refuses a vehicle the simulator does not know.
fn check_vehicles(src: &Source<'_>, vehicles: &[Spanned<String>]) -> Result<(), ScenarioError> {
    for vehicle in vehicles {
        if !["reference", "paper-text"].contains(&vehicle.get_ref().as_str()) {
            return Err(src.at(
                vehicle,
                format!(
                    "unknown vehicle `{}`; valid: reference, paper-text",
                    vehicle.get_ref()
                ),
            ));
        }
    }
    Ok(())
}

/// The ranges of c1, c2, c3; an error points at the whole `burckhardt` table (its fields
/// carry no spans of their own).
fn burckhardt_ranges(
    src: &Source<'_>,
    raw: &Spanned<RawBurckhardt>,
) -> Result<[[f64; 2]; 3], ScenarioError> {
    let b = raw.get_ref();
    let spanned = |v: [f64; 2]| Spanned::new(raw.span(), v);
    Ok([
        range(src, &spanned(b.c1), "burckhardt.c1", (0.0, 10.0))?,
        range(src, &spanned(b.c2), "burckhardt.c2", POSITIVE)?,
        range(src, &spanned(b.c3), "burckhardt.c3", (0.0, 10.0))?,
    ])
}

/// The ranges of B, C, D, E; an error points at the whole `pacejka` table.
fn pacejka_ranges(
    src: &Source<'_>,
    raw: &Spanned<RawPacejka>,
) -> Result<[[f64; 2]; 4], ScenarioError> {
    let p = raw.get_ref();
    let spanned = |v: [f64; 2]| Spanned::new(raw.span(), v);
    Ok([
        range(src, &spanned(p.b), "pacejka.b", POSITIVE)?,
        range(src, &spanned(p.c), "pacejka.c", POSITIVE)?,
        range(src, &spanned(p.d), "pacejka.d", POSITIVE)?,
        range(src, &spanned(p.e), "pacejka.e", (-10.0, 1.0))?,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_specs_parse() {
        for file in ["generalisation.toml", "paper.toml"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../sweeps")
                .join(file);
            let spec = Spec::load(&path).unwrap_or_else(|e| panic!("{file}: {e}"));
            assert!(spec.runs > 0 && !spec.estimators.is_empty(), "{spec:?}");
        }
    }

    #[test]
    fn errors_name_the_line_and_field() {
        let text = "name = \"x\"\nestimators = [\"kal\", \"lstm\"]\nruns = 3\n[suite]\n";
        let e = Spec::parse("x.toml", text).unwrap_err().to_string();
        assert!(
            e.starts_with("x.toml:2:") && e.contains("lstm") && e.contains("estimators"),
            "{e}"
        );
        let text =
            "name = \"x\"\nestimators = [\"kal\"]\nruns = 3\n[suite]\nscenarios = [\"moon\"]\n";
        let e = Spec::parse("x.toml", text).unwrap_err().to_string();
        assert!(e.starts_with("x.toml:5:") && e.contains("moon"), "{e}");
        let text = "name = \"x\"\nestimators = [\"kal\"]\nruns = 3\n";
        let e = Spec::parse("x.toml", text).unwrap_err().to_string();
        assert!(e.contains("exactly one of `[suite]` or `[draw]`"), "{e}");
        let text = "name = \"x\"\nestimators = [\"kal\"]\nrun = 3\n[suite]\n";
        let e = Spec::parse("x.toml", text).unwrap_err().to_string();
        assert!(e.contains("x.toml:3:") && e.contains("run"), "{e}");
    }
}
