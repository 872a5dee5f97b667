//! Ear-clipping triangulation of the map's polygons (no T-junctions, so the GPU leaves no cracks).

use actorcast_scene::DVec2;

/// Ear-clipping triangulation of a simple polygon (either winding), as vertex indices, three per
/// triangle; `None` when no ear can be found (numerically degenerate input).
pub(crate) fn ear_clip(pts: &[DVec2]) -> Option<Vec<u32>> {
    let n = pts.len();
    if n < 3 || u32::try_from(n).is_err() {
        return None;
    }
    let area2: f64 = (0..n).map(|i| pts[i].perp_dot(pts[(i + 1) % n])).sum();
    let mut ring: Vec<u32> = (0..n as u32).collect();
    if area2 < 0.0 {
        ring.reverse();
    }
    let mut out = Vec::with_capacity(3 * (n - 2));
    let p = |i: u32| pts[i as usize];
    let mut i = 0usize;
    let mut since_ear = 0usize;
    while ring.len() > 3 {
        let m = ring.len();
        let (a, b, c) = (ring[(i + m - 1) % m], ring[i % m], ring[(i + 1) % m]);
        let (pa, pb, pc) = (p(a), p(b), p(c));
        let cross = (pb - pa).perp_dot(pc - pb);
        let mut ear = false;
        if cross == 0.0 {
            // Collinear (straight or spike) vertex: dropping it leaves the filled area unchanged.
            ring.remove(i % m);
            since_ear = 0;
            i %= ring.len();
            continue;
        }
        if cross > 0.0 {
            ear = ring.iter().all(|&k| {
                if k == a || k == b || k == c {
                    return true;
                }
                let q = p(k);
                if q == pa || q == pb || q == pc {
                    return true;
                }
                let (d1, d2, d3) = ((pb - pa).perp_dot(q - pa), (pc - pb).perp_dot(q - pb), (pa - pc).perp_dot(q - pc));
                !(d1 >= 0.0 && d2 >= 0.0 && d3 >= 0.0)
            });
        }
        if ear {
            out.extend_from_slice(&[a, b, c]);
            ring.remove(i % m);
            since_ear = 0;
            i %= ring.len();
        } else {
            since_ear += 1;
            if since_ear > ring.len() {
                return None;
            }
            i = (i + 1) % m;
        }
    }
    out.extend_from_slice(&ring);
    Some(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn area(pts: &[DVec2], tris: &[u32]) -> f64 {
        tris.chunks(3)
            .map(|t| 0.5 * (pts[t[1] as usize] - pts[t[0] as usize]).perp_dot(pts[t[2] as usize] - pts[t[0] as usize]).abs())
            .sum()
    }

    #[test]
    fn ear_clip_l_shape_both_windings() {
        let mut l: Vec<DVec2> =
            [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)].iter().map(|&(x, y)| DVec2::new(x, y)).collect();
        let t = ear_clip(&l).unwrap();
        assert_eq!(t.len(), 12);
        assert!((area(&l, &t) - 3.0).abs() < 1e-12);
        l.reverse();
        let t = ear_clip(&l).unwrap();
        assert!((area(&l, &t) - 3.0).abs() < 1e-12);
        // A collinear vertex is dropped.
        let sq: Vec<DVec2> = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)].iter().map(|&(x, y)| DVec2::new(x, y)).collect();
        let t = ear_clip(&sq).unwrap();
        assert!((area(&sq, &t) - 4.0).abs() < 1e-12);
    }
}
