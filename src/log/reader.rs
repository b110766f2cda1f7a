//! [`LogReader`]: an MCAP sensor log (ours or any producer's with the docs/formats.md topics and
//! types) → [`Measurement`]s.
//!
//! The file is memory-mapped; chunks are decompressed one at a time, so memory stays bounded
//! by a chunk (a few, when chunks overlap in time) however large the log.
//!
//! Two orders:
//! - [`LogReader::messages`]: file order, by a linear scan. Works on any log, including one
//!   cut short (a recorder that lost power): every message before the damage is yielded, then
//!   one error.
//! - [`LogReader::messages_by_log_time`]: sorted by MCAP log_time (ties in file order), through
//!   the chunk index in the summary (the `mcap` crate's indexed reader). Needs a finished file;
//!   on one without an index it returns an error at once, so the caller can fall back.
//!
//! Rejections never stop the read. A message on an unknown topic, or on a known topic with
//! another type or encoding, is skipped (logged once per topic, counted per message). A message
//! that does not decode is counted and logged with its topic and log_time. Dropped LiDAR points
//! are counted by reason. All counts are in [`ReadStats`].

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, anyhow, bail};
use mcap::sans_io::indexed_reader::{
    IndexedReadEvent, IndexedReader, IndexedReaderOptions, ReadOrder,
};
use mcap::sans_io::{LinearReaderOptions, MessageReadEvent, MessageReader};
use memmap2::Mmap;

use super::cdr::CdrError;
use super::pointcloud::{self, CloudRejections};
use super::{msgs, schema, topic};
use crate::sensors::{Measurement, TimeNs};

/// Bigger chunks or records than this are treated as corruption rather than allocated. Our
/// largest message, an OS1-128 sweep at 2048 columns, is 6.3 MB; chunks are ~1 MiB.
const RECORD_LENGTH_LIMIT: usize = 256 << 20;
/// Decode failures logged at warn level per topic; the rest at debug (all are counted).
const WARNINGS_PER_TOPIC: u64 = 20;

/// One measurement with the time the recorder received it (MCAP log_time).
#[derive(Clone, Debug, PartialEq)]
pub struct LogMessage {
    pub log_time: TimeNs,
    pub measurement: Measurement,
}

/// What happened to the messages of one topic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TopicStats {
    pub decoded: u64,
    /// Did not decode (counted and logged).
    pub failed: u64,
    /// Unknown topic, or known topic with an unexpected type or encoding.
    pub skipped: u64,
}

#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ReadStats {
    pub topics: BTreeMap<String, TopicStats>,
    /// LiDAR points dropped while decoding, summed over all scans.
    pub points: CloudRejections,
}

/// Contents of a log without decoding it.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LogSummary {
    /// Message count and schema name per topic.
    pub topics: BTreeMap<String, TopicSummary>,
    pub message_count: u64,
    /// Earliest and latest log_time.
    pub start: Option<TimeNs>,
    pub end: Option<TimeNs>,
    /// True if it came from the file's summary section; false if the file had none (cut
    /// short) and was scanned.
    pub from_index: bool,
}

#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TopicSummary {
    pub schema_name: String,
    pub messages: u64,
}

pub struct LogReader {
    path: PathBuf,
    mmap: Mmap,
}

