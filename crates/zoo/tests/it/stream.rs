//! The streamed data set: every sample once an epoch through a bounded window of open scenes, each
//! scene opened once an epoch, bad scenes named and skipped, and a run killed mid-epoch resumed to
//! the same weights as an uninterrupted one.
#![allow(clippy::unwrap_used)]

use std::collections::HashSet;
use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::common::{probe_outputs, serial, straight_road, tiny};
use actorcast_scene::{DVec2, Lane, SampleConfig, Scene, extract_samples};
use actorcast_zoo::{
    Backbone, BatchSource, Decoder, HostBatch, LossKind, ModelConfig, SceneStore, StreamConfig, StreamedDataset, TrainConfig, ZooError,
    train_source,
};

/// Scene `i`: a two-lane road with one to three vehicles at speeds that depend on `i`.
fn scene(i: usize, steps: usize) -> Scene {
    let lanes = vec![
        Lane { id: 1, centerline: vec![DVec2::new(-50.0, -2.0), DVec2::new(300.0, -2.0)], ..Default::default() },
        Lane { id: 2, centerline: vec![DVec2::new(300.0, 2.0), DVec2::new(-50.0, 2.0)], ..Default::default() },
    ];
    let all = [(1, 3.0 + i as f64, -2.0, 0.0), (2, 8.0, -2.0, 20.0 + i as f64), (3, 12.0 - 0.5 * i as f64, 2.0, 5.0)];
    let mut s = straight_road(lanes, &all[..1 + i % 3], steps);
    s.id = format!("road-{i}");
    s
}

/// Scenes built on demand; `bad` ones fail to load, and after `change` is set scene 0 comes back
/// shorter (a store breaking its promise).
struct Built {
    n: usize,
    bad: Vec<usize>,
    change: AtomicBool,
}

impl Built {
    fn new(n: usize) -> Self {
        Self { n, bad: Vec::new(), change: AtomicBool::new(false) }
    }
}

impl SceneStore for Built {
    fn len(&self) -> usize {
        self.n
    }
    fn name(&self, i: usize) -> String {
        format!("built/{i}.mcap")
    }
    fn load(&self, i: usize) -> Result<Scene, String> {
        if self.bad.contains(&i) {
            return Err(format!("built/{i}.mcap: record 3: truncated"));
        }
        let steps = if i == 0 && self.change.load(Ordering::SeqCst) { 15 } else { 20 };
        Ok(scene(i, steps))
    }
}

fn model() -> ModelConfig {
    tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32)
}

fn sample_cfg(m: &ModelConfig) -> SampleConfig {
    SampleConfig { history: m.sample_history(), horizon: m.horizon, ..SampleConfig::default() }
}

fn streamed(store: Arc<Built>, open: usize) -> StreamedDataset {
    let m = model();
    StreamedDataset::new("train", store, &sample_cfg(&m), &m, StreamConfig { open_scenes: open, samples_per_scene: None }).unwrap()
}

