//! Random (including wild and degenerate) geometry never panics the CPU rasterizer.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget};
use actorcast_scene::{ActorClass, DVec2, Lane, Map, MapLine, Polygon, Scene, SceneMeta, TimeGrid, Track};
use common::state;
use proptest::prelude::*;

fn coord() -> impl Strategy<Value = f64> {
    prop_oneof![-40.0..40.0f64, -1e7..1e7f64, Just(0.0), Just(1e-9)]
}

fn pt() -> impl Strategy<Value = DVec2> {
    (coord(), coord()).prop_map(|(x, y)| DVec2::new(x, y))
}

fn box_dim() -> impl Strategy<Value = f64> {
    prop_oneof![0.01..10.0f64, Just(f64::NAN), Just(0.0), Just(-1.0), Just(f64::INFINITY), Just(1e9)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]
    #[test]
    fn random_geometry_never_panics(
        roads in prop::collection::vec(prop::collection::vec(pt(), 3..12), 0..4),
        lines in prop::collection::vec(prop::collection::vec(pt(), 2..8), 0..4),
        boxes in prop::collection::vec((pt(), -10.0..10.0f64, box_dim(), box_dim()), 0..6),
        heading in -10.0..10.0f64,
        size in 8usize..40,
        history in 1usize..6,
    ) {
        let lanes: Vec<Lane> = lines.iter().enumerate().map(|(i, l)| Lane { id: i as u64, centerline: l.clone(), left_boundary: l.clone(), ..Default::default() }).collect();
        let map = Map::new(roads.iter().cloned().map(Polygon::new).collect(), roads.into_iter().map(Polygon::new).collect(), lanes,
            lines.into_iter().map(|points| MapLine { kind: actorcast_scene::LineKind::RoadEdge, points }).collect()).unwrap();
        let cfg = RasterConfig { size, actor_col: size / 2, actor_row_from_bottom: size / 5, history, ..Default::default() };
        let mut tracks = vec![Track { id: 0, class: ActorClass::Vehicle, first_step: 0, states: (0..5).map(|k| Some(state(k, DVec2::new(1.0, 2.0), heading, 4.0, 2.0))).collect() }];
        for (i, (p, h, l, w)) in boxes.into_iter().enumerate() {
            let mut s = state(4, p, h, 1.0, 1.0);
            s.length = l;
            s.width = w;
            tracks.push(Track { id: i as u64 + 1, class: ActorClass::Other, first_step: 4, states: vec![Some(s)] });
        }
        // Built by hand: non-finite boxes would not pass Scene::new.
        let scene = Scene { id: "prop".into(), map: Arc::new(map), tracks, grid: TimeGrid::hz10(0.0, 5), meta: SceneMeta::default() };
        let pm = PreparedMap::new(&scene.map, &cfg);
        let r = CpuRasterizer::new(cfg.clone()).unwrap();
        let mut out = RasterBatch::new(&cfg);
        let st = r.render(&scene, &pm, &[RasterTarget { track_index: 0, step: 4 }], &mut out).unwrap();
        prop_assert_eq!(st.rasters, 1);
        prop_assert_eq!(out.as_slice().len(), 3 * size * size);
    }
}
