//! The MCAP flight recorder (docs/recording.md#schemas-and-encodings): every channel as `ros2msg` schema + `cdr` message.
//!
//! A sample's message is the CDR header followed by the sample's raw bytes — no per-field
//! encoding — except `/stack/log`, which is written as `rcl_interfaces/msg/Log` so that
//! Foxglove's Log panel and rerun's TextLog show it. Chunks are zstd-compressed (no worker
//! threads); what the recorder has taken reaches the file every 250 ms, so a killed recorder
//! loses at most the last quarter second (in lockstep, an unchunked file compressed at the end:
//! `spool`).

mod log;
mod spool;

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
pub use slipstream_schemas::TOPICS;

/// How one channel is described to readers: its topic, and the `ros2msg` schema its `cdr`
/// messages follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelDef {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub schema: &'static str,
}

impl ChannelDef {
    const fn of<T: Sample>() -> Self {
        Self {
            topic: T::TOPIC,
            schema_name: T::SCHEMA_NAME,
            schema: T::ROS2MSG,
        }
    }
}

/// Every channel as recordings and the live view describe it, in [`TOPICS`] order: the
/// fixed-layout samples as their raw layout, `/stack/log` as `rcl_interfaces/msg/Log`.
pub const CHANNELS: [ChannelDef; 6] = [
    ChannelDef::of::<Measurement>(),
    ChannelDef::of::<Truth>(),
    ChannelDef::of::<Estimate>(),
    ChannelDef::of::<Command>(),
    ChannelDef::of::<Timing>(),
    ChannelDef {
        topic: Log::TOPIC,
        schema_name: LOG_SCHEMA_NAME,
        schema: LOG_SCHEMA,
    },
];

/// Written messages reach the file at least this often (a chunk closes, or the spool is
/// written): what a killed recorder can lose.
pub const CHUNK_PERIOD: Duration = Duration::from_millis(250);

