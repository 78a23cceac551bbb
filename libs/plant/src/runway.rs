//! The runway: surface segments by time since touchdown or by position along the runway.

use crate::friction::{Friction, Optimum};
use slipstream_schemas::SurfaceCode;

/// What a segment's extent is measured in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Basis {
    /// Seconds since touchdown (the authors' scenarios).
    Time,
    /// Metres travelled since touchdown.
    Position,
}

impl Basis {
    /// Unit of the basis, for messages.
    pub const fn unit(self) -> &'static str {
        match self {
            Self::Time => "s",
            Self::Position => "m",
        }
    }
}

/// One stretch of uniform surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Where the segment starts, in the runway's basis.
    pub start: f64,
    /// Where it ends; `None` for a last segment that extends to the end of the run.
    pub end: Option<f64>,
    /// Surface code recorded in the truth channel (`Custom` for a curve given by parameters).
    pub surface: SurfaceCode,
    /// Friction curve of the surface.
    pub friction: Friction,
    /// Peak of `friction`, computed once.
    pub optimum: Optimum,
}

impl Segment {
    /// A segment of a named surface.
    pub fn of_surface(surface: SurfaceCode, start: f64, end: Option<f64>) -> Option<Self> {
        Friction::of_surface(surface).map(|friction| Self::new(surface, friction, start, end))
    }

    /// A segment of any friction curve.
    pub fn new(surface: SurfaceCode, friction: Friction, start: f64, end: Option<f64>) -> Self {
        Self {
            start,
            end,
            surface,
            friction,
            optimum: friction.optimum(),
        }
    }
}

/// A runway whose segments do not tile [0, ∞).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunwayError {
    #[error("a runway needs at least one segment")]
    NoSegments,
    #[error("segment {index} starts at {start} {unit}; the first segment must start at 0")]
    FirstNotAtZero {
        index: usize,
        start: f64,
        unit: &'static str,
    },
    #[error("segment {index} starts at {start} {unit}, before the previous segment ends at {previous_end} {unit}: segments overlap")]
    Overlap {
        index: usize,
        start: f64,
        previous_end: f64,
        unit: &'static str,
    },
    #[error("segment {index} starts at {start} {unit}, after the previous segment ends at {previous_end} {unit}: no surface covers the gap")]
    Gap {
        index: usize,
        start: f64,
        previous_end: f64,
        unit: &'static str,
    },
    #[error("segment {index} ends at {end} {unit}, not after its start at {start} {unit}")]
    EndBeforeStart {
        index: usize,
        start: f64,
        end: f64,
        unit: &'static str,
    },
    #[error(
        "segment {index} has no end, but only the last segment may extend to the end of the run"
    )]
    Unbounded { index: usize },
    #[error("segment {index} has a bound that is not a finite number")]
    NotFinite { index: usize },
}

/// The surface under the wheel as a function of time or position.
#[derive(Debug, Clone, PartialEq)]
pub struct Runway {
    basis: Basis,
    segments: Vec<Segment>,
}

impl Runway {
    /// A runway of one surface.
    pub fn uniform(surface: SurfaceCode) -> Option<Self> {
        Segment::of_surface(surface, 0.0, None).map(|s| Self {
            basis: Basis::Time,
            segments: vec![s],
        })
    }

