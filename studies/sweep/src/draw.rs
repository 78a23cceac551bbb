//! Run `i`'s scenario, drawn from the spec with a generator seeded by (spec seed, i) alone.

use crate::spec::{Draw, RandomDraw, Spec};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use slipstream_plant::Friction;
use std::fmt::Write as _;

/// A drawn scenario: plain scenario TOML that `slipstream run --scenario` accepts, and the
/// classes the report groups it into.
#[derive(Debug, Clone, PartialEq)]
pub struct Drawn {
    pub text: String,
    /// `named`, `burckhardt`, `pacejka` (what its segments are), `position` (bounded by runway
    /// position), `high-noise` (noise scale above 2), or the suite scenario's name.
    pub tags: Vec<String>,
}

/// Noise above this multiple of the default counts as `high-noise`.
const HIGH_NOISE: f64 = 2.0;
/// Default sensor noise σ on v and ω (docs/physics.md#sensors-and-noise).
const NOISE_SIGMA: f64 = 0.0045;

/// SplitMix64: decorrelates the seeds of neighbouring runs.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn uniform(rng: &mut StdRng, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    }
}

impl Spec {
    /// Run `run`'s scenario. The same (spec, run) always gives the same text.
    pub fn draw(&self, run: u64) -> Drawn {
        match &self.draw {
            Draw::Suite {
                scenarios,
                noise_scales,
            } => {
                let (n, m) = (scenarios.len() as u64, noise_scales.len() as u64);
                let name = &scenarios[(run % n) as usize];
                let scale = noise_scales[((run / n) % m) as usize];
                let seed = self.seed + run / (n * m);
                let text = slipstream_scenarios::builtin(name)
                    .map(|s| with_noise_scale(&with_seed(&s.text, seed), scale))
                    .unwrap_or_default();
                let mut tags = vec![name.clone()];
                if m > 1 {
                    tags.push(format!("noise-{scale}x"));
                }
                Drawn { text, tags }
            }
            Draw::Random(draw) => {
                let mut rng = StdRng::seed_from_u64(mix(mix(self.seed) ^ run));
                random_scenario(&self.name, run, draw, &mut rng, mix(self.seed ^ run))
            }
        }
    }
}

/// The scenario text with its top-level `seed` set (replaced, or added after `name`).
fn with_seed(text: &str, seed: u64) -> String {
    let is_seed = |line: &str| {
        line.split_once('=')
            .is_some_and(|(key, _)| key.trim() == "seed")
    };
    // Top-level keys come before the first table.
    let top_level = text
        .lines()
        .take_while(|l| !l.trim_start().starts_with('['))
        .count();
    let has_seed = text.lines().take(top_level).any(is_seed);
    let mut out = String::new();
    for (i, line) in text.lines().enumerate() {
        if i < top_level && is_seed(line) {
            let _ = writeln!(out, "seed = {seed}");
            continue;
        }
        let _ = writeln!(out, "{line}");
        if !has_seed
            && i < top_level
            && line
                .split_once('=')
                .is_some_and(|(k, _)| k.trim() == "name")
        {
            let _ = writeln!(out, "seed = {seed}");
        }
    }
    out
}

/// The scenario text with both sensor σ of its `[noise]` table multiplied by `scale` (the
/// text as it is for a scale of 1).
fn with_noise_scale(text: &str, scale: f64) -> String {
    if scale == 1.0 {
        return text.to_owned();
    }
    let mut out = String::new();
    let mut in_noise = false;
    for line in text.lines() {
        let trimmed = line.trim_start();
        if trimmed.starts_with('[') {
            in_noise = trimmed.trim_end() == "[noise]";
        }
        let scaled = line.split_once('=').and_then(|(key, value)| {
            let key = key.trim();
            let sigma = matches!(key, "speed_sigma_mps" | "wheel_speed_sigma_radps");
            let value: f64 = value.trim().parse().ok()?;
            (in_noise && sigma).then(|| format!("{key} = {:?}", value * scale))
        });
        let _ = writeln!(out, "{}", scaled.as_deref().unwrap_or(line));
    }
    out
}

