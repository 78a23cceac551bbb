//! The lockstep recorder's file while the run goes on: an unchunked MCAP file whose message
//! records are appended by hand (docs/recording.md#what-recording-costs-the-loop).
//!
//! In lockstep the loop keeps both cores busy and whatever the recorder spends comes off it. The
//! MCAP crate's writer takes each message through several layers of small writes (the record's
//! fields one by one, a CRC and a byte count at each layer); a Message record is 31 bytes of
//! fixed fields before its data, so the recorder lays them out itself into a buffer that goes to
//! the file in large writes. The opening records (header, schemas, channels, metadata) are the
//! crate's; only Message records and the three closing records are written here. The finished
//! file is rewritten by the crate with zstd chunks (`compress_finished`), and a killed
//! recorder's file is an unfinished unchunked MCAP that `recover` reads as it reads any other.

use mcap::records::{op, MessageHeader};
use std::fs::File;
use std::io::{BufWriter, Write};

/// The buffer goes to the file when it holds this much (it stays in the core's cache: a
/// larger one measured slower), or when the recorder's period asks.
const FLUSH_BYTES: usize = 64 << 10;

/// A Message record's fixed fields after its opcode and length: channel id (u16), sequence
/// (u32), log time and publish time (u64 each).
const MESSAGE_FIELDS_BYTES: u64 = 2 + 4 + 8 + 8;

/// Appends one MCAP Message record to `buf`: opcode, content length, the header's fields and
/// the data, little-endian, as the MCAP specification lays them out.
pub(crate) fn append_message(buf: &mut Vec<u8>, header: &MessageHeader, data: &[u8]) {
    buf.push(op::MESSAGE);
    buf.extend_from_slice(&(MESSAGE_FIELDS_BYTES + data.len() as u64).to_le_bytes());
    buf.extend_from_slice(&header.channel_id.to_le_bytes());
    buf.extend_from_slice(&header.sequence.to_le_bytes());
    buf.extend_from_slice(&header.log_time.to_le_bytes());
    buf.extend_from_slice(&header.publish_time.to_le_bytes());
    buf.extend_from_slice(data);
}

/// The closing records of a file with no summary section: Data End (no data-section CRC),
/// Footer (no summary, no summary offsets, no CRC) and the magic.
fn append_closing(buf: &mut Vec<u8>) {
    buf.push(op::DATA_END);
    buf.extend_from_slice(&4u64.to_le_bytes());
    buf.extend_from_slice(&0u32.to_le_bytes());
    buf.push(op::FOOTER);
    buf.extend_from_slice(&20u64.to_le_bytes());
    buf.extend_from_slice(&[0; 20]);
    buf.extend_from_slice(mcap::MAGIC);
}

/// Message records on their way to the file.
pub(crate) struct Spool {
    file: File,
    buf: Vec<u8>,
}

impl Spool {
    /// Takes over the file of a writer that has written the opening records (made with
    /// `use_chunks(false)`, and given no message).
    pub(crate) fn after(writer: mcap::Writer<BufWriter<File>>) -> std::io::Result<Self> {
        let file = writer
            .into_inner()
            .into_inner()
            .map_err(|e| e.into_error())?;
        Ok(Self {
            file,
            buf: Vec::with_capacity(FLUSH_BYTES + 1024),
        })
    }

    pub(crate) fn push(&mut self, header: &MessageHeader, data: &[u8]) -> std::io::Result<()> {
        append_message(&mut self.buf, header, data);
        if self.buf.len() >= FLUSH_BYTES {
            self.flush()?;
        }
        Ok(())
    }

    /// Hands what is buffered to the file (the operating system's: a killed process loses
    /// nothing written).
    pub(crate) fn flush(&mut self) -> std::io::Result<()> {
        self.file.write_all(&self.buf)?;
        self.buf.clear();
        Ok(())
    }

