//! Procedural street networks: intersections, streets with 1–3 lanes per direction, curved streets,
//! connectors through intersections, crosswalks, curb parking, driveways — and the [`Map`] built from them.
//!
//! [`generate`] runs a staged builder ([`NetworkBuilder`]); each stage lives in its own module and
//! fills the builder fields it documents, in this order (the order of the random draws):
//!
//! 1. [`nodes`]: grid nodes (jittered for irregular maps), streets between them with lane counts,
//!    speed limits and parking sides, removed and curved streets, border stubs.
//! 2. [`streets`]: reference curves, trims at intersections, driveway stations.
//! 3. [`lanes`]: street lanes cut into sections, street polygons, road edges, crosswalks, stop
//!    lines, curb parking spots.
//! 4. [`driveways`]: driveway lanes and their links into the street.
//! 5. [`intersections`]: signals, connectors, stop control, intersection surfaces.
//! 6. [`map`]: conflicts between connectors, entry lanes, the centre, and the [`Map`].

use std::sync::Arc;

use actorcast_scene::{Map, MapLine, Polygon};
use glam::DVec2;
use rand_chacha::ChaCha8Rng;

use crate::config::MapConfig;
use crate::geom::Path;

mod driveways;
mod intersections;
mod lanes;
mod map;
mod nodes;
mod streets;

/// Manoeuvre through an intersection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Turn {
    Straight,
    Left,
    Right,
}

/// What a simulated lane is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Role {
    /// Part of a street: direction index, section index, lane index (0 = leftmost).
    Road { dir: usize, section: usize, idx: usize },
    /// Through an intersection.
    Connector { node: usize, turn: Turn },
    /// Off-street driveway (leads to the curb).
    Driveway { dw: usize },
    /// From a driveway's curb end into a street lane.
    DrivewayLink { dw: usize },
}

/// What happens at a lane's end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum EndControl {
    /// Nothing (flows into its successor).
    Free,
    /// Stop line at an intersection (signal or all-way stop).
    Node(usize),
    /// Curb end of a driveway: yield to street traffic.
    Driveway(usize),
    /// Leaves the map: vehicles despawn.
    Exit,
}

/// One simulated lane (a street lane section, a connector, a driveway or a driveway link); its
/// index is its id in the [`Map`].
pub(crate) struct SimLane {
    /// Centerline.
    pub path: Path,
    pub role: Role,
    /// Successor lanes.
    pub succ: Vec<usize>,
    /// Predecessor lanes.
    pub pred: Vec<usize>,
    /// Neighbour to the left in the same section (same direction).
    pub left: Option<usize>,
    /// Neighbour to the right in the same section (same direction).
    pub right: Option<usize>,
    /// Speed limit, m/s.
    pub limit: f64,
    pub end: EndControl,
    /// Connectors at the same node whose paths come too close to share the intersection.
    pub conflicts: Vec<usize>,
    /// Connectors too close to share the intersection with a truck or bus (wider swept path).
    pub conflicts_wide: Vec<usize>,
    /// Left lane boundary (one point per centerline point).
    pub left_boundary: Vec<DVec2>,
    /// Right lane boundary (one point per centerline point).
    pub right_boundary: Vec<DVec2>,
}

/// A movement at a street end: turn, out direction, and (lane index, connector lane) pairs.
pub(crate) type Movement = (Turn, usize, Vec<(usize, usize)>);

/// One direction of one street.
pub(crate) struct DirRoad {
    /// Lanes per section.
    pub n: usize,
    /// Lanes per section, by lane index.
    pub sections: Vec<Vec<usize>>,
    /// The intersection at the end (none for an exit).
    pub end_node: Option<usize>,
    /// Leads off the map.
    pub exit: bool,
    /// Connector options at the end: (turn, out dir, [(lane idx, connector lane)]).
    pub exits: Vec<Movement>,
    /// Signal phase of this approach (0/1).
    pub phase: usize,
    /// Priority approach of a two-way-stop intersection (no stop; the minor approaches yield).
    pub major: bool,
}

/// A fixed-time two-phase signal.
pub(crate) struct Signal {
    /// Green time of phase 0 and phase 1, s.
    pub green: [f64; 2],
    /// Amber time after each green, s.
    pub amber: f64,
    /// All-red time after each amber, s.
    pub all_red: f64,
    /// Offset of the cycle, s.
    pub offset: f64,
}

