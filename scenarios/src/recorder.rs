//! MCAP recording. One file per run, chunked, the chunks uncompressed by default or LZ4 or
//! zstd ([`ChunkCompression`]); a chunk is closed every few seconds of simulated time so a
//! killed process loses at most that much.
//!
//! Every channel has a real schema ([`Schema`]): Foxglove's well-known schemas as protobuf
//! (the `foxglove` crate's types and their descriptor sets, so Foxglove opens the file with
//! no plugin), the project's own messages as JSON with a JSON Schema generated from the
//! Rust type (`schemars`), and the raw MAVLink 2 frames as they crossed each link (message
//! encoding `mavlink2`, no schema: the payload is the frame's bytes). What each topic holds
//! is in `assets/schemas/README.md`; [`crate::recording`] decides what goes where.

use anyhow::Context;
use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// A channel's schema: its name, encoding and bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schema {
    /// "foxglove.LaserScan", "sartwin.ImuSample".
    pub name: String,
    /// "protobuf" (a FileDescriptorSet) or "jsonschema".
    pub encoding: &'static str,
    /// The schema's bytes.
    pub data: Cow<'static, [u8]>,
}

impl Schema {
    /// The protobuf schema of a Foxglove well-known type.
    pub fn foxglove<T: foxglove::Encode>() -> Schema {
        let s = T::get_schema().unwrap_or_else(|| foxglove::Schema::new("", "", Vec::new()));
        Schema { name: s.name, encoding: "protobuf", data: s.data }
    }

    /// The JSON Schema of one of our JSON message types, titled `name`.
    pub fn json<T: schemars::JsonSchema>(name: &str) -> Schema {
        let mut schema = schemars::schema_for!(T);
        schema.insert("title".into(), serde_json::Value::String(name.into()));
        let data = serde_json::to_vec(&schema).unwrap_or_default();
        Schema { name: name.into(), encoding: "jsonschema", data: data.into() }
    }
}

/// One channel: its topic, its schema (none for raw MAVLink bytes) and its message encoding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelDef {
    /// Topic.
    pub topic: String,
    /// Schema.
    pub schema: Option<Schema>,
    /// "protobuf", "json" or "mavlink2".
    pub message_encoding: &'static str,
}

impl ChannelDef {
    /// A Foxglove protobuf channel.
    pub fn foxglove<T: foxglove::Encode>(topic: &str) -> ChannelDef {
        ChannelDef { topic: topic.into(), schema: Some(Schema::foxglove::<T>()), message_encoding: "protobuf" }
    }
    /// One of our JSON channels.
    pub fn json<T: schemars::JsonSchema>(topic: &str, schema_name: &str) -> ChannelDef {
        ChannelDef { topic: topic.into(), schema: Some(Schema::json::<T>(schema_name)), message_encoding: "json" }
    }
    /// Raw MAVLink 2 frames.
    pub fn mavlink(topic: &str) -> ChannelDef {
        ChannelDef { topic: topic.into(), schema: None, message_encoding: "mavlink2" }
    }
}

/// How a recording's chunks are compressed. Every MCAP reader takes all three (Foxglove, the
/// `mcap` CLI, the Python `mcap` reader); they differ in cost and size. On the hall flight
/// with every sensor on (~1 MB of messages a simulated second, two thirds of it laser scans:
/// Foxglove's LaserScan carries float64 ranges), measured with callgrind on 2026-12-16
/// against zstd:
///
/// | | instructions | file |
/// |---|---|---|
/// | `none` (default) | 0.66x (1.87 G) | 2.65x (1.01 MB a simulated second) |
/// | `lz4` | 0.85x | 1.54x |
/// | `zstd` (level 1) | 1 (2.82 G) | 1 (0.38 MB a simulated second) |
///
/// Real-time factors per compression are in `BENCHMARKS.md` (`sartwin bench --scenario
/// hall`).
///
/// Uncompressed is the default because what this tool is run for (scenarios in CI, sweeps
/// over filter noise) wants throughput more than disk: the sensor suite's target is 100x
/// real time on one core, which compressing costs, and ROS 2's `ros2 bag` makes the same
/// call, writing MCAP uncompressed unless asked. `--compression zstd` is for archiving, and
/// `mcap compress` (the `mcap` CLI) turns any file into zstd later, message for message.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum ChunkCompression {
    /// LZ4 frames.
    Lz4,
    /// Zstandard, level 1: the smallest files, the slowest.
    Zstd,
    /// Uncompressed chunks: the fastest, the largest files.
    #[default]
    None,
}

impl ChunkCompression {
    /// How a person says it: "lz4", "zstd", "uncompressed".
    pub fn label(self) -> &'static str {
        if self == ChunkCompression::None { "uncompressed" } else { self.name() }
    }
    /// The MCAP chunk `compression` field's value ("" for none).
    pub fn name(self) -> &'static str {
        match self {
            ChunkCompression::Lz4 => "lz4",
            ChunkCompression::Zstd => "zstd",
            ChunkCompression::None => "",
        }
    }
    fn mcap(self) -> Option<Compression> {
        match self {
            ChunkCompression::Lz4 => Some(Compression::Lz4),
            ChunkCompression::Zstd => Some(Compression::Zstd),
            ChunkCompression::None => None,
        }
    }
}

