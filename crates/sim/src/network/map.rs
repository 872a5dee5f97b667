//! Stage 6: conflicts between the connectors of each node, then the finished [`Network`] with
//! its entry lanes, centre and [`Map`].

use std::sync::Arc;

use actorcast_scene::{Lane, Map};
use glam::DVec2;

use super::{Network, NetworkBuilder, Role};
use crate::geom::conflict_distance;

/// Connectors of one node whose paths come closer than this conflict (cannot share the
/// intersection), m.
const CONFLICT_DISTANCE: f64 = 3.4;
/// Connectors closer than this conflict for a truck or bus (wider swept path), m.
const CONFLICT_DISTANCE_WIDE: f64 = 5.5;

impl NetworkBuilder<'_> {
    /// Stage 6a. Fills `SimLane::conflicts` (closer than [`CONFLICT_DISTANCE`]) and
    /// `SimLane::conflicts_wide` (closer than [`CONFLICT_DISTANCE_WIDE`]) for every pair of
    /// connectors at the same node.
    pub(super) fn conflicts(&mut self) {
        let lanes = &mut self.lanes;
        for conns in &self.connectors_at {
            for (x, &a) in conns.iter().enumerate() {
                for &b in &conns[x + 1..] {
                    let d = conflict_distance(&lanes[a].path.pts, &lanes[b].path.pts, CONFLICT_DISTANCE, CONFLICT_DISTANCE_WIDE);
                    if d < CONFLICT_DISTANCE {
                        lanes[a].conflicts.push(b);
                        lanes[b].conflicts.push(a);
                    }
                    if d < CONFLICT_DISTANCE_WIDE {
                        lanes[a].conflicts_wide.push(b);
                        lanes[b].conflicts_wide.push(a);
                    }
                }
            }
        }
    }

    /// Stage 6b. The [`Network`]: entry lanes (the first section of every direction coming in from
    /// a border stub), the centre (the grid node nearest the bounding-box centre), the lane-km, and
    /// the scene [`Map`] (lane ids = lane indices).
    pub(super) fn map(self) -> Result<Network, String> {
        let cfg = self.cfg;
        let (bx, by, bl) = (cfg.blocks_x as usize, cfg.blocks_y as usize, cfg.block_length);
        let lane_km = self.lane_len_total / 1000.0;
        let entries: Vec<usize> = self
            .dirs
            .iter()
            .enumerate()
            .filter(|(di, _)| self.edges.iter().enumerate().any(|(k, e)| e.stub && self.edge_dirs[k][0] == *di))
            .flat_map(|(_, d)| d.sections[0].clone())
            .collect();
        // Center: the grid node nearest the bounding-box centre.
        let mid = DVec2::new(bx as f64 * bl * 0.5, by as f64 * bl * 0.5);
        let center =
            self.nodes[..self.n_grid].iter().map(|n| n.pos).min_by(|a, b| a.distance(mid).total_cmp(&b.distance(mid))).unwrap_or(mid);
        let map_lanes: Vec<Lane> = self
            .lanes
            .iter()
            .enumerate()
            .map(|(i, l)| Lane {
                id: i as u64,
                centerline: l.path.pts.clone(),
                left_boundary: l.left_boundary.clone(),
                right_boundary: l.right_boundary.clone(),
                successors: l.succ.iter().map(|&x| x as u64).collect(),
                predecessors: l.pred.iter().map(|&x| x as u64).collect(),
                left_neighbors: l.left.iter().map(|&x| x as u64).collect(),
                right_neighbors: l.right.iter().map(|&x| x as u64).collect(),
                speed_limit: Some(l.limit),
                is_intersection: matches!(l.role, Role::Connector { .. }),
            })
            .collect();
        let map = Map::new(self.roads, self.crosswalks, map_lanes, self.lines).map_err(|e| e.to_string())?;
        Ok(Network {
            lanes: self.lanes,
            dirs: self.dirs,
            nodes: self.nodes,
            driveways: self.driveways,
            parking: self.parking,
            entries,
            center,
            map: Arc::new(map),
            lane_km,
        })
    }
}