/// How every MCAP file of the project is written (recordings, recovered files, replay outputs),
/// with `library` naming the writer: the ros2 profile, zstd level 1 (the recorder shares two
/// cores with the stack, and the samples compress ~3× at any level), no compression threads,
/// 4 MiB chunks.
pub fn write_options(library: &str) -> WriteOptions {
    WriteOptions::new()
        .profile("ros2")
        .library(library)
        .compression(Some(Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .chunk_size(Some(4 << 20))
}

/// When the recorder compresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compress {
    /// As it writes: each chunk is zstd as it closes (realtime runs, where the loop leaves the
    /// cores idle most of each millisecond).
    Inline,
    /// Once, when the run is over: the messages go into an unchunked file while the run goes
    /// on (their records laid out by the `spool`) and the finished file is then rewritten with
    /// zstd chunks (lockstep runs, where the loop keeps both cores busy and whatever the
    /// recorder spends on a message comes off it). The file has the same records either way.
    AtFinish,
}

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
    #[error("no channel records topic `{0}`")]
    UnknownTopic(&'static str),
    #[error("writing the recording {path}: {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
    #[error("compressing the finished recording {path}: {source}")]
    Compress {
        path: String,
        source: std::io::Error,
    },
}

/// Where the messages go.
enum Sink {
    /// The MCAP crate's writer, chunking and compressing as it goes ([`Compress::Inline`]).
    Chunks(Box<Writer<BufWriter<File>>>),
    /// Message records appended by hand to an unchunked file ([`Compress::AtFinish`]).
    Spool(spool::Spool),
}

/// One MCAP file being written.
pub struct Recorder {
    sink: Sink,
    path: std::path::PathBuf,
    channels: [u16; 6],
    counts: [u64; 6],
    /// The run's start (Unix epoch ns); log_time = start + simulated time.
    start_epoch_ns: u64,
    last_chunk: Instant,
    since_clock: u32,
    scratch: Vec<u8>,
}

impl Recorder {
    /// Creates `path` with the run `manifest` as a metadata record, compressing as it writes.
    pub fn create(
        path: &Path,
        manifest: &BTreeMap<String, String>,
        start_epoch_ns: u64,
    ) -> Result<Self, RecordError> {
        Self::create_with(path, manifest, start_epoch_ns, Compress::Inline)
    }

    /// Creates `path`, compressing as `compress` says.
    pub fn create_with(
        path: &Path,
        manifest: &BTreeMap<String, String>,
        start_epoch_ns: u64,
        compress: Compress,
    ) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let mut options = write_options(LIBRARY);
        if compress == Compress::AtFinish {
            // The crate writes the opening records; the messages go through the spool. What
            // the rewrite at the finish computes is not computed here (chunks, indexes, CRCs).
            options = options
                .use_chunks(false)
                .compression(None)
                .calculate_data_section_crc(false);
        }
        // Large writes: the file gets a few system calls a chunk, not one every 8 KiB.
        let mut writer = options.create(BufWriter::with_capacity(1 << 20, file))?;
        let channels = add_channels(&mut writer)?;
        writer.write_metadata(&Metadata {
            name: "slipstream.run".to_owned(),
            metadata: manifest.clone(),
        })?;
        let sink = match compress {
            Compress::Inline => Sink::Chunks(Box::new(writer)),
            Compress::AtFinish => {
                Sink::Spool(spool::Spool::after(writer).map_err(write_error(path))?)
            }
        };
        Ok(Self {
            sink,
            path: path.to_owned(),
            channels,
            counts: [0; 6],
            start_epoch_ns,
            last_chunk: Instant::now(),
            since_clock: 0,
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
        match &mut self.sink {
            Sink::Chunks(writer) => writer.write_to_known_channel(&header, &self.scratch)?,
            Sink::Spool(spool) => spool
                .push(&header, &self.scratch)
                .map_err(write_error(&self.path))?,
        }
        self.counts[index] += 1;
        self.since_clock += 1;
        // Reading the clock costs as much as writing a message: look every 64 messages.
        if self.since_clock >= 64 && {
            self.since_clock = 0;
            self.last_chunk.elapsed() >= CHUNK_PERIOD
        } {
            match &mut self.sink {
                Sink::Chunks(writer) => writer.flush()?,
                Sink::Spool(spool) => spool.flush().map_err(write_error(&self.path))?,
            }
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
        let index = TOPICS
            .iter()
            .position(|t| *t == T::TOPIC)
            .ok_or(RecordError::UnknownTopic(T::TOPIC))?;
        self.scratch.clear();
        sample.write_cdr(&mut self.scratch);
        self.write(index, t_ns, publish_time_ns)
    }

    /// Records a log sample as `rcl_interfaces/msg/Log`.
    pub fn record_log(&mut self, log: &Log, publish_time_ns: u64) -> Result<(), RecordError> {
        const INDEX: usize = TOPICS.len() - 1;
        self.scratch.clear();
        log_cdr(log, self.start_epoch_ns, &mut self.scratch);
        self.write(INDEX, log.t_ns, publish_time_ns)
    }

    /// Messages written per topic, in [`TOPICS`] order.
    pub fn counts(&self) -> [u64; 6] {
        self.counts
    }

    /// Finishes the file: the crate's summary and index records, or with
    /// [`Compress::AtFinish`] the closing records and then the rewrite with zstd chunks.
    pub fn finish(self) -> Result<[u64; 6], RecordError> {
        let failed = write_error(&self.path);
        match self.sink {
            Sink::Chunks(mut writer) => {
                writer.finish()?;
                // Flushed here, where a failure is reported, not on drop, where it would be
                // lost.
                (*writer)
                    .into_inner()
                    .into_inner()
                    .map_err(|e| failed(e.into_error()))?;
            }
            Sink::Spool(spool) => {
                spool.finish().map_err(failed)?;
                compress_finished(&self.path)?;
            }
        }
        Ok(self.counts)
    }
}

/// The error of a failed write to the recording at `path`.
fn write_error(path: &Path) -> impl Fn(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Write {
        path: path.display().to_string(),
        source,
    }
}

/// The library name every recording carries.
const LIBRARY: &str = concat!("slipstream ", env!("CARGO_PKG_VERSION"));

/// The six channels (and their schemas), in [`CHANNELS`] order; their ids.
fn add_channels<W: std::io::Write + std::io::Seek>(
    writer: &mut Writer<W>,
) -> Result<[u16; 6], RecordError> {
    let none = BTreeMap::new();
    let mut channels = [0u16; 6];
    for (id, def) in channels.iter_mut().zip(&CHANNELS) {
        let schema_id = writer.add_schema(def.schema_name, "ros2msg", def.schema.as_bytes())?;
        *id = writer.add_channel(schema_id, def.topic, "cdr", &none)?;
    }
    Ok(channels)
}

/// Rewrites a finished, uncompressed (unchunked) recording with zstd chunks: the same
/// channels, metadata and messages (sequence, log and publish times), in the same order. The
/// new file is written beside it and renamed over it, so an interrupted rewrite leaves the
/// uncompressed file whole.
fn compress_finished(path: &Path) -> Result<(), RecordError> {
    let failed = |source| RecordError::Compress {
        path: path.display().to_string(),
        source,
    };
    let invalid = |e: mcap::McapError| failed(std::io::Error::other(e));
    let bytes = std::fs::read(path).map_err(failed)?;
    let mut name = path.file_name().unwrap_or_default().to_owned();
    name.push(".compressing");
    let partial = path.with_file_name(name);
    let file = File::create(&partial).map_err(failed)?;
    let mut writer = write_options(LIBRARY).create(BufWriter::with_capacity(1 << 20, file))?;
    let channels = add_channels(&mut writer)?;
    for record in mcap::read::LinearReader::new(&bytes).map_err(invalid)? {
        if let mcap::records::Record::Metadata(m) = record.map_err(invalid)? {
            writer.write_metadata(&m)?;
        }
    }
    for message in mcap::MessageStream::new(&bytes).map_err(invalid)? {
        let message = message.map_err(invalid)?;
        let index = TOPICS
            .iter()
            .position(|t| *t == message.channel.topic)
            .ok_or_else(|| {
                failed(std::io::Error::other(format!(
                    "unknown topic {}",
                    message.channel.topic
                )))
            })?;
        let header = MessageHeader {
            channel_id: channels[index],
            sequence: message.sequence,
            log_time: message.log_time,
            publish_time: message.publish_time,
        };
        writer.write_to_known_channel(&header, &message.data)?;
    }
    writer.finish()?;
    writer
        .into_inner()
        .into_inner()
        .map_err(|e| failed(e.into_error()))?
        .sync_data()
        .map_err(failed)?;
    std::fs::rename(&partial, path).map_err(failed)
}

/// What `slipstream inspect` shows of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Inspection {
    /// (topic, schema name, message count), in channel order.
    pub topics: Vec<(String, String, u64)>,
    pub messages: u64,
    pub chunks: u32,
    /// First and last log_time [Unix epoch ns].
    pub span_ns: (u64, u64),
    /// The run manifest, if the file has one.
    pub manifest: Option<BTreeMap<String, String>>,
}

impl Inspection {
    /// The inspection of `file` for a person: counts, each topic, and the manifest as the
    /// `key value` lines `manifest_lines` makes of its metadata.
    pub fn text(
        &self,
        file: &Path,
        manifest_lines: impl FnOnce(&BTreeMap<String, String>) -> Vec<(String, String)>,
    ) -> String {
        let seconds = self.span_ns.1.saturating_sub(self.span_ns.0) as f64 * 1e-9;
        let mut text = format!(
            "{}: {} messages in {} chunks, {seconds:.3} s of log time\n",
            file.display(),
            self.messages,
            self.chunks
        );
        for (topic, schema, count) in &self.topics {
            text += &format!("  {topic:<22} {count:>8}  {schema}\n");
        }
        match &self.manifest {
            Some(manifest) => {
                text += "manifest:\n";
                for (key, value) in manifest_lines(manifest) {
                    text += &format!("  {key:<40} {value}\n");
                }
            }
            None => text += "no run manifest\n",
        }
        text
    }
}

/// Why a file cannot be inspected.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} is not a readable MCAP file: {reason}")]
    Format { path: String, reason: String },
    #[error("{path} has no summary section (was the recorder killed?); `slipstream recover` rebuilds it")]
    NoSummary { path: String },
}

/// The largest uncompressed chunk a reader here accepts. The recorder writes 4 MiB chunks;
/// other writers use less. A damaged size field would otherwise make the MCAP reader try to
/// allocate it (exabytes) and abort the process.
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// Why [`for_each_checked_message`] stopped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReadProblem {
    /// A chunk that must not be handed to an MCAP reader.
    #[error("{0}")]
    DamagedChunk(String),
    /// A top-level record that does not parse.
    #[error("{0}")]
    Unreadable(String),
}