impl LogReader {
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path)
            .with_context(|| format!("cannot open sensor log {}", path.display()))?;
        // SAFETY: the map is read-only; a log must not be truncated by another process while
        // it is read (the same contract as every mmap-based MCAP reader).
        let mmap = unsafe { Mmap::map(&file) }
            .with_context(|| format!("cannot map sensor log {}", path.display()))?;
        if !mmap.starts_with(mcap::MAGIC) {
            bail!(
                "{} is not an MCAP file (it does not start with the MCAP magic bytes)",
                path.display()
            );
        }
        Ok(Self {
            path: path.to_path_buf(),
            mmap,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Measurements in file order.
    pub fn messages(&self) -> Result<Messages<'_>> {
        Ok(Messages {
            source: Source::Linear {
                reader: linear_reader(),
                rest: &self.mmap,
            },
            decoder: Decoder::default(),
            path: &self.path,
            seen: 0,
            done: false,
        })
    }

    /// Whether the log is a daemon recording in the order the estimator consumed it (its
    /// channels say so, `LogWriter::recording`): a replay then feeds it in file order. Read from
    /// the first message's channel, so a recording cut short says it too.
    pub fn in_consumption_order(&self) -> bool {
        let mut reader = linear_reader();
        let mut rest: &[u8] = &self.mmap;
        matches!(
            next_linear(&mut reader, &mut rest),
            Some(Ok(m)) if m.channel.metadata.get(super::writer::ORDER_KEY).map(String::as_str)
                == Some(super::writer::ORDER_CONSUMED)
        )
    }

    /// Measurements sorted by log_time, through the file's chunk index. An error (at once) if
    /// the file has no summary, e.g. because it was cut short.
    pub fn messages_by_log_time(&self) -> Result<Messages<'_>> {
        let summary = self.read_index()?;
        let expected = summary.stats.as_ref().map(|s| s.message_count);
        let reader = IndexedReader::new_with_options(
            &summary,
            IndexedReaderOptions::new()
                .with_order(ReadOrder::LogTime)
                .with_record_length_limit(RECORD_LENGTH_LIMIT),
        )
        .with_context(|| format!("cannot use the index of {}", self.path.display()))?;
        Ok(Messages {
            source: Source::Indexed {
                reader,
                channels: summary.channels,
                file: &self.mmap,
                expected,
            },
            decoder: Decoder::default(),
            path: &self.path,
            seen: 0,
            done: false,
        })
    }

    fn read_index(&self) -> Result<mcap::Summary> {
        let summary = mcap::Summary::read(&self.mmap)
            .with_context(|| format!("cannot read the summary of {}", self.path.display()))?;
        match summary {
            Some(s) if !s.chunk_indexes.is_empty() || s.stats.is_some() => Ok(s),
            _ => bail!(
                "{} has no index (cut short, or written without one); read it in file order",
                self.path.display()
            ),
        }
    }

    /// Counts per topic and the log_time range: from the summary section if the file has one
    /// (instant), else by scanning every message (and then an error if the file is damaged).
    pub fn summary(&self) -> Result<LogSummary> {
        if let Ok(Some(s)) = mcap::Summary::read(&self.mmap)
            && let Some(stats) = &s.stats
        {
            let mut out = LogSummary {
                message_count: stats.message_count,
                from_index: true,
                ..Default::default()
            };
            if stats.message_count > 0 {
                out.start = i64::try_from(stats.message_start_time).ok();
                out.end = i64::try_from(stats.message_end_time).ok();
            }
            for (id, count) in &stats.channel_message_counts {
                if let Some(ch) = s.channels.get(id) {
                    add_topic(&mut out, ch, *count);
                }
            }
            return Ok(out);
        }
        let mut out = LogSummary::default();
        let mut reader = linear_reader();
        let mut rest: &[u8] = &self.mmap;
        while let Some(event) = next_linear(&mut reader, &mut rest) {
            let msg = event.with_context(|| {
                format!(
                    "{} is damaged after {} messages",
                    self.path.display(),
                    out.message_count
                )
            })?;
            add_topic(&mut out, &msg.channel, 1);
            out.message_count += 1;
            let t = i64::try_from(msg.log_time).ok();
            out.start = out.start.min(t).or(t);
            out.end = out.end.max(t);
        }
        Ok(out)
    }
}

/// The `mcap` crate's streaming reader with a limit on record and chunk sizes: without it a
/// corrupt chunk header makes it allocate what the header claims (found by tests/log_fuzz.rs).
fn linear_reader() -> MessageReader {
    MessageReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(RECORD_LENGTH_LIMIT)
            .with_validate_chunk_crcs(true),
    )
}

/// Feeds `reader` from the mapped file until it yields the next message.
fn next_linear(
    reader: &mut MessageReader,
    rest: &mut &[u8],
) -> Option<mcap::McapResult<mcap::Message<'static>>> {
    loop {
        match reader.next_event()? {
            Err(e) => return Some(Err(e)),
            Ok(MessageReadEvent::Message(m)) => return Some(Ok(m)),
            Ok(MessageReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                *rest = &rest[n..];
            }
        }
    }
}

