//! Codes carried in samples: surfaces, estimator variants, log levels and process roles.

/// A code or name that is not one of the known values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CodeError {
    /// What kind of code was looked up (`surface`, `estimator variant`, …).
    pub kind: &'static str,
    /// The value that was not found.
    pub value: String,
    /// The values that exist.
    pub valid: Vec<&'static str>,
}

impl std::fmt::Display for CodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unknown {} `{}`; valid: {}",
            self.kind,
            self.value,
            self.valid.join(", ")
        )
    }
}

impl std::error::Error for CodeError {}

macro_rules! code_enum {
    ($(#[$meta:meta])* $name:ident, $kind:literal { $( $(#[$vmeta:meta])* $variant:ident = $code:literal, $label:literal ),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $( $(#[$vmeta])* $variant = $code ),+
        }

        impl $name {
            /// Every value, in code order.
            pub const ALL: &'static [Self] = &[$(Self::$variant),+];

            /// The code stored in samples.
            pub const fn code(self) -> u32 {
                self as u32
            }

            /// The name used on the command line and in files.
            pub const fn name(self) -> &'static str {
                match self { $(Self::$variant => $label),+ }
            }

            /// The value of a code read from a sample.
            pub fn from_code(code: u32) -> Result<Self, CodeError> {
                match code {
                    $($code => Ok(Self::$variant),)+
                    other => Err(CodeError { kind: $kind, value: other.to_string(), valid: vec![$(stringify!($code)),+] }),
                }
            }

            /// The value of a name; the error lists the valid names.
            pub fn from_name(name: &str) -> Result<Self, CodeError> {
                match name {
                    $($label => Ok(Self::$variant),)+
                    other => Err(CodeError { kind: $kind, value: other.to_string(), valid: vec![$($label),+] }),
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $name {
            type Err = CodeError;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                Self::from_name(s)
            }
        }

        /// On the command line, the names of [`Self::ALL`] (`--estimator kal`, `--loop open`).
        #[cfg(feature = "clap")]
        impl clap::ValueEnum for $name {
            fn value_variants<'a>() -> &'a [Self] {
                Self::ALL
            }

            fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
                Some(clap::builder::PossibleValue::new(self.name()))
            }
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }
    };
}

code_enum! {
    /// Runway surface (docs/physics.md#named-surfaces; codes after Kiencke & Nielsen's table order).
    SurfaceCode, "surface" {
        /// A friction curve given by its parameters rather than by name.
        Custom = 0, "custom",
        DryAsphalt = 1, "dry",
        DryCobblestone = 2, "dry-cobblestone",
        WetAsphalt = 3, "wet",
        Snow = 4, "snow",
        WetCobblestone = 5, "wet-cobblestone",
        DryConcrete = 6, "dry-concrete",
    }
}

code_enum! {
    /// Estimator variant (docs/estimators.md#interface-and-variants).
    VariantCode, "estimator variant" {
        /// The true λ* of the plant (reference runs only).
        Gt = 1, "gt",
        /// A constant set point.
        Fixed = 2, "fixed",
        /// Recursive least squares on a linearly parametrised friction curve.
        Rls = 3, "rls",
        /// MLP over a window of (λ̂, μ̂) pairs.
        MlpS = 4, "mlp-s",
        /// MC-dropout MLP: mean and spread of stochastic passes.
        MlpD = 5, "mlp-d",
        /// MC-dropout MLP followed by a Kalman filter.
        Kal = 6, "kal",
        /// `rls` that restarts its covariance when the runway stops fitting the curve.
        RlsCd = 7, "rls-cd",
        /// MLP trained on the windows closed-loop runs feed it (on-policy, DAgger).
        MlpCl = 8, "mlp-cl",
        /// `gt` that also asks for a release at the exact tick the runway loses grip: the
        /// shortest lock the actuator allows, the anti-lock guard's judge.
        Oracle = 9, "oracle",
        /// `rls-cd` and `mlp-cl` fed the same pairs, their answers weighed by their variances.
        Fuse = 10, "fuse",
        /// Extremum seeking: a dithered set point climbing the measured friction's slope.
        Esc = 11, "esc",
        /// `mlp-cl`'s training at reduced complexity: 32 units a layer instead of 250.
        MlpR = 12, "mlp-r",
    }
}

impl VariantCode {
    /// `list` with each variant once, where it first appears (a command asked for one twice
    /// runs it once).
    pub fn each_once(list: &[Self]) -> Vec<Self> {
        let mut out: Vec<Self> = Vec::with_capacity(list.len());
        for v in list {
            if !out.contains(v) {
                out.push(*v);
            }
        }
        out
    }
}

code_enum! {
    /// Whether the controller closes the loop on the estimate or applies a constant torque.
    LoopMode, "loop mode" {
        /// PI slip control on the estimated optimal slip.
        Closed = 0, "closed",
        /// Constant torque, the largest that does not lock the wheel on the initial surface.
        Open = 1, "open",
    }
}

code_enum! {
    /// Severity of a [`Log`](crate::Log) sample (the levels of Foxglove's Log panel).
    LogLevel, "log level" {
        Debug = 1, "debug",
        Info = 2, "info",
        Warn = 3, "warn",
        Error = 4, "error",
        Fatal = 5, "fatal",
    }
}

code_enum! {
    /// Process of the stack that published a sample.
    Role, "role" {
        Launcher = 0, "launcher",
        Plant = 1, "plant",
        Estimator = 2, "estimator",
        Controller = 3, "controller",
        Recorder = 4, "recorder",
        /// The live view (Foxglove WebSocket bridge).
        Live = 5, "live",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_variant_once_in_the_order_first_given() {
        use VariantCode::{Fuse, Gt, Kal, Rls};
        assert_eq!(
            VariantCode::each_once(&[Kal, Gt, Kal, Rls, Gt, Fuse]),
            vec![Kal, Gt, Rls, Fuse]
        );
        assert!(VariantCode::each_once(&[]).is_empty());
    }

    #[test]
    fn names_and_codes_round_trip() {
        for &s in SurfaceCode::ALL {
            assert_eq!(SurfaceCode::from_code(s.code()), Ok(s));
            assert_eq!(SurfaceCode::from_name(s.name()), Ok(s));
        }
        for &v in VariantCode::ALL {
            assert_eq!(v.name().parse::<VariantCode>(), Ok(v));
        }
    }

    #[test]
    fn unknown_names_list_the_valid_ones() {
        let err = VariantCode::from_name("lstm").unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown estimator variant `lstm`; valid: gt, fixed, rls, mlp-s, mlp-d, kal, rls-cd, mlp-cl, oracle, fuse, esc, mlp-r"
        );
        assert!(SurfaceCode::from_code(99).is_err());
    }
}