/// One segment's surface, as the TOML of its friction and its class.
fn surface(draw: &RandomDraw, rng: &mut StdRng) -> (String, &'static str) {
    let total: f64 = draw.weights.iter().sum();
    let pick = rng.random_range(0.0..total);
    if pick < draw.weights[0] && !draw.named.is_empty() {
        let code = draw.named[rng.random_range(0..draw.named.len())];
        return (format!("surface = \"{}\"", code.name()), "named");
    }
    let burckhardt = pick < draw.weights[0] + draw.weights[1];
    // A curve whose peak is not a usable slip, or that keeps less of its grip at a locked wheel
    // than the spec asks, is drawn again (the generator moves on, so the result is still a
    // function of the run alone).
    for _ in 0..1000 {
        let (text, friction) = if burckhardt {
            let [c1, c2, c3] = draw.burckhardt.map(|r| uniform(rng, r));
            (
                format!("burckhardt = {{ c1 = {c1}, c2 = {c2}, c3 = {c3} }}"),
                Friction::Burckhardt { c1, c2, c3 },
            )
        } else {
            let [b, c, d, e] = draw.pacejka.map(|r| uniform(rng, r));
            (
                format!("pacejka = {{ b = {b}, c = {c}, d = {d}, e = {e} }}"),
                Friction::Pacejka { b, c, d, e },
            )
        };
        let usable = friction.validated().is_ok_and(|f| {
            let peak = f.optimum();
            peak.slip > 0.02
                && peak.slip < 0.5
                && peak.friction > 0.05
                && draw
                    .min_locked_share
                    .is_none_or(|least| f.locked_share() >= least)
        });
        if usable {
            return (text, if burckhardt { "burckhardt" } else { "pacejka" });
        }
    }
    ("surface = \"dry\"".to_owned(), "named")
}