/// Signal aspect for one phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Aspect {
    Green,
    Amber,
    Red,
}

impl Signal {
    /// Cycle length, s.
    pub fn cycle(&self) -> f64 {
        self.green[0] + self.green[1] + 2.0 * (self.amber + self.all_red)
    }
    /// Aspect of `phase` at time `t`, plus seconds left in that aspect.
    pub fn aspect(&self, phase: usize, t: f64) -> (Aspect, f64) {
        let c = self.cycle();
        let mut x = (t + self.offset).rem_euclid(c);
        // Phase 1's interval starts after phase 0's green + amber + all-red.
        let start1 = self.green[0] + self.amber + self.all_red;
        if phase == 1 {
            x = (x - start1).rem_euclid(c);
        }
        let g = self.green[phase];
        if x < g {
            (Aspect::Green, g - x)
        } else if x < g + self.amber {
            (Aspect::Amber, g + self.amber - x)
        } else {
            (Aspect::Red, c - x)
        }
    }
}

/// An intersection (or the border end of a stub).
pub(crate) struct Node {
    pub pos: DVec2,
    /// Signal control; `None`: all-way or two-way stop.
    pub signal: Option<Signal>,
    /// Two-way stop: approaches with `DirRoad::major` have priority.
    pub two_way: bool,
}

/// An off-street driveway.
pub(crate) struct Driveway {
    /// The driveway lane (ends at the curb).
    pub lane: usize,
    /// Link lanes and, per link, the street lanes it crosses or joins with the station of the crossing.
    pub links: Vec<(usize, Vec<(usize, f64)>)>,
}

/// A parking spot at the curb: centre, heading, and the longest vehicle it fits.
pub(crate) struct ParkSpot {
    pub pos: DVec2,
    pub heading: f64,
    pub max_len: f64,
}

/// A generated street network: the lane graph the traffic drives on and the scene [`Map`].
pub(crate) struct Network {
    pub lanes: Vec<SimLane>,
    pub dirs: Vec<DirRoad>,
    pub nodes: Vec<Node>,
    pub driveways: Vec<Driveway>,
    pub parking: Vec<ParkSpot>,
    /// Lanes where border traffic enters.
    pub entries: Vec<usize>,
    /// The central intersection's position (fixed observer).
    pub center: DVec2,
    pub map: Arc<Map>,
    /// Total length of street lanes (not connectors), km.
    pub lane_km: f64,
}

/// A street between two nodes (before it is cut into lanes).
struct Edge {
    /// Start node (the border end for a stub).
    a: usize,
    /// End node (the grid node for a stub).
    b: usize,
    /// Lanes per direction.
    n: usize,
    /// Speed limit, m/s.
    limit: f64,
    /// Control point of a curved street (quadratic Bézier), if curved.
    ctrl: Option<DVec2>,
    /// Curb parking strip on side 0 (right of a→b) and side 1 (left of a→b).
    park: [bool; 2],
    /// Entry/exit stub at the map border.
    stub: bool,
}

impl Edge {
    /// Half width of the street's surface on `side` (0: right of a→b, 1: left): its lanes plus
    /// the parking strip, m.
    fn half_width(&self, side: usize, lane_width: f64) -> f64 {
        self.n as f64 * lane_width + if self.park[side] { PARK_W } else { 0.0 }
    }
}

/// Curb radius at intersection corners, m (part of every street's trim at an intersection).
const CURB_RADIUS: f64 = 5.0;
/// Crosswalk width, m (part of every street's trim at an intersection).
const CROSSWALK: f64 = 3.5;
/// Width of a curb parking strip, m.
const PARK_W: f64 = 3.0;
/// Spacing of curb parking spots along a parking strip, m.
pub(crate) const PARK_PITCH: f64 = 6.6;
/// Stop lines are set back this far from the intersection (so turning trucks clear waiting
/// vehicles), m.
const STOP_SETBACK: f64 = 5.0;
/// A driveway's right-turn link joins the near direction's curb lane this far downstream of the
/// driveway station, m.
const NEAR_T: f64 = 11.0;
/// A driveway's left-turn link joins the far direction's leftmost lane this far downstream (in
/// the far direction) of the driveway station, m.
const FAR_T: f64 = 13.0;

/// The point at station `s` of `p`, offset `o` metres along its left normal.
fn offset(p: &Path, s: f64, o: f64) -> DVec2 {
    p.point_at(s) + p.tangent_at(s).perp() * o
}

