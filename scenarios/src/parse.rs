//! TOML → [`Scenario`], with every error located at a file, line and field.

use crate::{Scenario, ScenarioError, VEHICLES_TOML};
use serde::Deserialize;
use slipstream_plant::{
    Basis, FaultKind, Friction, Runway, RunwayError, Segment, SensorFault, SensorNoise, Signal,
    Vehicle,
};
use slipstream_schemas::{LoopMode, SurfaceCode};
use std::collections::BTreeMap;
use std::ops::Range;
use toml::Spanned;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: Spanned<String>,
    #[serde(default)]
    description: String,
    vehicle: Spanned<String>,
    initial_speed_mps: Spanned<f64>,
    stop_speed_mps: Spanned<f64>,
    time_limit_s: Spanned<f64>,
    #[serde(rename = "loop")]
    loop_mode: Option<Spanned<String>>,
    seed: Option<u64>,
    noise: Option<RawNoise>,
    open_loop_torque_fraction: Option<Spanned<f64>>,
    segments: Spanned<Vec<Spanned<RawSegment>>>,
    #[serde(default)]
    sensor_faults: Vec<Spanned<RawFault>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFault {
    kind: Spanned<String>,
    signal: Option<Spanned<String>>,
    start_s: Spanned<f64>,
    end_s: Spanned<f64>,
    offset: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNoise {
    speed_sigma_mps: Spanned<f64>,
    wheel_speed_sigma_radps: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSegment {
    surface: Option<Spanned<String>>,
    burckhardt: Option<Spanned<RawBurckhardt>>,
    pacejka: Option<Spanned<RawPacejka>>,
    start_s: Option<Spanned<f64>>,
    end_s: Option<Spanned<f64>>,
    start_m: Option<Spanned<f64>>,
    end_m: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBurckhardt {
    c1: f64,
    c2: f64,
    c3: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPacejka {
    b: f64,
    c: f64,
    d: f64,
    e: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    mass_kg: f64,
    wheel_inertia_kgm2: f64,
    wheel_radius_m: f64,
    normal_force_n: Option<f64>,
    max_brake_torque_nm: f64,
}

/// Builds located errors for one TOML file (scenarios here, sweep specs elsewhere).
pub struct Source<'a> {
    pub file: &'a str,
    pub text: &'a str,
}

impl Source<'_> {
    /// The error of a `toml::from_str` on this file, at its span and field.
    pub fn toml_error(&self, e: &toml::de::Error) -> ScenarioError {
        let span = e.span().unwrap_or(0..0);
        let message = e.message().trim().to_owned();
        let key = (message.starts_with("missing field") || message.starts_with("unknown field"))
            .then(|| quoted(&message))
            .flatten();
        self.error(span, key, message.clone())
    }

    /// An error at byte `span`; the field is `key` or, failing that, the key written on that line,
    /// qualified by the table it sits in (`noise.speed_sigma_mps`, `segments[1].surface`).
    pub fn error(
        &self,
        span: Range<usize>,
        key: Option<&str>,
        message: impl Into<String>,
    ) -> ScenarioError {
        let offset = span.start.min(self.text.len());
        let before = &self.text[..offset];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let column = before[line_start..].chars().count() + 1;
        let line_text = self.text[line_start..].lines().next().unwrap_or("");
        // A span on a table header (a missing field) points into that table itself.
        let table = if line_text.trim_start().starts_with('[') {
            table_path(&self.text[..line_start + line_text.len()])
        } else {
            table_path(&self.text[..line_start])
        };
        let own_key = line_text
            .split_once('=')
            .map(|(k, _)| k.trim())
            .filter(|k| !k.starts_with('['));
        let field = match (key.or(own_key), table.is_empty()) {
            (Some(key), true) => key.to_owned(),
            (Some(key), false) => format!("{table}.{key}"),
            (None, false) => table,
            (None, true) => "(file)".to_owned(),
        };
        ScenarioError::Invalid {
            file: self.file.to_owned(),
            line,
            column,
            field,
            message: message.into(),
        }
    }

    pub fn at<T>(&self, value: &Spanned<T>, message: impl Into<String>) -> ScenarioError {
        self.error(value.span(), None, message)
    }
}

/// The table the text ends in: `noise`, `segments[2]`, or empty for the top level.
fn table_path(text: &str) -> String {
    let mut current = String::new();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for line in text.lines() {
        let line = line.trim();
        if let Some(name) = line.strip_prefix("[[").and_then(|l| l.split("]]").next()) {
            let name = name.trim().to_owned();
            let index = counts.entry(name.clone()).or_insert(0);
            current = format!("{name}[{index}]");
            *index += 1;
        } else if let Some(name) = line.strip_prefix('[').and_then(|l| l.split(']').next()) {
            current = name.trim().to_owned();
        }
    }
    current
}

/// The name inside the first pair of backticks of a serde message (`missing field `x``).
fn quoted(message: &str) -> Option<&str> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(&message[start..start + len])
}

fn vehicle_profile(name: &str) -> Result<Option<Vehicle>, String> {
    let profiles: BTreeMap<String, RawVehicle> = toml::from_str(VEHICLES_TOML)
        .map_err(|e| format!("built-in vehicles.toml is broken: {e}"))?;
    Ok(profiles.get(name).map(|v| Vehicle {
        mass_kg: v.mass_kg,
        wheel_inertia_kgm2: v.wheel_inertia_kgm2,
        wheel_radius_m: v.wheel_radius_m,
        normal_force_n: v
            .normal_force_n
            .unwrap_or(v.mass_kg * slipstream_plant::GRAVITY_MPS2),
        max_brake_torque_nm: v.max_brake_torque_nm,
    }))
}

fn vehicle_names() -> String {
    toml::from_str::<BTreeMap<String, toml::Value>>(VEHICLES_TOML)
        .map(|m| m.keys().cloned().collect::<Vec<_>>().join(", "))
        .unwrap_or_default()
}

/// Parses a scenario file; `file` names it in errors.
pub fn parse(file: &str, text: &str) -> Result<Scenario, ScenarioError> {
    let src = Source { file, text };
    let raw: RawScenario = toml::from_str(text).map_err(|e| src.toml_error(&e))?;

    let positive = |value: &Spanned<f64>, what: &str| -> Result<f64, ScenarioError> {
        let v = *value.get_ref();
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(src.at(value, format!("{what} must be a positive number, got {v}")))
        }
    };
    let initial_speed_mps = positive(&raw.initial_speed_mps, "speed")?;
    let stop_speed_mps = positive(&raw.stop_speed_mps, "speed")?;
    if stop_speed_mps >= initial_speed_mps {
        return Err(src.at(
            &raw.stop_speed_mps,
            format!("stop speed {stop_speed_mps} m/s must be below the initial speed {initial_speed_mps} m/s"),
        ));
    }
    let time_limit_s = positive(&raw.time_limit_s, "time limit")?;

    let vehicle = parse_vehicle(&src, &raw.vehicle)?;

    let loop_mode = match &raw.loop_mode {
        None => LoopMode::Closed,
        Some(mode) => {
            LoopMode::from_name(mode.get_ref()).map_err(|e| src.at(mode, e.to_string()))?
        }
    };

    let noise = match &raw.noise {
        None => SensorNoise::AUTHORS,
        Some(n) => parse_noise(&src, n)?,
    };
    let open_loop_torque_fraction = match &raw.open_loop_torque_fraction {
        None => Scenario::DEFAULT_OPEN_LOOP_TORQUE_FRACTION,
        Some(f) => parse_fraction(&src, f)?,
    };

    let runway = parse_runway(&src, &raw.segments)?;
    let faults = raw
        .sensor_faults
        .iter()
        .map(|f| parse_fault(&src, f.get_ref()))
        .collect::<Result<Vec<_>, _>>()?;

    Ok(Scenario {
        name: raw.name.get_ref().clone(),
        description: raw.description,
        file: file.to_owned(),
        text: text.to_owned(),
        vehicle_profile: raw.vehicle.get_ref().clone(),
        vehicle,
        initial_speed_mps,
        stop_speed_mps,
        time_limit_s,
        noise,
        seed: raw.seed.unwrap_or(1),
        loop_mode,
        open_loop_torque_fraction,
        runway,
        faults,
    })
}

