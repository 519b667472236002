//! TensorBoard event files: scalars and PNG images that `tensorboard
//! --logdir` (and any reader of TensorFlow's event format) shows.
//!
//! An event file is a sequence of TFRecord records, each
//!
//! ```text
//! u64 length (little-endian) · u32 masked CRC-32C of the length bytes · data · u32 masked CRC-32C of the data
//! ```
//!
//! with `masked(c) = ((c >> 15) | (c << 17)) + 0xa282_ead8` (TensorFlow's
//! `tensorflow/core/lib/hash/crc32c.h`), whose data is one serialised
//! `tensorflow.Event` protobuf. The first event names the file version
//! (`brain.Event:2`); each later one holds a `Summary` of tagged values.
//! The messages below are the subset of TensorFlow's `event.proto` and
//! `summary.proto` that scalars and images need, with those files' field
//! numbers. TensorBoard only reads files whose name contains `tfevents`, so
//! a writer names its file `events.out.tfevents.<unix seconds>.<host>.<pid>`;
//! a resumed run starts a new file beside the old ones and TensorBoard
//! merges them by step.
//!
//! Written here rather than taken from a crate: the Rust TensorBoard writers
//! on crates.io are unmaintained (`tensorboard-rs`, last released in 2022,
//! whose repository says it is no longer active) or write scalars only
//! (`syntaxdot-summary`), and the format is small: this module and the
//! `crc32c` crate are all it takes.

use std::fs;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message;

use crate::error::{LearnerError, Result};
use crate::store::AppendFile;

/// `tensorflow.Event`.
#[derive(Clone, PartialEq, Message)]
pub struct Event {
    /// Seconds since the Unix epoch when the event was written.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// Training step the event belongs to.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// The file version, in the first event only (the `what` oneof's
    /// `file_version` arm).
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    /// Tagged values (the `what` oneof's `summary` arm).
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, Message)]
pub struct Summary {
    /// The values.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`: a tag and a scalar or an image (its `value`
/// oneof; one is set).
#[derive(Clone, PartialEq, Message)]
pub struct SummaryValue {
    /// The series the value belongs to, e.g. `losses/approx_kl`.
    #[prost(string, tag = "1")]
    pub tag: String,
    /// A scalar.
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
    /// An image.
    #[prost(message, optional, tag = "4")]
    pub image: Option<SummaryImage>,
}

/// `tensorflow.Summary.Image`: an encoded PNG.
#[derive(Clone, PartialEq, Message)]
pub struct SummaryImage {
    /// Height, pixels.
    #[prost(int32, tag = "1")]
    pub height: i32,
    /// Width, pixels.
    #[prost(int32, tag = "2")]
    pub width: i32,
    /// Channels: 3 for RGB.
    #[prost(int32, tag = "3")]
    pub colorspace: i32,
    /// The PNG file's bytes.
    #[prost(bytes = "vec", tag = "4")]
    pub encoded_image_string: Vec<u8>,
}

/// The file version TensorBoard expects in the first event.
pub const FILE_VERSION: &str = "brain.Event:2";

/// TFRecord's CRC mask.
fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    (crc.rotate_right(15)).wrapping_add(0xa282_ead8)
}

/// `data` framed as one TFRecord record.
pub fn frame(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

/// The records of an event file, each checked against its two CRCs; an
/// error names the first record that is cut short or corrupt.
pub fn read_records(bytes: &[u8]) -> std::result::Result<Vec<&[u8]>, String> {
    let mut records = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let n = records.len();
        let header = bytes.get(at..at + 12).ok_or(format!("record {n}: truncated header"))?;
        let (len_bytes, len_crc) = header.split_at(8);
        if masked_crc(len_bytes).to_le_bytes() != len_crc {
            return Err(format!("record {n}: length CRC mismatch"));
        }
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes")) as usize;
        let end = at.checked_add(12 + len + 4).filter(|&e| e <= bytes.len()).ok_or(format!("record {n}: truncated"))?;
        let data = &bytes[at + 12..at + 12 + len];
        if masked_crc(data).to_le_bytes() != bytes[end - 4..end] {
            return Err(format!("record {n}: data CRC mismatch"));
        }
        records.push(data);
        at = end;
    }
    Ok(records)
}

/// Seconds since the Unix epoch.
fn now_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// This machine's name, for the file name (as TensorFlow writers do).
fn host_name() -> String {
    let raw = fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "localhost".into());
    let name: String = raw.trim().chars().filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '.').collect();
    if name.is_empty() { "localhost".into() } else { name }
}

/// Appends events to one new event file. A write that fails (a full disk)
/// leaves no torn record: its event stays queued and goes out, in order,
/// with the next write or [`EventWriter::flush`] (see
/// [`crate::store::AppendFile`]).
#[derive(Debug)]
pub struct EventWriter {
    /// The event file.
    file: AppendFile,
}