/// Left and right boundaries of a lane of width `w` around the centerline `p`.
fn boundaries(p: &Path, w: f64) -> (Vec<DVec2>, Vec<DVec2>) {
    let lb = p.pts.iter().zip(&p.cum).map(|(q, &s)| *q + p.tangent_at(s).perp() * (0.5 * w)).collect();
    let rb = p.pts.iter().zip(&p.cum).map(|(q, &s)| *q - p.tangent_at(s).perp() * (0.5 * w)).collect();
    (lb, rb)
}

/// The intermediate state of a network build. Each stage (a method in the module of the same
/// name) reads what the earlier stages produced and fills its own fields.
struct NetworkBuilder<'a> {
    cfg: &'a MapConfig,
    rng: &'a mut ChaCha8Rng,
    // --- [`nodes`]
    /// Grid nodes first (`j * (blocks_x + 1) + i`), then the border ends of the stubs.
    nodes: Vec<Node>,
    /// Number of grid nodes (nodes at or past this index are stub ends).
    n_grid: usize,
    /// Streets and stubs.
    edges: Vec<Edge>,
    // --- [`streets`]
    /// Reference curve (the centre line) of each edge, from node `a` to node `b`.
    refs: Vec<Path>,
    /// Per edge, the length trimmed off the reference at the `a` and `b` ends (intersections), m.
    trims: Vec<[f64; 2]>,
    /// Per edge, the planned driveways: (station on the reference, side) with side 0 = right of a→b.
    driveway_plan: Vec<Vec<(f64, usize)>>,
    // --- [`lanes`]
    lanes: Vec<SimLane>,
    dirs: Vec<DirRoad>,
    /// Per edge, the direction indices of a→b and b→a.
    edge_dirs: Vec<[usize; 2]>,
    roads: Vec<Polygon>,
    crosswalks: Vec<Polygon>,
    lines: Vec<MapLine>,
    parking: Vec<ParkSpot>,
    /// Summed length of the street lanes, m.
    lane_len_total: f64,
    /// Per node, per street end: (away direction, right corner, left corner) seen looking away from the node.
    node_corners: Vec<Vec<(DVec2, DVec2, DVec2)>>,
    // --- [`driveways`]
    driveways: Vec<Driveway>,
    // --- [`intersections`]
    /// Connector lanes per node.
    connectors_at: Vec<Vec<usize>>,
}

impl<'a> NetworkBuilder<'a> {
    fn new(cfg: &'a MapConfig, rng: &'a mut ChaCha8Rng) -> Self {
        Self {
            cfg,
            rng,
            nodes: Vec::new(),
            n_grid: 0,
            edges: Vec::new(),
            refs: Vec::new(),
            trims: Vec::new(),
            driveway_plan: Vec::new(),
            lanes: Vec::new(),
            dirs: Vec::new(),
            edge_dirs: Vec::new(),
            roads: Vec::new(),
            crosswalks: Vec::new(),
            lines: Vec::new(),
            parking: Vec::new(),
            lane_len_total: 0.0,
            node_corners: Vec::new(),
            driveways: Vec::new(),
            connectors_at: Vec::new(),
        }
    }

    /// Whether node `v` is the border end of a stub.
    fn is_stub(&self, v: usize) -> bool {
        v >= self.n_grid
    }
}

/// Builds a network and its map (the stages in the module docs, in order).
pub(crate) fn generate(cfg: &MapConfig, rng: &mut ChaCha8Rng) -> Result<Network, String> {
    let mut b = NetworkBuilder::new(cfg, rng);
    b.nodes();
    b.streets();
    b.lanes()?;
    b.driveways();
    b.intersections();
    b.conflicts();
    b.map()
}

impl Network {
    /// The lane of direction `dir`, lane index `idx`, in the section after `section` (if any).
    pub fn next_section(&self, dir: usize, section: usize, idx: usize) -> Option<usize> {
        self.dirs[dir].sections.get(section + 1).and_then(|s| s.get(idx)).copied()
    }

    /// Remaining street length from station `s` of road lane `lane` to its direction's end.
    pub fn dist_to_dir_end(&self, lane: usize, s: f64) -> f64 {
        let mut d = self.lanes[lane].path.len - s;
        if let Role::Road { dir, section, idx } = self.lanes[lane].role {
            for sec in &self.dirs[dir].sections[section + 1..] {
                d += self.lanes[sec[idx]].path.len;
            }
        }
        d
    }
}
