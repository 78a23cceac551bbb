//! Recorder write throughput (`cargo bench --bench recorder`): our `Recorder` beside a bare
//! `mcap::Writer` given the same CDR messages and the same options, in one run.

use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions};
use slipstream_recorder::Recorder;
use slipstream_schemas::{Command, Estimate, Measurement, Sample, Timing, Truth};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::time::Instant;

const TICKS: u64 = 200_000;

/// Writes one sample's CDR payload into a buffer.
type WriteCdr<'a> = dyn Fn(&mut Vec<u8>) + 'a;

fn samples(tick: u64) -> (Measurement, Truth, Estimate, Command, Timing) {
    let t_ns = tick * 1_000_000;
    let x = tick as f64 * 1e-3;
    (
        Measurement {
            tick,
            t_ns,
            speed_mps: 80.0 - x,
            wheel_speed_radps: 260.0 - x,
            torque_nm: 1800.0 + x.sin(),
        },
        Truth {
            tick,
            t_ns,
            position_m: 80.0 * x,
            speed_mps: 80.0 - x,
            slip: 0.1 + 0.01 * x.sin(),
            optimal_slip: 0.17,
            ..Truth::default()
        },
        Estimate {
            tick,
            t_ns,
            optimal_slip: 0.16 + 0.001 * x.cos(),
            sigma: 0.004,
            valid: 1,
            variant: 6,
            ..Estimate::default()
        },
        Command {
            tick,
            t_ns,
            estimate_tick: tick,
            torque_nm: 1800.0,
            set_point: 0.16,
            ..Command::default()
        },
        Timing {
            tick,
            t_ns,
            loop_latency_ns: 20_000 + tick % 977,
            ..Timing::default()
        },
    )
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let dir = std::env::temp_dir();
    let messages = TICKS * 5;

    let path = dir.join("slipstream-bench-recorder.mcap");
    let start = Instant::now();
    let mut recorder = Recorder::create(&path, &BTreeMap::new(), 0).unwrap();
    for tick in 0..TICKS {
        let (m, t, e, c, ti) = samples(tick);
        recorder.record(&m, m.t_ns, 0).unwrap();
        recorder.record(&t, t.t_ns, 0).unwrap();
        recorder.record(&e, e.t_ns, 0).unwrap();
        recorder.record(&c, c.t_ns, 0).unwrap();
        recorder.record(&ti, ti.t_ns, 0).unwrap();
    }
    recorder.finish().unwrap();
    let ours = start.elapsed().as_secs_f64();
    let size = std::fs::metadata(&path).unwrap().len();

    let bare_path = dir.join("slipstream-bench-bare.mcap");
    let start = Instant::now();
    let options = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .chunk_size(Some(4 << 20));
    let mut writer = options
        .create(BufWriter::new(std::fs::File::create(&bare_path).unwrap()))
        .unwrap();
    let none = BTreeMap::new();
    let mut channel = |name: &str, schema: &str, topic: &str| {
        let id = writer
            .add_schema(name, "ros2msg", schema.as_bytes())
            .unwrap();
        writer.add_channel(id, topic, "cdr", &none).unwrap()
    };
    let ids = [
        channel(
            Measurement::SCHEMA_NAME,
            Measurement::ROS2MSG,
            Measurement::TOPIC,
        ),
        channel(Truth::SCHEMA_NAME, Truth::ROS2MSG, Truth::TOPIC),
        channel(Estimate::SCHEMA_NAME, Estimate::ROS2MSG, Estimate::TOPIC),
        channel(Command::SCHEMA_NAME, Command::ROS2MSG, Command::TOPIC),
        channel(Timing::SCHEMA_NAME, Timing::ROS2MSG, Timing::TOPIC),
    ];
    let mut buffer = Vec::with_capacity(128);
    for tick in 0..TICKS {
        let (m, t, e, c, ti) = samples(tick);
        let cdr: [&WriteCdr; 5] = [
            &|b| m.write_cdr(b),
            &|b| t.write_cdr(b),
            &|b| e.write_cdr(b),
            &|b| c.write_cdr(b),
            &|b| ti.write_cdr(b),
        ];
        for (i, write) in cdr.iter().enumerate() {
            buffer.clear();
            write(&mut buffer);
            let header = MessageHeader {
                channel_id: ids[i],
                sequence: tick as u32,
                log_time: tick * 1_000_000,
                publish_time: 0,
            };
            writer.write_to_known_channel(&header, &buffer).unwrap();
        }
    }
    writer.finish().unwrap();
    let bare = start.elapsed().as_secs_f64();

    println!("{messages} messages ({TICKS} ticks × 5 topics), zstd level 1, no worker threads:");
    println!("{:<26} {:>14} {:>10}", "", "messages/s", "MB/s");
    let mb = size as f64 / 1e6;
    println!(
        "{:<26} {:>14.0} {:>10.1}",
        "slipstream Recorder",
        messages as f64 / ours,
        mb / ours
    );
    println!(
        "{:<26} {:>14.0} {:>10.1}",
        "bare mcap::Writer",
        messages as f64 / bare,
        mb / bare
    );
    println!(
        "ratio {:.2}; file {:.1} MB (MB/s of the compressed file)",
        bare / ours,
        mb
    );
    let _ = std::fs::remove_file(path);
    let _ = std::fs::remove_file(bare_path);
}