fn add_topic(out: &mut LogSummary, ch: &mcap::Channel, count: u64) {
    let entry = out.topics.entry(ch.topic.clone()).or_default();
    entry.messages += count;
    if let Some(schema) = &ch.schema {
        entry.schema_name = schema.name.clone();
    }
}

enum Source<'a> {
    Linear {
        reader: MessageReader,
        /// The part of the mapped file not yet handed to `reader`.
        rest: &'a [u8],
    },
    Indexed {
        reader: IndexedReader,
        channels: HashMap<u16, Arc<mcap::Channel<'static>>>,
        file: &'a [u8],
        /// Message count of the statistics record, to notice messages the index does not cover.
        expected: Option<u64>,
    },
}

/// Iterator of [`LogMessage`]s. Yields `Err` once, then ends, if the file is damaged.
pub struct Messages<'a> {
    source: Source<'a>,
    decoder: Decoder,
    path: &'a Path,
    /// Raw messages seen, decoded or not.
    seen: u64,
    done: bool,
}

impl Messages<'_> {
    /// Counts so far (complete once the iterator has ended).
    pub fn stats(&self) -> &ReadStats {
        &self.decoder.stats
    }

    fn damaged(&self, e: impl Into<anyhow::Error>) -> anyhow::Error {
        e.into().context(format!(
            "sensor log {} is damaged after {} messages",
            self.path.display(),
            self.seen
        ))
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<LogMessage>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            let step = match &mut self.source {
                Source::Linear { reader, rest } => match next_linear(reader, rest) {
                    None => None,
                    Some(Err(e)) => Some(Err(anyhow::Error::from(e))),
                    Some(Ok(msg)) => {
                        self.seen += 1;
                        Some(Ok(self.decoder.decode(
                            &msg.channel,
                            msg.log_time,
                            &msg.data,
                        )))
                    }
                },
                Source::Indexed {
                    reader,
                    channels,
                    file,
                    expected,
                } => match reader.next_event() {
                    None => match *expected {
                        Some(n) if n != self.seen => Some(Err(anyhow!(
                            "the index covers {} messages but the statistics count {n}",
                            self.seen
                        ))),
                        _ => None,
                    },
                    Some(Err(e)) => Some(Err(e.into())),
                    Some(Ok(IndexedReadEvent::ReadChunkRequest { offset, length })) => {
                        let chunk = usize::try_from(offset)
                            .ok()
                            .and_then(|start| file.get(start..start.checked_add(length)?));
                        match chunk {
                            None => Some(Err(anyhow!(
                                "chunk index points outside the file ({length} bytes at {offset})"
                            ))),
                            Some(bytes) => match reader.insert_chunk_record_data(offset, bytes) {
                                Ok(()) => Some(Ok(None)),
                                Err(e) => Some(Err(e.into())),
                            },
                        }
                    }
                    Some(Ok(IndexedReadEvent::Message { header, data })) => {
                        self.seen += 1;
                        match channels.get(&header.channel_id) {
                            None => Some(Err(anyhow!(
                                "message on undeclared channel {}",
                                header.channel_id
                            ))),
                            Some(ch) => Some(Ok(self.decoder.decode(ch, header.log_time, data))),
                        }
                    }
                },
            };
            match step {
                None => {
                    self.done = true;
                    return None;
                }
                Some(Err(e)) => {
                    self.done = true;
                    return Some(Err(self.damaged(e)));
                }
                Some(Ok(Some(m))) => return Some(Ok(m)),
                Some(Ok(None)) => {} // skipped, rejected, or a chunk loaded: read on
            }
        }
        None
    }
}

#[derive(Clone, Debug)]
enum Kind {
    Imu,
    Wheel,
    Beacon,
    Gnss,
    Truth,
    Lidar(String),
    Skip,
}

