use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use actorcast_scene::Scene;
use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use prost::Message;

use super::{
    PredictionSet, TOPIC_MAP, TOPIC_PREDICTIONS, TOPIC_SCENE_INFO, TOPIC_TRACKS, map_from_pb, pb, prediction_from_pb, scene_from_parts,
};
use crate::error::LogError;

/// One message read from a log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogMessage {
    /// Its topic.
    pub topic: String,
    /// Log time, ns.
    pub log_time: u64,
    /// The encoded message.
    pub data: Vec<u8>,
}

/// Per-topic figures of a log's summary.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicSummary {
    /// Topic name.
    pub topic: String,
    /// Schema name (e.g. `actorcast.v1.TrackedObjects`, `foxglove.SceneUpdate`).
    pub schema: String,
    /// Messages on the topic.
    pub messages: u64,
}

/// What a log's summary section says.
#[derive(Debug, Clone, PartialEq)]
pub struct LogSummary {
    /// Topics, sorted by name.
    pub topics: Vec<TopicSummary>,
    /// All messages.
    pub messages: u64,
    /// Chunks.
    pub chunks: u64,
    /// First and last log time, ns (`None` for an empty log).
    pub time_span: Option<(u64, u64)>,
}

/// Reads an actorcast log (or any indexed MCAP file) through its summary and indexes.
pub struct LogReader {
    path: PathBuf,
    size: u64,
    summary: mcap::Summary,
}

/// Largest record the reader accepts, bytes (also capped by the file size).
const RECORD_LIMIT: usize = 1 << 30;

impl LogReader {
    /// Opens a log and reads its summary (footer, summary section, chunk indexes).
    pub fn open(path: &Path) -> Result<Self, LogError> {
        let mut file = File::open(path).map_err(|e| LogError::io(path, e))?;
        let size = file.metadata().map_err(|e| LogError::io(path, e))?.len();
        let mut reader =
            SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size).with_record_length_limit(RECORD_LIMIT));
        let bad = |e: mcap::McapError| {
            LogError::invalid(path, "summary", "footer/summary", format!("{e} (file cut short or not an indexed MCAP)"))
        };
        while let Some(ev) = reader.next_event() {
            match ev.map_err(bad)? {
                SummaryReadEvent::ReadRequest(n) => {
                    let buf = reader.insert(n);
                    let got = file.read(buf).map_err(|e| LogError::io(path, e))?;
                    reader.notify_read(got);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    let pos = file.seek(to).map_err(|e| LogError::io(path, e))?;
                    reader.notify_seeked(pos);
                }
            }
        }
        let summary = reader.finish().ok_or_else(|| {
            LogError::invalid(path, "summary", "summary offset", "the file has no summary section (not written by a seeking writer)")
        })?;
        if summary.chunk_indexes.is_empty() && summary.stats.as_ref().is_some_and(|s| s.message_count > 0) {
            return Err(LogError::invalid(path, "summary", "chunk indexes", "messages but no chunk indexes: cannot seek"));
        }
        Ok(Self { path: path.to_path_buf(), size, summary })
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Topics, message counts and the time span, from the summary.
    pub fn summary(&self) -> LogSummary {
        let counts = self.summary.stats.as_ref().map(|s| s.channel_message_counts.clone()).unwrap_or_default();
        let mut topics: BTreeMap<String, TopicSummary> = BTreeMap::new();
        for (id, ch) in &self.summary.channels {
            let e = topics.entry(ch.topic.clone()).or_insert_with(|| TopicSummary {
                topic: ch.topic.clone(),
                schema: ch.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                messages: 0,
            });
            e.messages += counts.get(id).copied().unwrap_or(0);
        }
        let stats = self.summary.stats.as_ref();
        LogSummary {
            topics: topics.into_values().collect(),
            messages: stats.map_or(0, |s| s.message_count),
            chunks: stats.map_or(self.summary.chunk_indexes.len() as u64, |s| u64::from(s.chunk_count)),
            time_span: stats.filter(|s| s.message_count > 0).map(|s| (s.message_start_time, s.message_end_time)),
        }
    }

    /// Messages on `topics` (all when empty) with log time in `[start, end)` seconds (all when `None`),
    /// in log-time order. Only the chunks whose index overlaps the request are read and decompressed.
    pub fn messages(&self, topics: &[&str], range: Option<(f64, f64)>) -> Result<LogMessages, LogError> {
        let mut opts = IndexedReaderOptions::new().with_record_length_limit(RECORD_LIMIT);
        if !topics.is_empty() {
            opts = opts.include_topics(topics.iter().map(|s| s.to_string()));
        }
        if let Some((a, b)) = range {
            opts = opts.starting_at(super::log_time(&self.path, "range", a)?).ending_before(super::log_time(&self.path, "range", b)?);
        }
        let reader = IndexedReader::new_with_options(&self.summary, opts)
            .map_err(|e| LogError::invalid(&self.path, "summary", "chunk indexes", e.to_string()))?;
        let file = File::open(&self.path).map_err(|e| LogError::io(&self.path, e))?;
        let topics = self.summary.channels.iter().map(|(id, c)| (*id, c.topic.clone())).collect();
        Ok(LogMessages { path: self.path.clone(), size: self.size, file, reader, topics, buf: Vec::new(), failed: false })
    }

    fn decode_all<M: Message + Default>(&self, topic: &str, range: Option<(f64, f64)>) -> Result<Vec<M>, LogError> {
        let mut out = Vec::new();
        for (i, m) in self.messages(&[topic], range)?.enumerate() {
            out.push(self.decode(topic, i, &m?.data)?);
        }
        Ok(out)
    }

    /// Message `i` of `topic`, decoded; the error names both.
    fn decode<M: Message + Default>(&self, topic: &str, i: usize, data: &[u8]) -> Result<M, LogError> {
        M::decode(data).map_err(|e| LogError::invalid(&self.path, format!("{topic} message {i}"), "protobuf", e.to_string()))
    }

    fn decode_one<M: Message + Default>(&self, topic: &str) -> Result<M, LogError> {
        self.exactly_one(topic, self.decode_all::<M>(topic, None)?)
    }

    fn exactly_one<M>(&self, topic: &str, mut v: Vec<M>) -> Result<M, LogError> {
        match v.len() {
            1 => Ok(v.remove(0)),
            n => Err(LogError::invalid(&self.path, topic, "message count", format!("{n} messages, expected exactly 1"))),
        }
    }

    /// The `/scene_info` message.
    pub fn scene_info(&self) -> Result<pb::SceneInfo, LogError> {
        self.decode_one(TOPIC_SCENE_INFO)
    }

    /// The map of `/map`, validated.
    pub fn map(&self) -> Result<actorcast_scene::Map, LogError> {
        let m: pb::Map = self.decode_one(TOPIC_MAP)?;
        map_from_pb(&m).map_err(|e| crate::womd::scene_error(&self.path, TOPIC_MAP, e))
    }

    /// The `/tracks` frames with log time in `[start, end)` s (all when `None`).
    pub fn frames(&self, range: Option<(f64, f64)>) -> Result<Vec<pb::TrackedObjects>, LogError> {
        self.decode_all(TOPIC_TRACKS, range)
    }

    /// The `/predictions` in `[start, end)` s (all when `None`), flattened.
    pub fn predictions(&self, range: Option<(f64, f64)>) -> Result<Vec<PredictionSet>, LogError> {
        let msgs: Vec<pb::Predictions> = self.decode_all(TOPIC_PREDICTIONS, range)?;
        Ok(msgs
            .iter()
            .flat_map(|m| {
                let step = usize::try_from(m.step).unwrap_or(usize::MAX);
                m.trajectories.iter().map(move |p| prediction_from_pb(step, p))
            })
            .collect())
    }

    /// Rebuilds the logged scene exactly (see [`super::write_scene`]).
    /// One pass over the file: each chunk is read and decompressed once (a pass per topic
    /// decompressed the chunks they share again).
    pub fn read_scene(&self) -> Result<Scene, LogError> {
        let (mut info, mut maps, mut frames) = (Vec::new(), Vec::new(), Vec::new());
        for m in self.messages(&[TOPIC_SCENE_INFO, TOPIC_MAP, TOPIC_TRACKS], None)? {
            let m = m?;
            match m.topic.as_str() {
                TOPIC_SCENE_INFO => info.push(self.decode::<pb::SceneInfo>(TOPIC_SCENE_INFO, info.len(), &m.data)?),
                TOPIC_MAP => maps.push(self.decode::<pb::Map>(TOPIC_MAP, maps.len(), &m.data)?),
                _ => frames.push(self.decode::<pb::TrackedObjects>(TOPIC_TRACKS, frames.len(), &m.data)?),
            }
        }
        let info = self.exactly_one(TOPIC_SCENE_INFO, info)?;
        let map = self.exactly_one(TOPIC_MAP, maps)?;
        let map = map_from_pb(&map).map_err(|e| crate::womd::scene_error(&self.path, TOPIC_MAP, e))?;
        scene_from_parts(&self.path, &info, map, &frames)
    }
}