fn parse_vehicle(src: &Source<'_>, name: &Spanned<String>) -> Result<Vehicle, ScenarioError> {
    match vehicle_profile(name.get_ref()) {
        Ok(Some(v)) => Ok(v),
        Ok(None) => Err(src.at(
            name,
            format!(
                "unknown vehicle profile `{}`; valid: {}",
                name.get_ref(),
                vehicle_names()
            ),
        )),
        Err(msg) => Err(src.at(name, msg)),
    }
}

fn parse_noise(src: &Source<'_>, n: &RawNoise) -> Result<SensorNoise, ScenarioError> {
    let sigma = |value: &Spanned<f64>| {
        let v = *value.get_ref();
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(src.at(value, format!("noise must be ≥ 0, got {v}")))
        }
    };
    Ok(SensorNoise {
        speed_sigma_mps: sigma(&n.speed_sigma_mps)?,
        wheel_speed_sigma_radps: sigma(&n.wheel_speed_sigma_radps)?,
    })
}

fn parse_fraction(src: &Source<'_>, f: &Spanned<f64>) -> Result<f64, ScenarioError> {
    let v = *f.get_ref();
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(src.at(f, format!("fraction must be in (0, 1], got {v}")))
    }
}

fn parse_fault(src: &Source<'_>, raw: &RawFault) -> Result<SensorFault, ScenarioError> {
    let kind = match raw.kind.get_ref().as_str() {
        "nan" => FaultKind::Nan,
        "inf" => FaultKind::Infinite { positive: true },
        "-inf" => FaultKind::Infinite { positive: false },
        "zero" => FaultKind::Zero,
        "negative" => FaultKind::Negative,
        "frozen" => FaultKind::Frozen,
        "offset" => {
            let offset = raw.offset.as_ref().ok_or_else(|| {
                src.at(
                    &raw.kind,
                    "an `offset` fault needs `offset = …` (the jump)".to_owned(),
                )
            })?;
            let v = *offset.get_ref();
            if !v.is_finite() {
                return Err(src.at(offset, format!("offset must be finite, got {v}")));
            }
            FaultKind::Offset(v)
        }
        other => {
            return Err(src.at(
                &raw.kind,
                format!("unknown fault `{other}`; valid: {}", FaultKind::NAMES),
            ))
        }
    };
    let signal = match (&raw.signal, kind) {
        (None, FaultKind::Frozen) => Signal::Speed,
        (None, _) => {
            return Err(src.at(
                &raw.kind,
                format!("this fault needs `signal = …`, one of {}", Signal::NAMES),
            ))
        }
        (Some(name), _) => Signal::from_name(name.get_ref()).ok_or_else(|| {
            src.at(
                name,
                format!(
                    "unknown signal `{}`; valid: {}",
                    name.get_ref(),
                    Signal::NAMES
                ),
            )
        })?,
    };
    let (start, end) = (*raw.start_s.get_ref(), *raw.end_s.get_ref());
    if !(start.is_finite() && start >= 0.0) {
        return Err(src.at(&raw.start_s, format!("start must be ≥ 0, got {start}")));
    }
    if !(end.is_finite() && end > start) {
        return Err(src.at(
            &raw.end_s,
            format!("end must be after the start ({start}), got {end}"),
        ));
    }
    Ok(SensorFault {
        kind,
        signal,
        start_s: start,
        end_s: end,
    })
}