/// Per-channel dispatch and the counters.
#[derive(Default)]
struct Decoder {
    /// channel id → (what to decode it as, its topic's key in `stats.topics`).
    kinds: HashMap<u16, (Kind, String)>,
    stats: ReadStats,
}

impl Decoder {
    fn classify(&mut self, ch: &mcap::Channel) -> (Kind, String) {
        let topic_name = ch.topic.as_str();
        let expected: Option<(Kind, &str)> = match topic_name {
            topic::IMU => Some((Kind::Imu, schema::IMU.name)),
            topic::WHEEL => Some((Kind::Wheel, schema::WHEEL_TICKS.name)),
            topic::BEACON => Some((Kind::Beacon, schema::TARGET_BEACON.name)),
            topic::GNSS => Some((Kind::Gnss, schema::NAV_SAT_FIX.name)),
            topic::TRUTH => Some((Kind::Truth, schema::POSE_STAMPED.name)),
            t => {
                topic::lidar_name(t).map(|n| (Kind::Lidar(n.to_owned()), schema::POINT_CLOUD2.name))
            }
        };
        let schema_name = ch.schema.as_ref().map_or("", |s| s.name.as_str());
        let kind = match expected {
            None => {
                tracing::warn!(
                    topic = topic_name,
                    schema = schema_name,
                    "sensor log: unknown topic, its messages are skipped"
                );
                Kind::Skip
            }
            Some((kind, want)) => {
                if ch.message_encoding != "cdr" || !same_type(schema_name, want) {
                    tracing::warn!(
                        topic = topic_name,
                        schema = schema_name,
                        encoding = ch.message_encoding.as_str(),
                        expected = want,
                        "sensor log: topic has an unexpected type or encoding (want cdr), skipped"
                    );
                    Kind::Skip
                } else {
                    kind
                }
            }
        };
        self.stats.topics.entry(ch.topic.clone()).or_default();
        (kind, ch.topic.clone())
    }

    fn decode(&mut self, ch: &mcap::Channel, log_time: u64, data: &[u8]) -> Option<LogMessage> {
        if !self.kinds.contains_key(&ch.id) {
            let classified = self.classify(ch);
            self.kinds.insert(ch.id, classified);
        }
        let (kind, topic_key) = self.kinds.get(&ch.id)?;
        let stats = self.stats.topics.get_mut(topic_key)?;
        let decoded: Result<Measurement, CdrError> = match kind {
            Kind::Skip => {
                stats.skipped += 1;
                return None;
            }
            Kind::Imu => msgs::read_imu(data).map(Measurement::Imu),
            Kind::Wheel => msgs::read_wheel(data).map(Measurement::Wheel),
            Kind::Beacon => msgs::read_beacon(data).map(Measurement::Beacon),
            Kind::Gnss => msgs::read_gnss(data).map(Measurement::Gnss),
            Kind::Truth => msgs::read_truth(data).map(Measurement::Truth),
            Kind::Lidar(name) => pointcloud::read_point_cloud(data, name).map(|(scan, rej)| {
                self.stats.points.add(&rej);
                Measurement::Lidar(scan)
            }),
        };
        let log_time_ns = i64::try_from(log_time)
            .map_err(|_| CdrError::Invalid(format!("log_time {log_time} exceeds i64 ns")));
        match decoded.and_then(|m| Ok((m, log_time_ns?))) {
            Ok((measurement, log_time)) => {
                stats.decoded += 1;
                Some(LogMessage {
                    log_time,
                    measurement,
                })
            }
            Err(e) => {
                stats.failed += 1;
                if stats.failed <= WARNINGS_PER_TOPIC {
                    tracing::warn!(topic = topic_key.as_str(), log_time, error = %e,
                        "sensor log: message does not decode, skipped");
                } else {
                    tracing::debug!(topic = topic_key.as_str(), log_time, error = %e,
                        "sensor log: message does not decode, skipped");
                }
                None
            }
        }
    }
}

/// ROS 2 tools write `pkg/msg/Type`; some converters write `pkg/Type`. Both name the same type.
fn same_type(found: &str, want: &str) -> bool {
    found == want || found == want.replacen("/msg/", "/", 1)
}
