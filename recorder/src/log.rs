//! `/stack/log` as `rcl_interfaces/msg/Log`, the schema Foxglove's Log panel reads.

use slipstream_schemas::{Log, LogLevel, Role};

pub const LOG_SCHEMA_NAME: &str = "rcl_interfaces/msg/Log";

/// The schema with its one dependency, as ROS 2 tools write it.
pub const LOG_SCHEMA: &str = "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\n\
builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\nstring function\nuint32 line\n\
================================================================================\n\
MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

fn align(out: &mut Vec<u8>, to: usize) {
    // CDR aligns relative to the start of the payload, after the 4-byte header.
    while !(out.len() - 4).is_multiple_of(to) {
        out.push(0);
    }
}

fn string(out: &mut Vec<u8>, s: &str) {
    align(out, 4);
    out.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
    out.push(0);
}

/// Appends the CDR message of a log sample; the stamp is the run start plus simulated time.
pub fn log_cdr(log: &Log, start_epoch_ns: u64, out: &mut Vec<u8>) {
    let stamp = start_epoch_ns + log.t_ns;
    let level = match LogLevel::from_code(u32::from(log.level)) {
        Ok(LogLevel::Debug) => 10,
        Ok(LogLevel::Info) | Err(_) => 20,
        Ok(LogLevel::Warn) => 30,
        Ok(LogLevel::Error) => 40,
        Ok(LogLevel::Fatal) => 50,
    };
    let name = Role::from_code(u32::from(log.source)).map_or("unknown", |r| r.name());
    out.extend_from_slice(&slipstream_schemas::CDR_HEADER);
    out.extend_from_slice(&((stamp / 1_000_000_000) as i32).to_le_bytes());
    out.extend_from_slice(&((stamp % 1_000_000_000) as u32).to_le_bytes());
    out.push(level);
    string(out, name);
    string(out, log.text());
    string(out, "");
    string(out, "");
    align(out, 4);
    out.extend_from_slice(&0u32.to_le_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_message_has_the_cdr_layout_of_rcl_log() {
        let log = Log::new(
            1500,
            1_500_000_000,
            LogLevel::Warn,
            Role::Plant,
            "deadline missed",
        );
        let mut out = Vec::new();
        log_cdr(&log, 10_000_000_000, &mut out);
        assert_eq!(&out[..4], &slipstream_schemas::CDR_HEADER);
        assert_eq!(i32::from_le_bytes(out[4..8].try_into().unwrap()), 11);
        assert_eq!(
            u32::from_le_bytes(out[8..12].try_into().unwrap()),
            500_000_000
        );
        assert_eq!(out[12], 30);
        // "plant\0" after padding to 4 (payload offset 9 → 12).
        assert_eq!(u32::from_le_bytes(out[16..20].try_into().unwrap()), 6);
        assert_eq!(&out[20..26], b"plant\0");
        assert_eq!(u32::from_le_bytes(out[28..32].try_into().unwrap()), 16);
        assert_eq!(&out[32..48], b"deadline missed\0");
    }
}
