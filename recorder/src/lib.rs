//! The MCAP flight recorder (SPEC §11): every channel as `ros2msg` schema + `cdr` message.
//!
//! A sample's message is the CDR header followed by the sample's raw bytes — no per-field
//! encoding — except `/stack/log`, which is written as `rcl_interfaces/msg/Log` so that
//! Foxglove's Log panel and rerun's TextLog show it. Chunks are zstd-compressed (no worker
//! threads) and closed at least every second, so a killed recorder loses at most the last one.

mod log;

pub use log::{log_cdr, LOG_SCHEMA, LOG_SCHEMA_NAME};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use slipstream_schemas::{Command, Estimate, Log, Measurement, Sample, Timing, Truth};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

/// The recorded topics, in a fixed order (index = position in the counts).
pub const TOPICS: [&str; 6] = [
    Measurement::TOPIC,
    Truth::TOPIC,
    Estimate::TOPIC,
    Command::TOPIC,
    Timing::TOPIC,
    Log::TOPIC,
];

/// Chunks are closed at least this often.
pub const CHUNK_PERIOD: Duration = Duration::from_secs(1);

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create recording {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("writing the recording: {0}")]
    Mcap(#[from] mcap::McapError),
}

/// One MCAP file being written.
pub struct Recorder {
    writer: Writer<BufWriter<File>>,
    channels: [u16; 6],
    counts: [u64; 6],
    /// The run's start (Unix epoch ns); log_time = start + simulated time.
    start_epoch_ns: u64,
    last_chunk: Instant,
    scratch: Vec<u8>,
}

impl Recorder {
    /// Creates `path` with the run `manifest` as a metadata record.
    pub fn create(
        path: &Path,
        manifest: &BTreeMap<String, String>,
        start_epoch_ns: u64,
    ) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let options = WriteOptions::new()
            .profile("ros2")
            .library(concat!("slipstream ", env!("CARGO_PKG_VERSION")))
            .compression(Some(Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(4 << 20));
        let mut writer = options.create(BufWriter::new(file))?;
        let none = BTreeMap::new();
        let mut channel =
            |schema_name: &str, schema: &str, topic: &str| -> Result<u16, RecordError> {
                let schema_id = writer.add_schema(schema_name, "ros2msg", schema.as_bytes())?;
                Ok(writer.add_channel(schema_id, topic, "cdr", &none)?)
            };
        let channels = [
            channel(
                Measurement::SCHEMA_NAME,
                Measurement::ROS2MSG,
                Measurement::TOPIC,
            )?,
            channel(Truth::SCHEMA_NAME, Truth::ROS2MSG, Truth::TOPIC)?,
            channel(Estimate::SCHEMA_NAME, Estimate::ROS2MSG, Estimate::TOPIC)?,
            channel(Command::SCHEMA_NAME, Command::ROS2MSG, Command::TOPIC)?,
            channel(Timing::SCHEMA_NAME, Timing::ROS2MSG, Timing::TOPIC)?,
            channel(LOG_SCHEMA_NAME, LOG_SCHEMA, Log::TOPIC)?,
        ];
        writer.write_metadata(&Metadata {
            name: "slipstream.run".to_owned(),
            metadata: manifest.clone(),
        })?;
        Ok(Self {
            writer,
            channels,
            counts: [0; 6],
            start_epoch_ns,
            last_chunk: Instant::now(),
            scratch: Vec::with_capacity(512),
        })
    }

    fn write(&mut self, index: usize, t_ns: u64, publish_time_ns: u64) -> Result<(), RecordError> {
        let header = MessageHeader {
            channel_id: self.channels[index],
            sequence: self.counts[index] as u32,
            log_time: self.start_epoch_ns + t_ns,
            publish_time: publish_time_ns,
        };
        self.writer.write_to_known_channel(&header, &self.scratch)?;
        self.counts[index] += 1;
        if self.last_chunk.elapsed() >= CHUNK_PERIOD {
            self.writer.flush()?;
            self.last_chunk = Instant::now();
        }
        Ok(())
    }

    /// Records a sample of a fixed-layout channel: the CDR header and its raw bytes.
    pub fn record<T: Sample>(
        &mut self,
        sample: &T,
        t_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), RecordError> {
        debug_assert_ne!(T::TOPIC, Log::TOPIC, "logs go through record_log");
        let index = TOPICS.iter().position(|t| *t == T::TOPIC).unwrap_or(0);
        self.scratch.clear();
        sample.write_cdr(&mut self.scratch);
        self.write(index, t_ns, publish_time_ns)
    }

    /// Records a log sample as `rcl_interfaces/msg/Log`.
    pub fn record_log(&mut self, log: &Log, publish_time_ns: u64) -> Result<(), RecordError> {
        self.scratch.clear();
        log_cdr(log, self.start_epoch_ns, &mut self.scratch);
        self.write(5, log.t_ns, publish_time_ns)
    }

    /// Messages written per topic, in [`TOPICS`] order.
    pub fn counts(&self) -> [u64; 6] {
        self.counts
    }

    /// Writes the summary and index records and closes the file.
    pub fn finish(mut self) -> Result<[u64; 6], RecordError> {
        self.writer.finish()?;
        Ok(self.counts)
    }
}