/// The recorder.
pub struct Recorder {
    writer: Writer<BufWriter<File>>,
    /// The file (named in every error: a full disk says which file).
    path: std::path::PathBuf,
    channels: BTreeMap<String, u16>,
    seq: BTreeMap<u16, u32>,
    scratch: Vec<u8>,
    /// Messages written.
    pub messages: u64,
}

impl Recorder {
    /// Creates `path` with `channels`, its chunks compressed as `compression` says.
    pub fn create(path: &Path, channels: &[ChannelDef], compression: ChunkCompression) -> anyhow::Result<Recorder> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let opts = WriteOptions::new()
            .compression(compression.mcap())
            .compression_threads(0)
            .compression_level(1)
            .chunk_size(Some(1024 * 1024))
            .profile("")
            .library("sartwin");
        let writing = || format!("writing {}", path.display());
        let mut writer = opts.create(BufWriter::new(file)).with_context(writing)?;
        let mut ids = BTreeMap::new();
        let mut schemas: BTreeMap<String, u16> = BTreeMap::new();
        for c in channels {
            let schema_id = match &c.schema {
                Some(s) => match schemas.get(&s.name) {
                    Some(&id) => id,
                    None => {
                        let id = writer.add_schema(&s.name, s.encoding, &s.data).with_context(writing)?;
                        schemas.insert(s.name.clone(), id);
                        id
                    }
                },
                None => 0,
            };
            let id =
                writer.add_channel(schema_id, &c.topic, c.message_encoding, &BTreeMap::new()).with_context(writing)?;
            ids.insert(c.topic.clone(), id);
        }
        Ok(Recorder {
            writer,
            path: path.to_path_buf(),
            channels: ids,
            seq: BTreeMap::new(),
            scratch: Vec::with_capacity(16 * 1024),
            messages: 0,
        })
    }

    /// Writes an MCAP metadata record (`name`, string pairs).
    pub fn metadata(&mut self, name: &str, pairs: BTreeMap<String, String>) -> anyhow::Result<()> {
        let m = mcap::records::Metadata { name: name.into(), metadata: pairs };
        self.writer.write_metadata(&m).with_context(|| format!("writing {}", self.path.display()))
    }

    /// Writes raw bytes on a topic at `log_time_ns`.
    pub fn write_bytes(&mut self, topic: &str, log_time_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        let Some(&channel_id) = self.channels.get(topic) else { anyhow::bail!("no channel {topic}") };
        let seq = self.seq.entry(channel_id).or_insert(0);
        *seq += 1;
        self.writer
            .write_to_known_channel(
                &MessageHeader { channel_id, sequence: *seq, log_time: log_time_ns, publish_time: log_time_ns },
                data,
            )
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.messages += 1;
        Ok(())
    }

    /// Writes a JSON-serialisable value on a topic.
    pub fn write_json<T: Serialize>(&mut self, topic: &str, log_time_ns: u64, value: &T) -> anyhow::Result<()> {
        let mut buf = std::mem::take(&mut self.scratch);
        buf.clear();
        serde_json::to_writer(&mut buf, value)?;
        let r = self.write_bytes(topic, log_time_ns, &buf);
        self.scratch = buf;
        r
    }

    /// Writes a Foxglove protobuf message on a topic.
    pub fn write_proto<T: foxglove::Encode>(&mut self, topic: &str, log_time_ns: u64, msg: &T) -> anyhow::Result<()> {
        let mut buf = std::mem::take(&mut self.scratch);
        buf.clear();
        if let Some(n) = msg.encoded_len() {
            buf.reserve(n);
        }
        msg.encode(&mut buf).map_err(|e| anyhow::anyhow!("encoding a message for {topic}: {e}"))?;
        let r = self.write_bytes(topic, log_time_ns, &buf);
        self.scratch = buf;
        r
    }

    /// Closes the current chunk and flushes it to disk.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.writer.flush().with_context(|| format!("writing {}", self.path.display()))
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish().with_context(|| format!("finishing {}", self.path.display()))?;
        // The BufWriter's last bytes: an error here (a full disk) must not pass unseen.
        let file = self.writer.into_inner().into_inner().map_err(|e| e.into_error());
        file.map(drop).with_context(|| format!("finishing {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_schemas_are_titled_json_and_describe_their_fields() {
        let s = Schema::json::<msgs::sensors::ImuSample>("sartwin.ImuSample");
        assert_eq!((s.name.as_str(), s.encoding), ("sartwin.ImuSample", "jsonschema"));
        let v: serde_json::Value = serde_json::from_slice(&s.data).expect("valid JSON");
        assert_eq!(v["title"], "sartwin.ImuSample");
        assert_eq!(v["properties"]["dt_s"]["type"], "number");
        assert_eq!(v["properties"]["time"]["$ref"], "#/$defs/SimTime");
        assert_eq!(v["$defs"]["SimTime"]["type"], "integer");
        assert_eq!(v["properties"]["gyro_rad_s"]["type"], "array");
    }

    #[test]
    fn foxglove_schemas_are_protobuf_descriptor_sets() {
        let s = Schema::foxglove::<foxglove::schemas::LaserScan>();
        assert_eq!((s.name.as_str(), s.encoding), ("foxglove.LaserScan", "protobuf"));
        assert!(s.data.len() > 100);
    }
}