#[test]
fn an_epoch_draws_every_sample_once_through_a_window_and_opens_each_scene_once() {
    let _guard = serial();
    let m = model();
    let n = 12;
    let set = streamed(Arc::new(Built::new(n)), 3);
    let counts: Vec<usize> = (0..n).map(|i| extract_samples(&scene(i, 20), &sample_cfg(&m)).unwrap().len()).collect();
    assert_eq!(set.len(), counts.iter().sum::<usize>());
    assert_eq!(set.scene_count(), n);
    assert_eq!(set.scene_ids()[3], "road-3");
    let scene_of = |idx: usize| {
        let mut acc = 0;
        counts.iter().position(|c| {
            acc += c;
            idx < acc
        })
    };

    let batch = 4;
    let a = set.epoch_batches(batch, 7, 0);
    assert_eq!(a, set.epoch_batches(batch, 7, 0), "seeded");
    assert_ne!(a, set.epoch_batches(batch, 7, 1), "another epoch, another order");
    let order: Vec<usize> = a.concat();
    assert_eq!(order.len(), set.len() / batch * batch, "only the short last batch is dropped");
    assert_eq!(order.iter().collect::<HashSet<_>>().len(), order.len(), "no sample twice");
    // At every position at most 3 scenes are started and not finished.
    let last: Vec<usize> = (0..n).map(|s| order.iter().rposition(|&i| scene_of(i) == Some(s)).unwrap_or(0)).collect();
    let mut started = HashSet::new();
    for (pos, &i) in order.iter().enumerate() {
        started.insert(scene_of(i).unwrap());
        let open = started.iter().filter(|&&s| last[s] >= pos).count();
        assert!(open <= 3, "{open} scenes open at sample {pos}");
    }
    // Not the in-order stream: the first batch mixes scenes.
    assert!(a.iter().any(|b| b.iter().map(|&i| scene_of(i)).collect::<HashSet<_>>().len() > 1));

    // Filled as a loader fills: planned, then in order. Each scene opens once an epoch.
    set.plan(&a);
    let mut hb = HostBatch::default();
    for b in &a {
        set.fill(b, &mut hb).unwrap();
        assert_eq!((hb.len, hb.size), (batch, 32));
    }
    assert_eq!(set.scenes_opened(), n as u64);
    assert!(set.peak_open_scenes() <= 3 + batch, "peak {}", set.peak_open_scenes());
    let b = set.epoch_batches(batch, 7, 1);
    set.plan(&b);
    for x in &b {
        set.fill(x, &mut hb).unwrap();
    }
    assert_eq!(set.scenes_opened(), 2 * n as u64, "every scene dropped after its last batch, opened again next epoch");

    // The rasters equal the in-memory data set's for the same samples.
    let scenes: Vec<Arc<Scene>> = (0..n).map(|i| Arc::new(scene(i, 20))).collect();
    let mem = actorcast_zoo::Dataset::from_scenes("mem", scenes, &sample_cfg(&m), &m).unwrap();
    let mut hm = HostBatch::default();
    set.fill(&a[0], &mut hb).unwrap();
    mem.fill(&a[0], &mut hm).unwrap();
    assert_eq!((&hb.images, &hb.states, &hb.targets), (&hm.images, &hm.states, &hm.targets));

    // An open scene keeps only its planned samples; a fill of another one of its samples still
    // gets it (the scene is read whole for it).
    set.plan(&[vec![0]]);
    set.fill(&[0, 1], &mut hb).unwrap();
    mem.fill(&[0, 1], &mut hm).unwrap();
    assert_eq!((hb.images, hb.states, hb.targets), (hm.images, hm.states, hm.targets));
}

/// With a cap of 2 samples a scene an epoch, an epoch of 12 scenes is 24 samples from every scene,
/// another subset each epoch; a cap that covers a budget is ⌈samples / scenes⌉.
#[test]
fn a_cap_per_scene_lets_a_short_epoch_see_every_scene() {
    let _guard = serial();
    let m = model();
    let n = 12;
    let store: Arc<dyn SceneStore> = Arc::new(Built::new(n));
    let cfg = StreamConfig { open_scenes: 3, samples_per_scene: Some(2) };
    let set = StreamedDataset::new("train", store, &sample_cfg(&m), &m, cfg).unwrap();
    let counts: Vec<usize> = (0..n).map(|i| extract_samples(&scene(i, 20), &sample_cfg(&m)).unwrap().len()).collect();
    let scene_of = |idx: usize| {
        let mut acc = 0;
        counts.iter().position(|c| {
            acc += c;
            idx < acc
        })
    };
    let e0: Vec<usize> = set.epoch_batches(1, 3, 0).concat();
    let e1: Vec<usize> = set.epoch_batches(1, 3, 1).concat();
    assert_eq!((e0.len(), e1.len()), (2 * n, 2 * n));
    for e in [&e0, &e1] {
        let mut per = vec![0; n];
        for &i in e.iter() {
            per[scene_of(i).unwrap()] += 1;
        }
        assert!(per.iter().all(|&c| c == 2), "{per:?}");
    }
    let (a, b): (HashSet<_>, HashSet<_>) = (e0.iter().collect(), e1.iter().collect());
    assert_ne!(a, b, "each epoch draws another subset");
    // The same counts with other settings, without reading the scenes again: uncapped, every sample.
    let opened = set.scenes_opened();
    let all = set.for_model(&m).unwrap().with_config(StreamConfig { open_scenes: 3, samples_per_scene: None }).unwrap();
    assert_eq!(all.epoch_batches(1, 3, 0).concat().len(), counts.iter().sum::<usize>());
    assert_eq!(set.scenes_opened(), opened);
    assert!(all.with_config(StreamConfig { open_scenes: 0, samples_per_scene: None }).is_err(), "an empty window is refused");
    // Counts known beforehand (a split part counted when it was loaded): the same set, no scene read.
    let ids: Vec<String> = (0..n).map(|i| scene(i, 20).id).collect();
    let known =
        StreamedDataset::from_counts("train", Arc::new(Built::new(n)), &sample_cfg(&m), &m, cfg, counts.iter().copied().zip(ids).collect())
            .unwrap();
    assert_eq!((known.len(), known.scene_ids()), (set.len(), set.scene_ids()));
    assert_eq!(known.epoch_batches(1, 3, 0), set.epoch_batches(1, 3, 0));
    assert_eq!(known.scenes_opened(), 0);
    assert!(
        StreamedDataset::from_counts("train", Arc::new(Built::new(n)), &sample_cfg(&m), &m, cfg, vec![(1, "a".into())]).is_err(),
        "one count a scene"
    );
    assert_eq!(StreamConfig::covering(64, 48_000, 2_000), StreamConfig { open_scenes: 64, samples_per_scene: Some(24) });
    assert_eq!(StreamConfig::covering(8, 10, 3).samples_per_scene, Some(4));
    assert_eq!(StreamConfig::covering(8, 0, 0).samples_per_scene, Some(1));
}