/// Reads every message of a file in one pass, decompressing each chunk once, and refuses a
/// damaged chunk before anything inside it is parsed: a size field beyond [`MAX_CHUNK_BYTES`]
/// (or 1024× the compressed size), zstd content that does not decompress to its stated size
/// and CRC, or records inside that do not parse. The MCAP crate's own message reader trusts
/// what it decompresses: a garbage record length inside a damaged chunk makes it allocate that
/// much and abort the process. Each message comes with its channel and schema, as the MCAP
/// crate's reader gives them. A top-level record that does not parse ends the reading with
/// [`ReadProblem::Unreadable`] (a cut file, for one).
pub fn for_each_checked_message(
    bytes: &[u8],
    mut each: impl FnMut(&mcap::Message<'_>),
) -> Result<(), ReadProblem> {
    use mcap::records::Record;
    use std::sync::Arc;
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let reader = mcap::read::LinearReader::new_with_options(bytes, options)
        .map_err(|e| ReadProblem::Unreadable(e.to_string()))?;
    let mut schemas: BTreeMap<u16, Arc<mcap::Schema<'static>>> = BTreeMap::new();
    let mut channels: BTreeMap<u16, Arc<mcap::Channel<'static>>> = BTreeMap::new();
    let mut visit = |record: Record<'_>| match record {
        Record::Schema { header, data } => {
            let schema = mcap::Schema {
                id: header.id,
                name: header.name,
                encoding: header.encoding,
                data: std::borrow::Cow::Owned(data.into_owned()),
            };
            schemas.insert(header.id, Arc::new(schema));
        }
        Record::Channel(c) => {
            let channel = mcap::Channel {
                id: c.id,
                topic: c.topic,
                schema: schemas.get(&c.schema_id).cloned(),
                message_encoding: c.message_encoding,
                metadata: c.metadata,
            };
            channels.insert(c.id, Arc::new(channel));
        }
        Record::Message { header, data } => {
            if let Some(channel) = channels.get(&header.channel_id) {
                each(&mcap::Message {
                    channel: channel.clone(),
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data,
                });
            }
        }
        _ => {}
    };
    for (index, record) in reader.enumerate() {
        let (header, data) = match record {
            Ok(Record::Chunk { header, data }) => (header, data),
            Ok(other) => {
                visit(other);
                continue;
            }
            Err(e) => return Err(ReadProblem::Unreadable(format!("record {index}: {e}"))),
        };
        let content = checked_chunk(index, &header, &data).map_err(ReadProblem::DamagedChunk)?;
        // Without a CRC (or in spite of it), every record inside must parse within the chunk.
        let records: Vec<_> = mcap::read::LinearReader::sans_magic(&content)
            .collect::<Result<_, _>>()
            .map_err(|e| {
                ReadProblem::DamagedChunk(format!(
                    "record {index}: a chunk holds a damaged record: {e}"
                ))
            })?;
        for record in records {
            visit(record);
        }
    }
    Ok(())
}