fn random_scenario(
    name: &str,
    run: u64,
    draw: &RandomDraw,
    rng: &mut StdRng,
    noise_seed: u64,
) -> Drawn {
    let segments = rng.random_range(draw.segments[0]..=draw.segments[1]);
    let by_position = match (draw.by_time, draw.by_position) {
        (true, true) => rng.random_bool(0.5),
        (_, position) => position,
    };
    let noise = uniform(rng, draw.noise_scale);
    let speed = uniform(rng, draw.initial_speed_mps);
    let vehicle = &draw.vehicles[rng.random_range(0..draw.vehicles.len())];
    let mut tags: Vec<String> = Vec::new();
    let mut text = String::new();
    let _ = writeln!(text, "name = \"{name}-{run}\"");
    let _ = writeln!(text, "description = \"run {run} of sweep {name}\"");
    let _ = writeln!(text, "vehicle = \"{vehicle}\"");
    let _ = writeln!(text, "initial_speed_mps = {speed}");
    let _ = writeln!(text, "stop_speed_mps = {}", draw.stop_speed_mps);
    let _ = writeln!(text, "time_limit_s = {}", draw.time_limit_s);
    let _ = writeln!(text, "seed = {}", noise_seed % 1_000_000_007);
    let _ = writeln!(text, "\n[noise]");
    let _ = writeln!(text, "speed_sigma_mps = {}", NOISE_SIGMA * noise);
    let _ = writeln!(text, "wheel_speed_sigma_radps = {}", NOISE_SIGMA * noise);
    let (unit, lengths) = if by_position {
        ("m", draw.segment_m)
    } else {
        ("s", draw.segment_s)
    };
    let mut start = 0.0;
    for k in 0..segments {
        let (friction, class) = surface(draw, rng);
        if !tags.iter().any(|t| t == class) {
            tags.push(class.to_owned());
        }
        let _ = writeln!(text, "\n[[segments]]\n{friction}");
        if k > 0 {
            let _ = writeln!(text, "start_{unit} = {start}");
        }
        if k + 1 < segments {
            start += uniform(rng, lengths);
            let _ = writeln!(text, "end_{unit} = {start}");
        }
    }
    if by_position {
        tags.push("position".to_owned());
    }
    if noise > HIGH_NOISE {
        tags.push("high-noise".to_owned());
    }
    Drawn { text, tags }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> Spec {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../sweeps/generalisation.toml");
        Spec::load(&path).unwrap()
    }

    #[test]
    fn a_run_is_the_same_scenario_every_time_and_a_valid_one() {
        let spec = spec();
        let mut classes = std::collections::BTreeSet::new();
        for run in 0..300 {
            let a = spec.draw(run);
            assert_eq!(a, spec.draw(run), "run {run}");
            let scenario = slipstream_scenarios::parse("drawn.toml", &a.text)
                .unwrap_or_else(|e| panic!("run {run}: {e}\n{}", a.text));
            assert!(!scenario.runway.segments().is_empty());
            classes.extend(a.tags);
        }
        for class in ["named", "burckhardt", "pacejka", "position", "high-noise"] {
            assert!(
                classes.contains(class),
                "{class} never drawn in 300 runs: {classes:?}"
            );
        }
        assert_ne!(spec.draw(1).text, spec.draw(2).text);
    }

    /// The least locked-wheel share of the run's drawn curves.
    fn least_locked_share(drawn: &Drawn) -> f64 {
        let scenario = slipstream_scenarios::parse("drawn.toml", &drawn.text).unwrap();
        scenario
            .runway
            .segments()
            .iter()
            .map(|s| s.friction.locked_share())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn a_least_locked_share_redraws_only_the_runs_that_had_a_steeper_curve() {
        let spec = spec();
        let least = spec_draw(&spec)
            .min_locked_share
            .expect("generalisation sets it");
        let mut open = spec.clone();
        if let Draw::Random(draw) = &mut open.draw {
            draw.min_locked_share = None;
        }
        let mut redrawn = 0;
        for run in 0..300 {
            let (kept, any) = (spec.draw(run), open.draw(run));
            assert!(
                least_locked_share(&kept) >= least,
                "run {run}\n{}",
                kept.text
            );
            if least_locked_share(&any) >= least {
                assert_eq!(
                    kept, any,
                    "run {run} had no steep curve but was drawn again"
                );
            } else {
                redrawn += 1;
            }
        }
        // Without the bound some runs have a curve that bears no force short of a lock.
        assert!(redrawn > 10, "{redrawn} of 300 runs redrawn");
    }

    fn spec_draw(spec: &Spec) -> &RandomDraw {
        match &spec.draw {
            Draw::Random(draw) => draw,
            Draw::Suite { .. } => panic!("generalisation draws random runways"),
        }
    }

    #[test]
    fn the_paper_sweep_is_the_suite_with_new_seeds() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sweeps/paper.toml");
        let spec = Spec::load(&path).unwrap();
        let n = slipstream_scenarios::SUITE.len() as u64;
        let first = slipstream_scenarios::parse("a", &spec.draw(0).text).unwrap();
        let again = slipstream_scenarios::parse("b", &spec.draw(n).text).unwrap();
        assert_eq!(first.name, again.name);
        assert_eq!(again.seed, first.seed + 1);
        assert_eq!(first.name, slipstream_scenarios::SUITE[0]);
    }

    #[test]
    fn a_suite_draw_runs_each_scenario_at_each_noise_scale_then_with_a_new_seed() {
        let text = "name = \"x\"\nestimators = [\"rls\"]\nruns = 12\nseed = 5\n[suite]\nscenarios = [\"d\", \"wds\"]\nnoise_scales = [1, 20]\n";
        let spec = Spec::parse("x.toml", text).unwrap();
        let drawn: Vec<_> = (0..8).map(|i| spec.draw(i)).collect();
        let parsed: Vec<_> = drawn
            .iter()
            .map(|d| slipstream_scenarios::parse("x", &d.text).unwrap())
            .collect();
        let names: Vec<_> = parsed.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["d", "wds", "d", "wds", "d", "wds", "d", "wds"]);
        let seeds: Vec<_> = parsed.iter().map(|s| s.seed).collect();
        assert_eq!(seeds, [5, 5, 5, 5, 6, 6, 6, 6]);
        let builtin =
            slipstream_scenarios::parse("d", &slipstream_scenarios::builtin("d").unwrap().text)
                .unwrap();
        let sigma = |s: &slipstream_scenarios::Scenario| {
            (s.noise.speed_sigma_mps, s.noise.wheel_speed_sigma_radps)
        };
        assert_eq!(sigma(&parsed[0]), sigma(&builtin));
        let base = builtin.noise.speed_sigma_mps;
        assert_eq!(
            sigma(&parsed[2]),
            (base * 20.0, builtin.noise.wheel_speed_sigma_radps * 20.0)
        );
        assert_eq!(drawn[0].tags, ["d", "noise-1x"]);
        assert_eq!(drawn[3].tags, ["wds", "noise-20x"]);
        // Only the noise changes: the rest of the scenario is the suite's.
        assert_eq!(parsed[2].runway, builtin.runway);
        for bad in ["[]", "[-1]", "[1, 1000]"] {
            let text = text.replace("[1, 20]", bad);
            let e = Spec::parse("x.toml", &text).unwrap_err().to_string();
            assert!(e.contains("noise_scales"), "{bad}: {e}");
        }
    }
}
