use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use actorcast_scene::{ActorClass, ActorId, Map, Scene, TrackedState};
use foxglove::Encode;
use prost::Message;

use super::foxglove_view;
use super::{
    CHUNK_SIZE, DESCRIPTOR_SET, FRAME_WORLD, PredictionSet, TOPIC_MAP, TOPIC_PREDICTIONS, TOPIC_SCENE, TOPIC_SCENE_INFO, TOPIC_SCENE_MAP,
    TOPIC_TF, TOPIC_TRACKS, log_time, map_to_pb, pb, prediction_pb, scene_info_pb, tracked_object_pb,
};
use crate::error::LogError;

/// A streaming MCAP writer for actorcast logs.
///
/// Memory is bounded: messages are appended to the current zstd chunk (flushed at [`CHUNK_SIZE`]) and
/// only the per-chunk indexes are kept until [`LogWriter::finish`]. Output goes to a temporary file in
/// the target's directory and is renamed into place by `finish`; a writer dropped without `finish`
/// leaves no file at `path` (the temporary file is removed).
pub struct LogWriter {
    path: PathBuf,
    tmp: PathBuf,
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
}

impl LogWriter {
    /// Starts a log at `path` (written atomically on [`LogWriter::finish`]).
    pub fn create(path: &Path) -> Result<Self, LogError> {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "log.mcap".into());
        let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
        let file = File::create(&tmp).map_err(|e| LogError::io(&tmp, e))?;
        let mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE))
            .profile("")
            .library(concat!("actorcast-logs ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| LogError::invalid(path, "header", "mcap", e.to_string()))?;
        Ok(Self { path: path.to_path_buf(), tmp, mcap: Some(mcap), schemas: HashMap::new(), channels: HashMap::new(), sequence: 0 })
    }

    fn mcap_err(&self, what: &str, e: mcap::McapError) -> LogError {
        LogError::invalid(&self.path, what, "mcap", e.to_string())
    }

    fn channel(&mut self, topic: &str, schema_name: &str, descriptor: &[u8]) -> Result<u16, LogError> {
        if let Some(&c) = self.channels.get(topic) {
            return Ok(c);
        }
        let path = self.path.clone();
        let mcap = self.mcap.as_mut().ok_or_else(|| LogError::invalid(&path, topic, "writer", "already finished"))?;
        let schema = match self.schemas.get(schema_name) {
            Some(&s) => s,
            None => {
                let s = mcap
                    .add_schema(schema_name, "protobuf", descriptor)
                    .map_err(|e| LogError::invalid(&path, topic, "mcap", e.to_string()))?;
                self.schemas.insert(schema_name.to_string(), s);
                s
            }
        };
        let c = mcap
            .add_channel(schema, topic, "protobuf", &BTreeMap::new())
            .map_err(|e| LogError::invalid(&path, topic, "mcap", e.to_string()))?;
        self.channels.insert(topic.to_string(), c);
        Ok(c)
    }

    fn write_raw(&mut self, topic: &str, schema_name: &str, descriptor: &[u8], t: f64, data: &[u8]) -> Result<(), LogError> {
        let channel_id = self.channel(topic, schema_name, descriptor)?;
        let ns = log_time(&self.path, topic, t)?;
        let header = mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time: ns, publish_time: ns };
        self.sequence = self.sequence.wrapping_add(1);
        let r = match self.mcap.as_mut() {
            Some(m) => m.write_to_known_channel(&header, data),
            None => return Err(LogError::invalid(&self.path, topic, "writer", "already finished")),
        };
        r.map_err(|e| self.mcap_err(topic, e))
    }

    fn write_own(&mut self, topic: &str, schema_name: &'static str, t: f64, msg: &impl Message) -> Result<(), LogError> {
        self.write_raw(topic, schema_name, DESCRIPTOR_SET, t, &msg.encode_to_vec())
    }

    fn write_foxglove<M: Encode + Message>(&mut self, topic: &str, t: f64, msg: &M) -> Result<(), LogError> {
        let schema = M::get_schema().ok_or_else(|| LogError::invalid(&self.path, topic, "schema", "foxglove message without a schema"))?;
        self.write_raw(topic, &schema.name, &schema.data, t, &msg.encode_to_vec())
    }

    /// Writes `/scene_info` (scene id, grid, meta, track extents), at the grid's `t0`.
    pub fn write_scene_info(&mut self, scene: &Scene) -> Result<(), LogError> {
        self.write_own(TOPIC_SCENE_INFO, "actorcast.v1.SceneInfo", scene.grid.t0, &scene_info_pb(scene))
    }

    /// Writes `/map` and its Foxglove view `/scene/map` plus the static `world → map` transform, at `t`.
    pub fn write_map(&mut self, t: f64, map: &Map) -> Result<(), LogError> {
        self.write_own(TOPIC_MAP, "actorcast.v1.Map", t, &map_to_pb(map))?;
        let view = foxglove_view::map_view(map, t);
        self.write_foxglove(TOPIC_SCENE_MAP, t, &view)?;
        let tf = foxglove_view::transform(FRAME_WORLD, "map", t, actorcast_scene::DVec2::ZERO, 0.0);
        self.write_foxglove(TOPIC_TF, t, &tf)
    }

    /// Writes one `/tracks` frame (every object tracked at `step`, time `t`) and its `/scene` view.
    pub fn write_frame(&mut self, step: usize, t: f64, objects: &[(ActorId, ActorClass, TrackedState)]) -> Result<(), LogError> {
        let frame = pb::TrackedObjects {
            step: step as u64,
            t,
            frame_id: FRAME_WORLD.into(),
            objects: objects.iter().map(|(id, c, s)| tracked_object_pb(*id, *c, s)).collect(),
        };
        self.write_frame_pb(&frame, None)?;
        self.write_scene_view(&frame, &[])
    }

    pub(crate) fn write_frame_pb(&mut self, frame: &pb::TrackedObjects, sdc: Option<ActorId>) -> Result<(), LogError> {
        self.write_own(TOPIC_TRACKS, "actorcast.v1.TrackedObjects", frame.t, frame)?;
        if let Some(o) = sdc.and_then(|id| frame.objects.iter().find(|o| o.id == id)) {
            let p = o.position.as_ref().map_or(actorcast_scene::DVec2::ZERO, |p| actorcast_scene::DVec2::new(p.x, p.y));
            let tf = foxglove_view::transform(FRAME_WORLD, "sdc", frame.t, p, o.heading);
            self.write_foxglove(TOPIC_TF, frame.t, &tf)?;
        }
        Ok(())
    }

    pub(crate) fn write_scene_view(&mut self, frame: &pb::TrackedObjects, preds: &[PredictionSet]) -> Result<(), LogError> {
        let view = foxglove_view::frame_view(frame, preds);
        self.write_foxglove(TOPIC_SCENE, frame.t, &view)
    }

    /// Writes the `/predictions` made at `step` (time `t`). Every set must carry this `step`, one σ per
    /// point when it has σ, and finite numbers.
    pub fn write_predictions(&mut self, step: usize, t: f64, preds: &[PredictionSet]) -> Result<(), LogError> {
        for p in preds {
            let rec = || format!("prediction of actor {} by {} at step {}", p.actor, p.model, p.step);
            if p.step != step {
                return Err(LogError::invalid(&self.path, rec(), "step", format!("written into the frame of step {step}")));
            }
            if let Some(s) = &p.sigma
                && s.len() != p.points_world.len()
            {
                return Err(LogError::invalid(
                    &self.path,
                    rec(),
                    "sigma",
                    format!("{} values for {} points", s.len(), p.points_world.len()),
                ));
            }
            if p.points_world.iter().any(|q| !q.is_finite()) || p.sigma.iter().flatten().any(|v| !v.is_finite()) {
                return Err(LogError::invalid(&self.path, rec(), "points_world", "not finite"));
            }
        }
        let msg = pb::Predictions { step: step as u64, t, trajectories: preds.iter().map(prediction_pb).collect() };
        self.write_own(TOPIC_PREDICTIONS, "actorcast.v1.Predictions", t, &msg)
    }

    /// Writes a PNG image as `foxglove.CompressedImage` on `topic` at time `t`.
    pub fn write_image(&mut self, topic: &str, t: f64, png_bytes: &[u8]) -> Result<(), LogError> {
        if !png_bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
            return Err(LogError::invalid(&self.path, topic, "data", "not a PNG (bad signature)"));
        }
        let msg = foxglove::messages::CompressedImage {
            timestamp: Some(foxglove_view::timestamp(t)),
            frame_id: FRAME_WORLD.into(),
            data: foxglove::bytes::Bytes::copy_from_slice(png_bytes),
            format: "png".into(),
        };
        self.write_foxglove(topic, t, &msg)
    }

    /// Writes the summary and indexes, flushes, and renames the file into place.
    pub fn finish(mut self) -> Result<(), LogError> {
        let mut mcap = self.mcap.take().ok_or_else(|| LogError::invalid(&self.path, "footer", "writer", "already finished"))?;
        mcap.finish().map_err(|e| LogError::invalid(&self.path, "summary", "mcap", e.to_string()))?;
        let buf = mcap.into_inner();
        let file = buf.into_inner().map_err(|e| LogError::io(&self.tmp, e.into_error()))?;
        file.sync_all().map_err(|e| LogError::io(&self.tmp, e))?;
        drop(file);
        std::fs::rename(&self.tmp, &self.path).map_err(|e| LogError::io(&self.path, e))
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        if self.mcap.is_some() {
            // Not finished: drop the writer (it may try to finish; errors are irrelevant) and the temp file.
            self.mcap = None;
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}