/// A chunk's content, decompressed once and checked against its stated size and CRC.
fn checked_chunk(
    index: usize,
    header: &mcap::records::ChunkHeader,
    data: &[u8],
) -> Result<Vec<u8>, String> {
    let limit = MAX_CHUNK_BYTES.min((data.len() as u64).saturating_mul(1024) + 4096);
    if header.uncompressed_size > limit {
        return Err(format!(
            "record {index}: a chunk claims {} bytes uncompressed from {} compressed (damaged size field?)",
            header.uncompressed_size,
            data.len()
        ));
    }
    let content = match header.compression.as_str() {
        "zstd" => zstd::bulk::decompress(data, header.uncompressed_size as usize)
            .map_err(|e| format!("record {index}: a chunk does not decompress: {e}"))?,
        "" => data.to_vec(),
        other => {
            return Err(format!(
                "record {index}: unknown chunk compression `{other}`"
            ))
        }
    };
    if content.len() as u64 != header.uncompressed_size {
        return Err(format!(
            "record {index}: a chunk decompresses to {} bytes, not the {} it states",
            content.len(),
            header.uncompressed_size
        ));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&content) != header.uncompressed_crc {
        return Err(format!("record {index}: a chunk fails its CRC"));
    }
    Ok(content)
}

/// Refuses a file with a damaged chunk (see [`for_each_checked_message`]) before another MCAP
/// reader decompresses it: what `inspect` uses before it reads the summary (which decompresses
/// nothing), and `recover` before it copies the messages with the MCAP crate's streaming
/// reader — which decompresses the chunks again, but also saves the messages at the start of
/// a chunk cut short, which a whole-chunk check cannot.
/// A record that does not parse ends the check quietly: those readers report it themselves.
pub fn check_chunks(bytes: &[u8]) -> Result<(), String> {
    match for_each_checked_message(bytes, |_| {}) {
        Err(ReadProblem::DamagedChunk(reason)) => Err(reason),
        Ok(()) | Err(ReadProblem::Unreadable(_)) => Ok(()),
    }
}

