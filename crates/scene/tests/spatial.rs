//! The R-tree queries on a synthetic 5,000-lane city equal a brute-force scan.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;

use actorcast_scene::{DVec2, LineKind, Map, MapElement, MapLine, OrientedRect, Polygon, grid_city_lanes, point_segment_distance};

/// A 50 × 50 grid of 100 m blocks: one eastbound lane along each block's south edge and one
/// northbound along its west edge (5,000 lanes, each a slightly bent 3-point centerline with
/// boundaries ±1.75 m), a road polygon and a crosswalk per 5 × 5 district, and a road edge per row.
fn city() -> Map {
    let n = 50;
    let b = 100.0;
    let lanes = grid_city_lanes(n, b);
    let mut roads = Vec::new();
    let mut crosswalks = Vec::new();
    for i in 0..n / 5 {
        for j in 0..n / 5 {
            let o = DVec2::new(i as f64 * 500.0, j as f64 * 500.0);
            roads.push(Polygon::new(vec![o, o + DVec2::new(480.0, 10.0), o + DVec2::new(470.0, 490.0), o + DVec2::new(-5.0, 470.0)]));
            crosswalks.push(Polygon::new(vec![
                o + DVec2::new(-3.0, -3.0),
                o + DVec2::new(3.0, -3.0),
                o + DVec2::new(3.0, 3.0),
                o + DVec2::new(-3.0, 3.0),
            ]));
        }
    }
    let lines = (0..n)
        .map(|j| MapLine {
            kind: LineKind::RoadEdge,
            points: vec![DVec2::new(-10.0, j as f64 * b + 5.0), DVec2::new(5000.0, j as f64 * b + 7.0)],
        })
        .collect();
    Map::new(roads, crosswalks, lanes, lines).unwrap()
}

fn bounds(pts: &[DVec2]) -> Option<(DVec2, DVec2)> {
    let f = *pts.first()?;
    Some(pts.iter().fold((f, f), |(lo, hi), p| (lo.min(*p), hi.max(*p))))
}

fn polyline_distance(p: DVec2, pts: &[DVec2]) -> f64 {
    match pts.len() {
        0 => f64::INFINITY,
        1 => pts[0].distance(p),
        _ => pts.windows(2).map(|w| point_segment_distance(p, w[0], w[1])).fold(f64::INFINITY, f64::min),
    }
}

/// Every element with the points of its geometry, in [`MapElement`] order.
fn elements(map: &Map) -> Vec<(MapElement, Vec<DVec2>)> {
    let mut v = Vec::new();
    v.extend(map.roads().iter().enumerate().map(|(i, p)| (MapElement::Road(i), p.points.clone())));
    v.extend(map.crosswalks().iter().enumerate().map(|(i, p)| (MapElement::Crosswalk(i), p.points.clone())));
    v.extend(map.lanes().iter().enumerate().map(|(i, l)| {
        let mut all = l.centerline.clone();
        all.extend(&l.left_boundary);
        all.extend(&l.right_boundary);
        (MapElement::Lane(i), all)
    }));
    v.extend(map.lines().iter().enumerate().map(|(i, l)| (MapElement::Line(i), l.points.clone())));
    v
}

/// Deterministic pseudo-random numbers in [0, 1) (SplitMix64), so the test needs no RNG crate.
struct Mix(u64);
impl Mix {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn city_queries_equal_brute_force() {
    let map = city();
    assert_eq!(map.lanes().len(), 5000);
    let all = elements(&map);
    let (lo, hi) = map.bounds().unwrap();
    assert!((lo - DVec2::new(-10.0, -3.0)).length() < 1e-9 && hi.x >= 5000.0 && hi.y >= 4900.0, "{lo} {hi}");
    let mut rng = Mix(2020);
    let mut hits = [0usize; 3];
    for q in 0..300 {
        let p = DVec2::new(rng.next() * 5200.0 - 100.0, rng.next() * 5200.0 - 100.0);
        // Raster-window-sized boxes (the paper's 30 m × 30 m field of view is 15 m half-extents) and some larger ones.
        let scale = if q % 10 == 0 { 8.0 } else { 1.0 };
        let rect = OrientedRect {
            center: p,
            heading: rng.next() * 7.0 - 3.5,
            half_length: scale * (5.0 + rng.next() * 20.0),
            half_width: scale * (5.0 + rng.next() * 15.0),
        };
        let (rlo, rhi) = rect.bounds();
        let brute: Vec<MapElement> = all
            .iter()
            .filter(|(_, pts)| bounds(pts).is_some_and(|(a, b)| a.x <= rhi.x && b.x >= rlo.x && a.y <= rhi.y && b.y >= rlo.y))
            .map(|(e, _)| *e)
            .collect();
        assert_eq!(map.query_rect(&rect), brute, "query_rect {q}");
        hits[0] += brute.len();

        let r = [0.5, 2.0, 5.0, 12.0, 60.0][q % 5];
        let mut brute: Vec<(usize, f64)> = map
            .lanes()
            .iter()
            .enumerate()
            .filter_map(|(i, l)| {
                let d = polyline_distance(p, &l.centerline);
                (d <= r).then_some((i, d))
            })
            .collect();
        brute.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        assert_eq!(map.lanes_within(p, r), brute, "lanes_within {q}");
        hits[1] += brute.len();

        let brute: BTreeSet<MapElement> = all
            .iter()
            .filter(|(e, pts)| match e {
                MapElement::Road(i) => polygon_near(&map.roads()[*i], p, r),
                MapElement::Crosswalk(i) => polygon_near(&map.crosswalks()[*i], p, r),
                MapElement::Lane(i) => {
                    let l = &map.lanes()[*i];
                    [&l.centerline, &l.left_boundary, &l.right_boundary].iter().any(|pl| polyline_distance(p, pl) <= r)
                }
                MapElement::Line(_) => polyline_distance(p, pts) <= r,
            })
            .map(|(e, _)| *e)
            .collect();
        assert_eq!(map.query_radius(p, r), brute.into_iter().collect::<Vec<_>>(), "query_radius {q}");
        hits[2] += 1;
    }
    // The queries are not vacuous: they return many elements in total.
    assert!(hits[0] > 1000 && hits[1] > 150, "{hits:?}"); // measured: 1512 and 294
}

fn polygon_near(poly: &Polygon, p: DVec2, r: f64) -> bool {
    let n = poly.points.len();
    poly.contains(p) || (0..n).any(|i| point_segment_distance(p, poly.points[i], poly.points[(i + 1) % n]) <= r)
}