#[test]
fn bad_scenes_are_named_and_skipped_and_a_changed_scene_is_an_error() {
    let _guard = serial();
    let store = Arc::new(Built { bad: vec![2, 5], ..Built::new(6) });
    let set = streamed(Arc::clone(&store), 2);
    assert_eq!(set.scene_count(), 4);
    let names: Vec<&str> = set.skipped().iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["built/2.mcap", "built/5.mcap"]);
    assert!(set.skipped()[0].1.contains("record 3: truncated"));

    store.change.store(true, Ordering::SeqCst);
    let mut hb = HostBatch::default();
    let e = set.fill(&[0], &mut hb).unwrap_err().to_string();
    assert!(e.contains("built/0.mcap") && e.contains("when counted"), "{e}");
    assert!(set.fill(&[set.len()], &mut hb).unwrap_err().to_string().contains("out of range"));

    // A model of another horizon than the samples is refused up front.
    let m = model();
    let other = ModelConfig { horizon: 6, ..m.clone() };
    let e = StreamedDataset::new("train", store, &sample_cfg(&m), &other, StreamConfig::default()).unwrap_err();
    assert!(matches!(e, ZooError::Data { .. }) && e.to_string().contains("H = 6"), "{e}");
    let e = set.for_model(&other).unwrap_err().to_string();
    assert!(e.contains("H = 6"), "{e}");
    let wide = ModelConfig { state_history: 10, ..m.clone() };
    assert!(set.for_model(&wide).unwrap_err().to_string().contains("past positions"));
    let bigger = set.for_model(&ModelConfig { raster: actorcast_raster::RasterConfig::with_size_same_view(48), ..m }).unwrap();
    assert_eq!((bigger.len(), bigger.raster_size(), bigger.skipped().len()), (set.len(), 48, 2));
}

/// Killed after step 5 of an epoch of 21 batches, resumed from the checkpoint of step 4, trained
/// to step 9: the same weights as a run never stopped, with the rotation augmentation drawing the
/// same angles (and another rotation refused on resume).
#[test]
fn a_streamed_run_killed_mid_epoch_resumes_to_the_same_weights() {
    let _guard = serial();
    let m = ModelConfig { dropout: 0.2, ..model() };
    let set = streamed(Arc::new(Built::new(6)), 2);
    let tc = TrainConfig {
        iterations: 9,
        batch_size: 4,
        learning_rate: 1e-3,
        checkpoint_every: 2,
        loader_threads: 2,
        seed: 5,
        rotation_deg: 10.0,
        ..TrainConfig::default()
    };
    assert!(set.len() / 4 > 9, "one epoch holds the whole run: {} samples", set.len());
    let full = tempfile::tempdir().unwrap();
    train_source(&m, &tc, &set, None, full.path(), &mut |_| ControlFlow::Continue(())).unwrap();
    let cut = tempfile::tempdir().unwrap();
    let e = train_source(&m, &tc, &set, None, cut.path(), &mut crate::common::stop_at(5)).unwrap_err();
    assert!(matches!(e, ZooError::Interrupted(_)), "{e}");
    let other = TrainConfig { resume: true, rotation_deg: 5.0, ..tc.clone() };
    let e = train_source(&m, &other, &set, None, cut.path(), &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(e.contains("another schedule") && e.contains("rotation"), "{e}");
    let report =
        train_source(&m, &TrainConfig { resume: true, ..tc.clone() }, &set, None, cut.path(), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((report.resumed_from, report.history.len()), (Some(4), 0));

    let (ya, yb) = probe_outputs(&full.path().join("model"), &cut.path().join("model"), 32);
    assert_eq!(ya, yb, "the resumed run's weights differ");
    // The rotations are drawn: without them the same run trains other weights.
    let plain = tempfile::tempdir().unwrap();
    train_source(&m, &TrainConfig { rotation_deg: 0.0, ..tc }, &set, None, plain.path(), &mut |_| ControlFlow::Continue(())).unwrap();
    let (ya, yc) = probe_outputs(&full.path().join("model"), &plain.path().join("model"), 32);
    assert_ne!(ya, yc, "the rotation changed nothing");
}