/// The file's name for messages and its bytes, refused if a chunk size is implausible.
fn read_recording(path: &Path) -> Result<(String, Vec<u8>), InspectError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| InspectError::Read {
        path: name.clone(),
        source,
    })?;
    check_chunks(&bytes).map_err(|reason| InspectError::Format {
        path: name.clone(),
        reason,
    })?;
    Ok((name, bytes))
}

/// The `slipstream.run` metadata record of a file whose summary was read, if it has one.
pub fn manifest_in(
    bytes: &[u8],
    summary: &mcap::Summary,
) -> Result<Option<BTreeMap<String, String>>, mcap::McapError> {
    match summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "slipstream.run")
    {
        Some(index) => Ok(Some(mcap::read::metadata(bytes, index)?.metadata)),
        None => Ok(None),
    }
}

/// Reads the summary section and the manifest of a recording.
pub fn inspect(path: &Path) -> Result<Inspection, InspectError> {
    let (name, bytes) = read_recording(path)?;
    let format = |e: mcap::McapError| InspectError::Format {
        path: name.clone(),
        reason: e.to_string(),
    };
    let summary = mcap::Summary::read(&bytes)
        .map_err(format)?
        .ok_or_else(|| InspectError::NoSummary { path: name.clone() })?;
    let stats = summary.stats.clone().unwrap_or_default();
    let mut ids: Vec<_> = summary.channels.keys().copied().collect();
    ids.sort_unstable();
    let topics = ids
        .iter()
        .map(|id| {
            let channel = &summary.channels[id];
            let schema = channel
                .schema
                .as_ref()
                .map_or_else(String::new, |s| s.name.clone());
            (
                channel.topic.clone(),
                schema,
                stats.channel_message_counts.get(id).copied().unwrap_or(0),
            )
        })
        .collect();
    let manifest = manifest_in(&bytes, &summary).map_err(format)?;
    Ok(Inspection {
        topics,
        messages: stats.message_count,
        chunks: stats.chunk_count,
        span_ns: (stats.message_start_time, stats.message_end_time),
        manifest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_channel_definitions_follow_the_topic_order() {
        let topics: Vec<&str> = CHANNELS.iter().map(|c| c.topic).collect();
        assert_eq!(topics, TOPICS);
        assert_eq!(CHANNELS[5].schema_name, "rcl_interfaces/msg/Log");
        assert!(CHANNELS.iter().all(|c| !c.schema.is_empty()));
    }

    /// Every message as (topic, sequence, log time, publish time, bytes), and the chunks'
    /// compression, of a recording.
    /// (topic, sequence, log time, publish time, bytes).
    type Message = (String, u32, u64, u64, Vec<u8>);

    fn contents(path: &Path) -> (Vec<Message>, Vec<String>) {
        let bytes = std::fs::read(path).unwrap();
        let messages = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                let t = m.channel.topic.clone();
                (
                    t,
                    m.sequence,
                    m.log_time,
                    m.publish_time,
                    m.data.into_owned(),
                )
            })
            .collect();
        let chunks = mcap::read::LinearReader::new(&bytes)
            .unwrap()
            .filter_map(|r| match r.unwrap() {
                mcap::records::Record::Chunk { header, .. } => Some(header.compression),
                _ => None,
            })
            .collect();
        (messages, chunks)
    }

    #[test]
    fn compressing_at_the_finish_gives_the_records_compressing_inline_does() {
        let dir = std::env::temp_dir();
        let pid = std::process::id();
        let [inline, at_finish] = ["inline", "finish"]
            .map(|how| dir.join(format!("slipstream-recorder-{how}-{pid}.mcap")));
        let manifest: BTreeMap<String, String> =
            [("mode".to_owned(), "lockstep".to_owned())].into();
        for (path, compress) in [
            (&inline, Compress::Inline),
            (&at_finish, Compress::AtFinish),
        ] {
            let mut recorder =
                Recorder::create_with(path, &manifest, 7_000_000_000, compress).unwrap();
            for tick in 0..20_000u64 {
                let t_ns = tick * 1_000_000;
                let m = Measurement {
                    tick,
                    t_ns,
                    speed_mps: 80.0 - tick as f64 * 1e-3,
                    ..Measurement::default()
                };
                recorder.record(&m, t_ns, 5 + tick).unwrap();
                let t = Truth {
                    tick,
                    t_ns,
                    slip: (tick as f64).sin(),
                    ..Truth::default()
                };
                recorder.record(&t, t_ns, 6 + tick).unwrap();
            }
            let log = Log::new(
                9,
                9_000_000,
                slipstream_schemas::LogLevel::Warn,
                slipstream_schemas::Role::Plant,
                "late",
            );
            recorder.record_log(&log, 11).unwrap();
            assert_eq!(recorder.finish().unwrap(), [20_000, 20_000, 0, 0, 0, 1]);
        }
        let (expected, inline_chunks) = contents(&inline);
        let (got, finish_chunks) = contents(&at_finish);
        assert_eq!(got.len(), 40_001);
        assert!(got == expected, "the messages differ");
        assert!(
            inline_chunks.iter().all(|c| c == "zstd"),
            "{inline_chunks:?}"
        );
        assert!(
            !finish_chunks.is_empty() && finish_chunks.iter().all(|c| c == "zstd"),
            "{finish_chunks:?}"
        );
        let inspection = inspect(&at_finish).unwrap();
        assert_eq!(inspection.manifest.unwrap()["mode"], "lockstep");
        assert_eq!(inspection.topics, inspect(&inline).unwrap().topics);
        // Nothing is left beside it.
        let mut partial = at_finish.file_name().unwrap().to_owned();
        partial.push(".compressing");
        assert!(!at_finish.with_file_name(partial).exists());
        for path in [inline, at_finish] {
            std::fs::remove_file(path).unwrap();
        }
    }

    #[test]
    fn a_recording_reads_back_with_its_counts_and_manifest() {
        let path =
            std::env::temp_dir().join(format!("slipstream-recorder-{}.mcap", std::process::id()));
        let manifest: BTreeMap<String, String> = [("scenario".to_owned(), "d".to_owned())].into();
        let mut recorder = Recorder::create(&path, &manifest, 1_000_000_000_000).unwrap();
        for tick in 0..2500u64 {
            let m = Measurement {
                tick,
                t_ns: tick * 1_000_000,
                speed_mps: 80.0,
                ..Measurement::default()
            };
            recorder.record(&m, m.t_ns, 0).unwrap();
        }
        recorder
            .record_log(
                &Log::new(
                    3,
                    3_000_000,
                    slipstream_schemas::LogLevel::Info,
                    slipstream_schemas::Role::Plant,
                    "hello",
                ),
                0,
            )
            .unwrap();
        assert_eq!(recorder.finish().unwrap(), [2500, 0, 0, 0, 0, 1]);
        let inspection = inspect(&path).unwrap();
        assert_eq!(inspection.messages, 2501);
        assert_eq!(
            inspection.topics[0],
            (
                "/plant/measurement".to_owned(),
                "slipstream/msg/Measurement".to_owned(),
                2500
            )
        );
        assert_eq!(
            inspection.span_ns,
            (1_000_000_000_000, 1_000_000_000_000 + 2_499_000_000)
        );
        assert_eq!(inspection.manifest.unwrap()["scenario"], "d");

        // The raw bytes of a message are the sample's.
        let bytes = std::fs::read(&path).unwrap();
        let first = mcap::MessageStream::new(&bytes)
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        assert_eq!(Measurement::from_cdr(&first.data).unwrap().speed_mps, 80.0);

        // A file cut short has no summary, and says what to do.
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = inspect(&path).unwrap_err().to_string();
        assert!(
            err.contains("recover") || err.contains("not a readable MCAP"),
            "{err}"
        );
        std::fs::write(&path, b"not an mcap file at all").unwrap();
        assert!(matches!(
            inspect(&path),
            Err(InspectError::Format { .. }) | Err(InspectError::NoSummary { .. })
        ));
        std::fs::remove_file(&path).unwrap();
    }
}