fn parse_runway(
    src: &Source<'_>,
    segments: &Spanned<Vec<Spanned<RawSegment>>>,
) -> Result<Runway, ScenarioError> {
    if segments.get_ref().is_empty() {
        return Err(src.at(segments, "a scenario needs at least one segment"));
    }
    let by_time = segments
        .get_ref()
        .iter()
        .any(|s| s.get_ref().start_s.is_some() || s.get_ref().end_s.is_some());
    let by_position = segments
        .get_ref()
        .iter()
        .any(|s| s.get_ref().start_m.is_some() || s.get_ref().end_m.is_some());
    if by_time && by_position {
        return Err(src.at(segments, "segments are bounded either by time (start_s/end_s) or by position (start_m/end_m), not both"));
    }
    let basis = if by_position {
        Basis::Position
    } else {
        Basis::Time
    };

    let mut parsed = Vec::with_capacity(segments.get_ref().len());
    let mut previous_end = 0.0;
    for spanned in segments.get_ref() {
        let s = spanned.get_ref();
        let (start, end) = match basis {
            Basis::Time => (&s.start_s, &s.end_s),
            Basis::Position => (&s.start_m, &s.end_m),
        };
        let (surface, friction) = parse_surface(src, spanned)?;
        let start_value = start.as_ref().map_or(previous_end, |v| *v.get_ref());
        let end_value = end.as_ref().map(|v| *v.get_ref());
        previous_end = end_value.unwrap_or(f64::INFINITY);
        parsed.push(Segment::new(surface, friction, start_value, end_value));
    }

    Runway::new(basis, parsed).map_err(|e| runway_error(src, segments, basis, &e))
}