impl EventWriter {
    /// Creates `dir` if needed and a new event file in it, and writes the
    /// file-version event.
    pub fn create(dir: &Path) -> Result<EventWriter> {
        fs::create_dir_all(dir).map_err(LearnerError::io("cannot create", dir))?;
        let now = now_s();
        let name = format!("events.out.tfevents.{}.{}.{}", now as u64, host_name(), std::process::id());
        let mut writer = EventWriter { file: AppendFile::open(&dir.join(name), true)? };
        writer.write(&Event { wall_time: now, step: 0, file_version: Some(FILE_VERSION.into()), summary: None })?;
        Ok(writer)
    }

    /// The event file's path.
    pub fn path(&self) -> &Path {
        self.file.path()
    }

    /// Writes one event (and any still queued) to the OS, so TensorBoard
    /// sees it while the run goes on.
    fn write(&mut self, event: &Event) -> Result<()> {
        self.file.queue(&frame(&event.encode_to_vec()));
        self.file.flush()
    }

    /// Writes the events still queued after a failed write.
    pub fn flush(&mut self) -> Result<()> {
        self.file.flush()
    }

    /// Queues `values` (tag, value) at `step` as one event, written by the
    /// next write or [`EventWriter::flush`].
    pub fn queue_scalars(&mut self, step: u64, values: &[(&str, f64)]) {
        let value = values
            .iter()
            .map(|&(tag, v)| SummaryValue { tag: tag.to_owned(), simple_value: Some(v as f32), image: None })
            .collect();
        let event =
            Event { wall_time: now_s(), step: step as i64, file_version: None, summary: Some(Summary { value }) };
        self.file.queue(&frame(&event.encode_to_vec()));
    }

    /// Writes `values` (tag, value) at `step` as one event; non-finite
    /// values are written too (TensorBoard shows them as NaN/∞).
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> Result<()> {
        self.queue_scalars(step, values);
        self.file.flush()
    }

    /// Writes a PNG image of `width × height` pixels under `tag` at `step`.
    pub fn image(&mut self, step: u64, tag: &str, png: &[u8], width: u32, height: u32) -> Result<()> {
        let image = SummaryImage {
            height: height as i32,
            width: width as i32,
            colorspace: 3,
            encoded_image_string: png.to_vec(),
        };
        let value = vec![SummaryValue { tag: tag.to_owned(), simple_value: None, image: Some(image) }];
        self.write(&Event {
            wall_time: now_s(),
            step: step as i64,
            file_version: None,
            summary: Some(Summary { value }),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scratch::Scratch;

    #[test]
    fn crc32c_matches_known_values() {
        // CRC-32C check values (RFC 3720, appendix B.4: 32 bytes of zeros;
        // and the usual "123456789"). The mask itself is checked end to end:
        // TensorBoard's reader verifies both CRCs of every record it reads.
        assert_eq!(crc32c::crc32c(&[0u8; 32]), 0x8a91_36aa);
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    }

    #[test]
    fn records_round_trip_and_corruption_is_caught() {
        let mut file = frame(b"first");
        file.extend(frame(b""));
        file.extend(frame(&[7u8; 300]));
        let records = read_records(&file).expect("valid");
        assert_eq!(records, [&b"first"[..], &b""[..], &[7u8; 300][..]]);
        for k in [0, 9, 13, file.len() - 1] {
            let mut bad = file.clone();
            bad[k] ^= 1;
            assert!(read_records(&bad).is_err(), "flip at {k} unnoticed");
        }
        assert!(read_records(&file[..file.len() - 2]).is_err());
    }

    #[test]
    fn a_writer_writes_the_version_then_scalars_and_images() {
        let dir = Scratch::new("tensorboard");
        let mut w = EventWriter::create(&dir).expect("create");
        w.scalars(1000, &[("losses/approx_kl", 0.25), ("charts/SPS", 1.5e5)]).expect("scalars");
        w.image(1000, "eval/figure", b"\x89PNG fake", 4, 3).expect("image");
        let path = w.path().to_path_buf();
        drop(w);
        assert!(path.file_name().expect("name").to_string_lossy().starts_with("events.out.tfevents."));
        let bytes = fs::read(&path).expect("read");
        let events: Vec<Event> =
            read_records(&bytes).expect("valid").iter().map(|r| Event::decode(*r).expect("event")).collect();
        assert_eq!(events.len(), 3);
        assert_eq!(events[0].file_version.as_deref(), Some(FILE_VERSION));
        let s = events[1].summary.as_ref().expect("summary");
        assert_eq!(
            (events[1].step, s.value[0].tag.as_str(), s.value[0].simple_value),
            (1000, "losses/approx_kl", Some(0.25))
        );
        let img = events[2].summary.as_ref().expect("summary").value[0].image.as_ref().expect("image");
        assert_eq!((img.width, img.height, img.encoded_image_string.as_slice()), (4, 3, &b"\x89PNG fake"[..]));
    }
}