/// Iterator over the messages selected by [`LogReader::messages`].
pub struct LogMessages {
    path: PathBuf,
    size: u64,
    file: File,
    reader: IndexedReader,
    topics: HashMap<u16, String>,
    buf: Vec<u8>,
    failed: bool,
}

impl LogMessages {
    fn step(&mut self) -> Result<Option<LogMessage>, LogError> {
        loop {
            let Some(ev) = self.reader.next_event() else { return Ok(None) };
            let ev = ev.map_err(|e| LogError::invalid(&self.path, "chunk", "records", e.to_string()))?;
            match ev {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    if offset.saturating_add(length as u64) > self.size {
                        return Err(LogError::invalid(
                            &self.path,
                            format!("chunk at offset {offset}"),
                            "chunk index",
                            format!("{length} bytes announced past the end of the {}-byte file", self.size),
                        ));
                    }
                    self.file.seek(SeekFrom::Start(offset)).map_err(|e| LogError::io(&self.path, e))?;
                    self.buf.resize(length, 0);
                    self.file.read_exact(&mut self.buf).map_err(|e| LogError::io(&self.path, e))?;
                    self.reader.insert_chunk_record_data(offset, &self.buf).map_err(|e| {
                        LogError::invalid(&self.path, format!("chunk at offset {offset}"), "compressed data", e.to_string())
                    })?;
                }
                IndexedReadEvent::Message { header, data } => {
                    let topic = self.topics.get(&header.channel_id).cloned().ok_or_else(|| {
                        LogError::invalid(
                            &self.path,
                            format!("message {}", header.sequence),
                            "channel_id",
                            format!("unknown channel {}", header.channel_id),
                        )
                    })?;
                    return Ok(Some(LogMessage { topic, log_time: header.log_time, data: data.to_vec() }));
                }
            }
        }
    }
}

impl Iterator for LogMessages {
    type Item = Result<LogMessage, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let r = self.step().transpose();
        if matches!(r, Some(Err(_))) {
            self.failed = true;
        }
        r
    }
}