    /// A runway of contiguous segments starting at 0; the last may be open-ended (it is then
    /// taken to extend forever, and so does a closed last segment).
    pub fn new(basis: Basis, segments: Vec<Segment>) -> Result<Self, RunwayError> {
        let unit = basis.unit();
        let Some(first) = segments.first() else {
            return Err(RunwayError::NoSegments);
        };
        if first.start != 0.0 {
            return Err(RunwayError::FirstNotAtZero {
                index: 0,
                start: first.start,
                unit,
            });
        }
        let last = segments.len() - 1;
        let mut previous_end = 0.0;
        for (index, s) in segments.iter().enumerate() {
            if !s.start.is_finite() || s.end.is_some_and(|e| !e.is_finite()) {
                return Err(RunwayError::NotFinite { index });
            }
            if s.start < previous_end {
                return Err(RunwayError::Overlap {
                    index,
                    start: s.start,
                    previous_end,
                    unit,
                });
            }
            if s.start > previous_end {
                return Err(RunwayError::Gap {
                    index,
                    start: s.start,
                    previous_end,
                    unit,
                });
            }
            match s.end {
                Some(end) if end <= s.start => {
                    return Err(RunwayError::EndBeforeStart {
                        index,
                        start: s.start,
                        end,
                        unit,
                    });
                }
                Some(end) => previous_end = end,
                None if index != last => return Err(RunwayError::Unbounded { index }),
                None => {}
            }
        }
        Ok(Self { basis, segments })
    }

    /// What the segments' bounds are measured in.
    pub fn basis(&self) -> Basis {
        self.basis
    }

    /// The segments, in order.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// The segment under the wheel at time `t_s` and position `position_m`. `hint` is the index
    /// found last time; the search moves forward from it, so a run costs O(1) per tick.
    #[inline]
    pub fn segment_at(&self, t_s: f64, position_m: f64, hint: &mut usize) -> &Segment {
        let at = match self.basis {
            Basis::Time => t_s,
            Basis::Position => position_m,
        };
        let mut i = (*hint).min(self.segments.len() - 1);
        while i > 0 && at < self.segments[i].start {
            i -= 1;
        }
        while i + 1 < self.segments.len() && at >= self.segments[i + 1].start {
            i += 1;
        }
        *hint = i;
        &self.segments[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(surface: SurfaceCode, start: f64, end: Option<f64>) -> Segment {
        Segment::of_surface(surface, start, end).unwrap()
    }

    #[test]
    fn finds_the_segment_under_the_wheel() {
        let runway = Runway::new(
            Basis::Time,
            vec![
                seg(SurfaceCode::DryAsphalt, 0.0, Some(2.0)),
                seg(SurfaceCode::Snow, 2.0, Some(4.0)),
                seg(SurfaceCode::DryAsphalt, 4.0, None),
            ],
        )
        .unwrap();
        let mut hint = 0;
        let surface = |t: f64, hint: &mut usize| runway.segment_at(t, 0.0, hint).surface;
        assert_eq!(surface(0.0, &mut hint), SurfaceCode::DryAsphalt);
        assert_eq!(surface(1.999, &mut hint), SurfaceCode::DryAsphalt);
        assert_eq!(surface(2.0, &mut hint), SurfaceCode::Snow);
        assert_eq!(surface(100.0, &mut hint), SurfaceCode::DryAsphalt);
        assert_eq!(hint, 2);
        assert_eq!(surface(3.0, &mut hint), SurfaceCode::Snow);
    }

    #[test]
    fn segments_must_tile_the_runway() {
        let d = SurfaceCode::DryAsphalt;
        let overlap = Runway::new(Basis::Time, vec![seg(d, 0.0, Some(3.0)), seg(d, 2.0, None)]);
        assert!(matches!(
            overlap,
            Err(RunwayError::Overlap { index: 1, .. })
        ));
        let gap = Runway::new(
            Basis::Position,
            vec![seg(d, 0.0, Some(3.0)), seg(d, 4.0, None)],
        );
        assert!(matches!(gap, Err(RunwayError::Gap { index: 1, .. })));
        let open = Runway::new(Basis::Time, vec![seg(d, 0.0, None), seg(d, 4.0, None)]);
        assert!(matches!(open, Err(RunwayError::Unbounded { index: 0 })));
        let late = Runway::new(Basis::Time, vec![seg(d, 1.0, None)]);
        assert!(matches!(late, Err(RunwayError::FirstNotAtZero { .. })));
        assert!(matches!(
            Runway::new(Basis::Time, vec![]),
            Err(RunwayError::NoSegments)
        ));
    }
}