/// A segment's friction: a named surface, or a Burckhardt or Pacejka curve.
fn parse_surface(
    src: &Source<'_>,
    spanned: &Spanned<RawSegment>,
) -> Result<(SurfaceCode, Friction), ScenarioError> {
    let s = spanned.get_ref();
    match (&s.surface, &s.burckhardt, &s.pacejka) {
        (Some(name), None, None) => {
            let code = SurfaceCode::from_name(name.get_ref())
                .ok()
                .filter(|c| *c != SurfaceCode::Custom)
                .ok_or_else(|| {
                    let valid: Vec<_> = SurfaceCode::ALL
                        .iter()
                        .filter(|c| **c != SurfaceCode::Custom)
                        .map(|c| c.name())
                        .collect();
                    src.at(
                        name,
                        format!(
                            "unknown surface `{}`; valid: {}",
                            name.get_ref(),
                            valid.join(", ")
                        ),
                    )
                })?;
            let friction = Friction::of_surface(code).expect("named surfaces have parameters");
            Ok((code, friction))
        }
        (None, Some(b), None) => {
            let r = b.get_ref();
            let f = Friction::Burckhardt {
                c1: r.c1,
                c2: r.c2,
                c3: r.c3,
            }
            .validated()
            .map_err(|e| src.at(b, e.to_string()))?;
            Ok((SurfaceCode::Custom, f))
        }
        (None, None, Some(p)) => {
            let r = p.get_ref();
            let f = Friction::Pacejka {
                b: r.b,
                c: r.c,
                d: r.d,
                e: r.e,
            }
            .validated()
            .map_err(|e| src.at(p, e.to_string()))?;
            Ok((SurfaceCode::Custom, f))
        }
        _ => Err(src.error(
            spanned.span(),
            Some("surface"),
            "a segment needs exactly one of `surface`, `burckhardt` or `pacejka`",
        )),
    }
}

/// A runway error at the segment bound it is about.
fn runway_error(
    src: &Source<'_>,
    segments: &Spanned<Vec<Spanned<RawSegment>>>,
    basis: Basis,
    e: &RunwayError,
) -> ScenarioError {
    let index = match e {
        RunwayError::NoSegments => 0,
        RunwayError::FirstNotAtZero { index, .. }
        | RunwayError::Overlap { index, .. }
        | RunwayError::Gap { index, .. }
        | RunwayError::EndBeforeStart { index, .. }
        | RunwayError::Unbounded { index }
        | RunwayError::NotFinite { index } => *index,
    };
    let seg = segments.get_ref()[index].get_ref();
    let (start, end) = match basis {
        Basis::Time => (&seg.start_s, &seg.end_s),
        Basis::Position => (&seg.start_m, &seg.end_m),
    };
    let unit = basis.unit();
    let spot = match e {
        RunwayError::EndBeforeStart { .. } | RunwayError::Unbounded { .. } => {
            end.as_ref().or(start.as_ref())
        }
        _ => start.as_ref().or(end.as_ref()),
    };
    match spot {
        Some(value) => src.at(value, e.to_string()),
        None => src.error(
            segments.get_ref()[index].span(),
            Some(&format!("end_{unit}")),
            e.to_string(),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_paths_count_array_entries() {
        let text = "a = 1\n[noise]\nx = 1\n[[segments]]\ns = 1\n[[segments]]\n";
        assert_eq!(table_path(&text[..6]), "");
        assert_eq!(table_path(&text[..20]), "noise");
        assert_eq!(table_path(text), "segments[1]");
    }
}