/// What `slipstream recover` saved.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovery {
    pub messages: u64,
    pub metadata: usize,
    /// Why reading stopped before the end, if it did (the cut).
    pub stopped_at: Option<String>,
}

impl Recovery {
    /// What was saved from `input` to `output`, in one line for a person.
    pub fn text(&self, input: &Path, output: &Path) -> String {
        let why = self
            .stopped_at
            .as_ref()
            .map_or_else(String::new, |e| format!(" (reading stopped at: {e})"));
        format!(
            "{}: {} messages and {} metadata records saved to {}{why}\n",
            input.display(),
            self.messages,
            self.metadata,
            output.display()
        )
    }
}

/// Rewrites every readable message and metadata record of a damaged recording (a recorder
/// killed mid-run leaves no summary and perhaps half a chunk) into a valid, indexed file.
pub fn recover(input: &Path, output: &Path) -> Result<Recovery, InspectError> {
    let (name, bytes) = read_recording(input)?;
    let format = |e: mcap::McapError| InspectError::Format {
        path: name.clone(),
        reason: e.to_string(),
    };
    let options = mcap::read::Options::IgnoreEndMagic | mcap::read::Options::ValidateChunkCrcs;
    let file = File::create(output).map_err(|source| InspectError::Read {
        path: output.display().to_string(),
        source,
    })?;
    let write_options = write_options(concat!("slipstream-recover ", env!("CARGO_PKG_VERSION")));
    let mut writer = write_options.create(BufWriter::new(file)).map_err(format)?;

    let mut metadata = 0;
    for record in mcap::read::LinearReader::new_with_options(&bytes, options).map_err(format)? {
        match record {
            Ok(mcap::records::Record::Metadata(m)) => {
                writer.write_metadata(&m).map_err(format)?;
                metadata += 1;
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let mut messages = 0;
    let mut stopped_at = None;
    for message in mcap::MessageStream::new_with_options(&bytes, options).map_err(format)? {
        match message {
            Ok(message) => {
                writer.write(&message).map_err(format)?;
                messages += 1;
            }
            Err(e) => {
                stopped_at = Some(e.to_string());
                break;
            }
        }
    }
    writer.finish().map_err(format)?;
    Ok(Recovery {
        messages,
        metadata,
        stopped_at,
    })
}
