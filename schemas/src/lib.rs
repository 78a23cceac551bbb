//! Sample types of the slipstream channels (docs/channels.md#the-six-topics) and the codes they carry.
//!
//! Every sample is `#[repr(C)]`, starts with `tick` and `t_ns`, orders its fields by decreasing
//! alignment and has a size that is a multiple of 8, so it has no padding. Its raw little-endian
//! bytes are therefore exactly its XCDR1 payload: a recorded message is [`CDR_HEADER`] followed by
//! those bytes, described by the `ros2msg` text in [`Sample::ROS2MSG`]. The layout rules are
//! checked at compile time by [`sample!`](crate::sample).

#![forbid(unsafe_op_in_unsafe_fn)]

mod codes;
pub mod python;
mod samples;

pub use codes::{CodeError, LogLevel, LoopMode, Role, SurfaceCode, VariantCode};
pub use samples::{Command, Estimate, Log, Measurement, Timing, Truth, LOG_TEXT_CAPACITY};

#[cfg(not(target_endian = "little"))]
compile_error!(
    "slipstream samples are recorded as their raw bytes, which are CDR only on little-endian hosts"
);

/// Length of one tick [s]: the stack runs at 1 kHz (docs/timing.md#ticks-and-their-order).
pub const TICK_S: f64 = 1e-3;
/// Length of one tick [ns].
pub const TICK_NS: u64 = 1_000_000;

/// Every topic (docs/channels.md#the-six-topics), in the order counts are reported in.
pub const TOPICS: [&str; 6] = [
    <Measurement as Sample>::TOPIC,
    <Truth as Sample>::TOPIC,
    <Estimate as Sample>::TOPIC,
    <Command as Sample>::TOPIC,
    <Timing as Sample>::TOPIC,
    <Log as Sample>::TOPIC,
];

/// Encapsulation header of a little-endian plain CDR (XCDR1) message.
pub const CDR_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR message could not be read back as a sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CdrDecodeError {
    /// The first four bytes are not the little-endian CDR header.
    Header { found: [u8; 4] },
    /// The payload does not have the sample's size.
    Length { expected: usize, found: usize },
}

impl std::fmt::Display for CdrDecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Header { found } => {
                write!(
                    f,
                    "CDR header is {found:02x?}, expected {CDR_HEADER:02x?} (little-endian CDR)"
                )
            }
            Self::Length { expected, found } => {
                write!(f, "CDR payload is {found} bytes, the sample has {expected}")
            }
        }
    }
}

impl std::error::Error for CdrDecodeError {}

/// A fixed-layout sample of one channel.
///
/// # Safety
/// Implementors must be `#[repr(C)]` with no padding and only fields for which every bit
/// pattern is valid (integers, floats, byte arrays). [`sample!`](crate::sample) checks this at
/// compile time; implement the trait only through it.
pub unsafe trait Sample: Copy + Send + Sync + 'static {
    /// Topic the sample is published on.
    const TOPIC: &'static str;
    /// Schema name (`package/msg/Type`), also the iceoryx2 type name.
    const SCHEMA_NAME: &'static str;
    /// `ros2msg` definition of the raw layout, one field a line.
    const ROS2MSG: &'static str;

    /// The tick the sample belongs to.
    fn tick(&self) -> u64;

    /// Its simulated time [ns].
    fn t_ns(&self) -> u64;

    /// The sample's raw bytes, which are also its CDR payload.
    fn as_bytes(&self) -> &[u8] {
        // SAFETY: the trait's contract: no padding, so every byte is initialised.
        unsafe {
            std::slice::from_raw_parts(
                self as *const Self as *const u8,
                std::mem::size_of::<Self>(),
            )
        }
    }

    /// Appends the CDR message (header and payload) to `out`.
    fn write_cdr(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&CDR_HEADER);
        out.extend_from_slice(self.as_bytes());
    }

    /// The CDR message: [`CDR_HEADER`] followed by the raw bytes.
    fn to_cdr(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(CDR_HEADER.len() + std::mem::size_of::<Self>());
        self.write_cdr(&mut out);
        out
    }

    /// Reads a sample back from a CDR message written by [`Sample::write_cdr`].
    fn from_cdr(message: &[u8]) -> Result<Self, CdrDecodeError> {
        let Some((header, payload)) = message.split_first_chunk::<4>() else {
            return Err(CdrDecodeError::Length {
                expected: std::mem::size_of::<Self>(),
                found: 0,
            });
        };
        if *header != CDR_HEADER {
            return Err(CdrDecodeError::Header { found: *header });
        }
        if payload.len() != std::mem::size_of::<Self>() {
            return Err(CdrDecodeError::Length {
                expected: std::mem::size_of::<Self>(),
                found: payload.len(),
            });
        }
        // SAFETY: the length matches and every bit pattern is a valid `Self` (trait contract);
        // `read_unaligned` because the message buffer has no alignment guarantee.
        Ok(unsafe { std::ptr::read_unaligned(payload.as_ptr() as *const Self) })
    }
}

/// Defines a sample type and checks its layout at compile time.
///
/// Each field names its Rust type and its `ros2msg` type. The checks: every field starts where
/// the previous one ended (no padding), alignment never increases from one field to the next,
/// and the size is the sum of the field sizes and a multiple of 8.
#[macro_export]
macro_rules! sample {
    (
        $(#[$meta:meta])*
        pub struct $name:ident = $schema:tt on $topic:literal {
            $( $(#[$fmeta:meta])* pub $field:ident : $ty:ty as $ros:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq)]
        #[cfg_attr(feature = "ipc", derive(iceoryx2::prelude::ZeroCopySend), type_name($schema))]
        #[repr(C)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $ty ),+
        }

        // SAFETY: `#[repr(C)]`, fields are plain numbers or byte arrays, and the const block
        // below proves there is no padding.
        unsafe impl $crate::Sample for $name {
            const TOPIC: &'static str = $topic;
            const SCHEMA_NAME: &'static str = $schema;
            const ROS2MSG: &'static str = concat!($($ros, " ", stringify!($field), "\n"),+);

            fn tick(&self) -> u64 {
                self.tick
            }

            fn t_ns(&self) -> u64 {
                self.t_ns
            }
        }

        impl Default for $name {
            fn default() -> Self {
                // SAFETY: all fields are numbers or byte arrays, for which all-zero is valid.
                unsafe { std::mem::zeroed() }
            }
        }

        const _: () = {
            let mut end = 0usize;
            let mut align = usize::MAX;
            $(
                assert!(std::mem::offset_of!($name, $field) == end, "padding before a field");
                assert!(std::mem::align_of::<$ty>() <= align, "fields must be ordered by decreasing alignment");
                align = std::mem::align_of::<$ty>();
                end += std::mem::size_of::<$ty>();
            )+
            let _ = align;
            assert!(std::mem::size_of::<$name>() == end, "trailing padding");
            assert!(end % 8 == 0, "size must be a multiple of 8");
        };
    };
}