    /// Writes what is buffered and the closing records.
    pub(crate) fn finish(mut self) -> std::io::Result<()> {
        append_closing(&mut self.buf);
        self.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;
    use std::io::Cursor;

    fn header(k: u32) -> MessageHeader {
        MessageHeader {
            channel_id: 1,
            sequence: k,
            log_time: 1_000_000_000 + u64::from(k),
            publish_time: 7 * u64::from(k) + 3,
        }
    }

    /// The crate's own unchunked writer, given the same messages.
    fn crate_file(messages: &[(MessageHeader, Vec<u8>)]) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        {
            let mut writer = mcap::WriteOptions::new()
                .use_chunks(false)
                .emit_summary_records(false)
                .emit_summary_offsets(false)
                .calculate_data_section_crc(false)
                .create(&mut out)
                .unwrap();
            let schema = writer.add_schema("s", "ros2msg", b"float64 x").unwrap();
            let channel = writer
                .add_channel(schema, "/t", "cdr", &BTreeMap::new())
                .unwrap();
            assert_eq!(channel, 1);
            for (h, data) in messages {
                writer.write_to_known_channel(h, data).unwrap();
            }
            writer.finish().unwrap();
        }
        out.into_inner()
    }

    #[test]
    fn a_message_record_is_laid_out_as_the_mcap_crate_writes_it() {
        let messages: Vec<_> = (0..3u32)
            .map(|k| (header(k), vec![0, 1, 0, 0, k as u8, 0xAB, 0xCD, 0xEF]))
            .collect();
        let reference = crate_file(&messages);
        let mut ours = Vec::new();
        for (h, data) in &messages {
            append_message(&mut ours, h, data);
        }
        // The crate's three records, one after the other, are ours byte for byte.
        let at = reference
            .windows(ours.len())
            .position(|w| w == ours.as_slice());
        assert!(at.is_some(), "our records are not the crate's");
        // A record the crate did not write is not found there.
        let mut other = Vec::new();
        append_message(&mut other, &header(9), &messages[0].1);
        assert!(!reference
            .windows(other.len())
            .any(|w| w == other.as_slice()));
    }

    #[test]
    fn a_spooled_file_reads_back_with_the_crate_finished_or_cut() {
        let path =
            std::env::temp_dir().join(format!("slipstream-spool-{}.mcap", std::process::id()));
        let mut writer = mcap::WriteOptions::new()
            .use_chunks(false)
            .create(BufWriter::new(File::create(&path).unwrap()))
            .unwrap();
        let schema = writer.add_schema("s", "ros2msg", b"float64 x").unwrap();
        writer
            .add_channel(schema, "/t", "cdr", &BTreeMap::new())
            .unwrap();
        let mut spool = Spool::after(writer).unwrap();
        // More than one flush's worth.
        let n = 5_000u32;
        for k in 0..n {
            spool.push(&header(k), &k.to_le_bytes().repeat(8)).unwrap();
        }
        spool.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let read: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(read.len(), n as usize);
        for (k, m) in read.iter().enumerate() {
            let k = k as u32;
            assert_eq!((m.sequence, m.log_time), (k, 1_000_000_000 + u64::from(k)));
            assert_eq!(m.publish_time, 7 * u64::from(k) + 3);
            assert_eq!(m.data.as_ref(), k.to_le_bytes().repeat(8).as_slice());
            assert_eq!(m.channel.topic, "/t");
        }
        // Cut inside a record, as a killed recorder may leave it: what comes before is read.
        let cut = &bytes[..bytes.len() - 100];
        let options = mcap::read::Options::IgnoreEndMagic.into();
        let before: Vec<_> = mcap::MessageStream::new_with_options(cut, options)
            .unwrap()
            .take_while(|m| m.is_ok())
            .collect();
        assert!(before.len() > n as usize - 4 && before.len() < n as usize);
        std::fs::remove_file(&path).unwrap();
    }
}
