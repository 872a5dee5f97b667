//! Scanline fills of polygons into a planar (CHW) RGB raster, exact colours, no anti-aliasing.
//!
//! Sampling rule (the same as GPU rasterizers use): pixel `(c, r)` is painted when its centre
//! `(c + 0.5, r + 0.5)` lies inside the shape; a centre exactly on an edge belongs to the shape when the
//! edge is a left or top edge (half-open spans `[x_left, x_right)` on rows `[y_top, y_bottom)`), so two
//! shapes sharing an edge paint each pixel once.

use actorcast_scene::DVec2;

use crate::config::Rgb;

/// A planar RGB raster of `n` × `n` pixels borrowed from a batch.
pub(crate) struct Canvas<'a> {
    data: &'a mut [u8],
    n: usize,
    plane: usize,
}

/// One non-horizontal polygon edge, for the general (non-zero winding) fill.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Edge {
    /// First row whose centre the edge crosses (clipped to the raster).
    r0: i32,
    /// One past the last such row (clipped).
    r1: i32,
    /// x at `y0`, and its slope.
    x0: f64,
    y0: f64,
    dxdy: f64,
    /// Winding contribution (±1) of the edge when crossed left to right.
    w: i32,
}

/// Reusable buffers of the general polygon fill.
#[derive(Debug, Default)]
pub(crate) struct FillScratch {
    pub edges: Vec<Edge>,
    pub active: Vec<u32>,
    pub xs: Vec<(f64, u32)>,
}

/// First row (or column) index whose centre is ≥ `y`, clamped to `[0, n]`: `⌈y − ½⌉`.
///
/// Written without `f64::ceil`, which compiles to a libm call on baseline x86-64 (no SSE4.1) and showed
/// up in profiles: with `t` clamped to `[−1, n]` and `b = n + 2`, `b − t > 0`, so truncation is floor and
/// `⌈t⌉ = b − ⌊b − t⌋`. `b − t` is exact for every `t` a pixel centre can tie with (multiples of 2⁻⁴⁰ and
/// coarser), so edge ties keep the half-open rule; NaN gives 0.
#[inline(always)]
fn first_center(y: f64, n: usize) -> usize {
    let nf = n as f64;
    let t = y - 0.5;
    // NaN fails `t >= -1` and becomes −1 (→ 0).
    let t = if t >= -1.0 { if t > nf { nf } else { t } } else { -1.0 };
    let b = nf + 2.0;
    let c = (b as i64) - ((b - t) as i64);
    c.max(0) as usize
}

impl<'a> Canvas<'a> {
    /// Borrows a 3 · n · n planar raster; `None` when the slice has another length.
    pub fn new(data: &'a mut [u8], n: usize) -> Option<Self> {
        (data.len() == 3 * n * n).then_some(Self { data, n, plane: n * n })
    }

    /// Fills the whole raster with one colour.
    pub fn clear(&mut self, c: Rgb) {
        let p = self.plane;
        for (ch, v) in c.iter().enumerate() {
            self.data[ch * p..(ch + 1) * p].fill(*v);
        }
    }

    /// Fills columns `x0..x1` of row `row` (caller guarantees `x0 <= x1 <= n`, `row < n`).
    #[inline(always)]
    fn span(&mut self, row: usize, x0: usize, x1: usize, c: Rgb) {
        let o = row * self.n;
        let p = self.plane;
        let (a, b) = (o + x0, o + x1);
        if b - a <= 4 {
            // Lines are 1–2 px wide: a few direct stores beat three `memset` calls.
            for i in a..b {
                self.data[i] = c[0];
                self.data[p + i] = c[1];
                self.data[2 * p + i] = c[2];
            }
            return;
        }
        self.data[a..b].fill(c[0]);
        self.data[p + a..p + b].fill(c[1]);
        self.data[2 * p + a..2 * p + b].fill(c[2]);
    }

    /// Fills the span of continuous x `[xl, xr)` on row `row`.
    #[inline(always)]
    fn span_f(&mut self, row: usize, xl: f64, xr: f64, c: Rgb) {
        let (a, b) = (first_center(xl, self.n), first_center(xr, self.n));
        if a < b {
            self.span(row, a, b, c);
        }
    }

    /// Fills a convex polygon (pixel coordinates, either winding, at most 8 vertices; more are ignored).
    /// Returns whether any row was touched. Non-finite vertices draw nothing.
    pub fn fill_convex(&mut self, v: &[DVec2], c: Rgb) -> bool {
        let m = v.len().min(8);
        if m < 3 {
            return false;
        }
        let v = &v[..m];
        if !v.iter().all(|p| p.is_finite()) {
            return false;
        }
        let (mut lo, mut hi) = (v[0], v[0]);
        for p in &v[1..] {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        let nf = self.n as f64;
        if !(hi.x > 0.0 && lo.x < nf && hi.y > 0.0 && lo.y < nf) {
            return false;
        }
        // Precompute the non-horizontal edges: (y_top, y_bottom, x at y_top, dx/dy).
        let mut edges = [(0.0f64, 0.0f64, 0.0f64, 0.0f64); 8];
        let mut ne = 0;
        for i in 0..m {
            let (a, b) = (v[i], v[(i + 1) % m]);
            if a.y == b.y {
                continue;
            }
            let (t, bt) = if a.y < b.y { (a, b) } else { (b, a) };
            edges[ne] = (t.y, bt.y, t.x, (bt.x - t.x) / (bt.y - t.y));
            ne += 1;
        }
        let edges = &edges[..ne];
        let (r0, r1) = (first_center(lo.y, self.n), first_center(hi.y, self.n));
        for r in r0..r1 {
            let yc = r as f64 + 0.5;
            let (mut xl, mut xr) = (f64::INFINITY, f64::NEG_INFINITY);
            for &(y0, y1, x0, s) in edges {
                if yc >= y0 && yc < y1 {
                    let x = x0 + (yc - y0) * s;
                    xl = xl.min(x);
                    xr = xr.max(x);
                }
            }
            if xl < xr {
                self.span_f(r, xl, xr, c);
            }
        }
        r0 < r1
    }

    /// Fills a parallelogram `v[0] v[1] v[2] v[3]` (pixel coordinates, either winding; `v[0]v[1] ∥ v[3]v[2]`
    /// and `v[1]v[2] ∥ v[0]v[3]`), the shape of every line-segment quad and actor box after the affine
    /// world → pixel map. Paints exactly the pixels [`fill_convex`](Self::fill_convex) paints (the same
    /// centre-sampling rule), but intersects two strips per row instead of walking four edges: per row two
    /// multiply-adds and a min/max. Returns whether any row was touched. Non-finite vertices draw nothing.
    pub fn fill_parallelogram(&mut self, v: &[DVec2; 4], c: Rgb) -> bool {
        if !v.iter().all(|p| p.is_finite()) {
            return false;
        }
        let lo = v[0].min(v[1]).min(v[2]).min(v[3]);
        let hi = v[0].max(v[1]).max(v[2]).max(v[3]);
        let nf = self.n as f64;
        if !(hi.x > 0.0 && lo.x < nf && hi.y > 0.0 && lo.y < nf) {
            return false;
        }
        let (mut r0, mut r1) = (first_center(lo.y, self.n), first_center(hi.y, self.n));
        // Strip i: the band between the line through `p` with direction `d` and its parallel through `q`.
        // Its x-interval on row centre y is [a + s·y, a + s·y + w]. A horizontal band limits rows instead.
        let mut strip = |p: DVec2, q: DVec2, d: DVec2| -> (f64, f64, f64) {
            if d.y == 0.0 {
                let (y0, y1) = (p.y.min(q.y), p.y.max(q.y));
                r0 = r0.max(first_center(y0, self.n));
                r1 = r1.min(first_center(y1, self.n));
                // A finite all-covering interval (±1e300): no ∞ − ∞ in the row loop.
                return (-1e300, 0.0, 2e300);
            }
            let s = d.x / d.y;
            let w = (q.x - p.x) - (q.y - p.y) * s;
            (p.x - p.y * s + w.min(0.0), s, w.abs())
        };
        let (a1, s1, w1) = strip(v[0], v[3], v[1] - v[0]);
        let (a2, s2, w2) = strip(v[1], v[0], v[2] - v[1]);
        let mut any = false;
        for r in r0..r1 {
            let yc = r as f64 + 0.5;
            let (l1, l2) = (a1 + s1 * yc, a2 + s2 * yc);
            let (r1x, r2x) = (l1 + w1, l2 + w2);
            // Plain compares (all finite here): `f64::max` / `min` would add NaN handling per row.
            let xl = if l1 > l2 { l1 } else { l2 };
            let xr = if r1x < r2x { r1x } else { r2x };
            if xl < xr {
                self.span_f(r, xl, xr, c);
                any = true;
            }
        }
        any
    }

    /// Fills a simple polygon (any shape) given in pixel coordinates. Returns whether any row was touched.
    #[cfg(test)]
    pub fn fill_polygon(&mut self, v: &[DVec2], c: Rgb, s: &mut FillScratch) -> bool {
        self.fill_polygons(v, &[(0, v.len())], c, s)
    }

    /// Fills the union of simple polygons `pts[a..b]` for each `(a, b)` in `rings` (pixel coordinates), all
    /// in one colour, with one active-edge scanline pass under the non-zero winding rule. Every ring is
    /// simple, so its winding number is ±1 inside and 0 outside; one affine map flips every ring's
    /// orientation alike, but rings may arrive in either orientation, so each ring's edges are counted
    /// with the sign of its own area: the winding sum is then the number of rings covering a point, and a
    /// pixel is painted exactly when its centre lies in any ring — the pixels that filling the rings one by
    /// one would paint, each written once. A ring with a non-finite vertex is skipped. Returns whether any
    /// row was touched.
    pub fn fill_polygons(&mut self, pts: &[DVec2], rings: &[(usize, usize)], c: Rgb, s: &mut FillScratch) -> bool {
        let n = self.n;
        s.edges.clear();
        for &(a, b) in rings {
            let v = &pts[a..b];
            let m = v.len();
            if m < 3 || !v.iter().all(|p| p.is_finite()) {
                continue;
            }
            let area2: f64 = (0..m).map(|i| v[i].perp_dot(v[(i + 1) % m])).sum();
            let sign = if area2 < 0.0 { -1 } else { 1 };
            for i in 0..m {
                let (a, b) = (v[i], v[(i + 1) % m]);
                if a.y == b.y {
                    continue;
                }
                let (t, bt, w) = if a.y < b.y { (a, b, sign) } else { (b, a, -sign) };
                let (r0, r1) = (first_center(t.y, n), first_center(bt.y, n));
                if r0 >= r1 {
                    continue;
                }
                s.edges.push(Edge { r0: r0 as i32, r1: r1 as i32, x0: t.x, y0: t.y, dxdy: (bt.x - t.x) / (bt.y - t.y), w });
            }
        }
        if s.edges.len() < 2 {
            return false;
        }
        s.edges.sort_unstable_by_key(|e| e.r0);
        let rmin = s.edges[0].r0;
        let rmax = s.edges.iter().map(|e| e.r1).max().unwrap_or(rmin);
        s.active.clear();
        let mut next = 0usize;
        for r in rmin..rmax {
            while next < s.edges.len() && s.edges[next].r0 <= r {
                s.active.push(next as u32);
                next += 1;
            }
            let edges = &s.edges;
            s.active.retain(|&e| edges[e as usize].r1 > r);
            let yc = r as f64 + 0.5;
            s.xs.clear();
            s.xs.extend(s.active.iter().map(|&e| {
                let ed = &edges[e as usize];
                (ed.x0 + (yc - ed.y0) * ed.dxdy, e)
            }));
            // The active list stays in last row's x order, so this insertion sort is nearly linear.
            for i in 1..s.xs.len() {
                let mut j = i;
                while j > 0 && s.xs[j - 1].0 > s.xs[j].0 {
                    s.xs.swap(j - 1, j);
                    j -= 1;
                }
            }
            s.active.clear();
            s.active.extend(s.xs.iter().map(|x| x.1));
            let row = r as usize;
            let mut winding = 0i32;
            let mut span_start = 0.0;
            for &(x, e) in &s.xs {
                let before = winding;
                winding += edges[e as usize].w;
                if before == 0 && winding != 0 {
                    span_start = x;
                } else if before != 0 && winding == 0 {
                    let (a, b) = (first_center(span_start, n), first_center(x, n));
                    if a < b {
                        self.span(row, a, b, c);
                    }
                }
            }
        }
        rmin < rmax
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn count(c: &[u8], n: usize, v: u8) -> usize {
        c[..n * n].iter().filter(|&&x| x == v).count()
    }

    #[test]
    fn first_center_is_ceil() {
        for &(y, n) in &[(0.0, 10), (0.5, 10), (0.50001, 10), (3.2, 10), (-7.0, 10), (1e30, 10), (9.6, 10), (10.4, 10), (-0.49, 10)] {
            let want = (y - 0.5f64).ceil().clamp(0.0, n as f64) as usize;
            assert_eq!(first_center(y, n), want, "y = {y}");
        }
        assert_eq!(first_center(f64::NAN, 10), 0);
    }

    #[test]
    fn axis_aligned_square_exact() {
        let n = 10;
        let mut buf = vec![0u8; 3 * n * n];
        let mut cv = Canvas::new(&mut buf, n).unwrap();
        let sq = [DVec2::new(2.0, 3.0), DVec2::new(6.0, 3.0), DVec2::new(6.0, 5.0), DVec2::new(2.0, 5.0)];
        cv.fill_convex(&sq, [9, 9, 9]);
        assert_eq!(count(&buf, n, 9), 8);
        let mut buf2 = vec![0u8; 3 * n * n];
        let mut cv = Canvas::new(&mut buf2, n).unwrap();
        cv.fill_polygon(&sq, [9, 9, 9], &mut FillScratch::default());
        assert_eq!(buf, buf2);
    }

    #[test]
    fn shared_edge_paints_once() {
        // Two triangles of a square: total area equals the square's.
        let n = 16;
        let mut buf = vec![0u8; 3 * n * n];
        let mut cv = Canvas::new(&mut buf, n).unwrap();
        let (a, b, c, d) = (DVec2::new(1.3, 1.7), DVec2::new(13.1, 2.2), DVec2::new(12.6, 14.9), DVec2::new(0.9, 13.0));
        cv.fill_convex(&[a, b, c], [1, 0, 0]);
        cv.fill_convex(&[a, c, d], [2, 0, 0]);
        let tri = count(&buf, n, 1) + count(&buf, n, 2);
        let mut buf2 = vec![0u8; 3 * n * n];
        let mut cv = Canvas::new(&mut buf2, n).unwrap();
        cv.fill_convex(&[a, b, c, d], [1, 0, 0]);
        assert_eq!(tri, count(&buf2, n, 1));
    }

    #[test]
    fn parallelogram_matches_convex_fill() {
        // Random thin quads, boxes, axis-aligned and tilted, partly outside: both fills paint the same pixels.
        let n = 40;
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut rnd = |lo: f64, hi: f64| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            lo + (hi - lo) * ((seed >> 11) as f64 / (1u64 << 53) as f64)
        };
        let mut differing = 0usize;
        let mut painted = 0usize;
        for i in 0..2000 {
            let c = DVec2::new(rnd(-5.0, 45.0), rnd(-5.0, 45.0));
            let ang = if i % 4 == 0 { 0.0 } else { rnd(0.0, std::f64::consts::TAU) };
            let f = DVec2::from_angle(ang);
            let (hl, hw) = (rnd(0.3, 15.0), rnd(0.3, 4.0));
            let (a, b) = (f * hl, f.perp() * hw);
            let v = [c + a + b, c - a + b, c - a - b, c + a - b];
            let mut b1 = vec![0u8; 3 * n * n];
            let mut b2 = vec![0u8; 3 * n * n];
            let t1 = Canvas::new(&mut b1, n).unwrap().fill_convex(&v, [3, 4, 5]);
            let t2 = Canvas::new(&mut b2, n).unwrap().fill_parallelogram(&v, [3, 4, 5]);
            differing += b1.iter().zip(&b2).filter(|(x, y)| x != y).count();
            painted += count(&b1, n, 3);
            if count(&b1, n, 3) > 0 {
                assert!(t1 && t2, "quad {i}: touched rows reported");
            }
            // Axis-aligned boxes (every golden test's actor) agree exactly.
            if ang == 0.0 {
                assert_eq!(b1, b2, "axis-aligned quad {i}");
            }
        }
        assert!(painted > 50_000, "the cases paint pixels: {painted}");
        // Only pixel centres within rounding of an edge may differ.
        assert!(differing * 100_000 < painted * 3, "{differing} differing channel values of {painted} painted pixels");
        let mut b = vec![0u8; 3 * n * n];
        let nan = [DVec2::new(f64::NAN, 0.0), DVec2::new(3.0, 3.0), DVec2::new(0.0, 3.0), DVec2::new(1.0, 1.0)];
        assert!(!Canvas::new(&mut b, n).unwrap().fill_parallelogram(&nan, [1, 1, 1]));
        assert!(b.iter().all(|&x| x == 0));
    }

    #[test]
    fn union_fill_equals_one_by_one() {
        // Overlapping rings of both orientations, some partly outside: one union pass paints exactly the
        // pixels of filling each ring in turn.
        let n = 48;
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = |lo: f64, hi: f64| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            lo + (hi - lo) * ((seed >> 11) as f64 / (1u64 << 53) as f64)
        };
        for case in 0..200 {
            let mut pts = Vec::new();
            let mut rings = Vec::new();
            for _ in 0..1 + case % 7 {
                // A star-shaped (hence simple) ring around a random centre, random orientation.
                let c = DVec2::new(rnd(-10.0, 58.0), rnd(-10.0, 58.0));
                let m = 3 + (rnd(0.0, 9.0) as usize);
                let a = pts.len();
                let mut ring: Vec<DVec2> = (0..m)
                    .map(|k| {
                        let ang = (k as f64 + rnd(0.0, 0.8)) / m as f64 * std::f64::consts::TAU;
                        c + DVec2::from_angle(ang) * rnd(2.0, 25.0)
                    })
                    .collect();
                if rnd(0.0, 1.0) < 0.5 {
                    ring.reverse();
                }
                pts.extend(ring);
                rings.push((a, pts.len()));
            }
            let mut one = vec![0u8; 3 * n * n];
            let mut cv = Canvas::new(&mut one, n).unwrap();
            let mut fs = FillScratch::default();
            for &(a, b) in &rings {
                cv.fill_polygon(&pts[a..b], [9, 8, 7], &mut fs);
            }
            let mut union = vec![0u8; 3 * n * n];
            Canvas::new(&mut union, n).unwrap().fill_polygons(&pts, &rings, [9, 8, 7], &mut fs);
            assert_eq!(one, union, "case {case}");
        }
    }

    #[test]
    fn concave_polygon_even_odd() {
        let n = 10;
        let mut buf = vec![0u8; 3 * n * n];
        let mut cv = Canvas::new(&mut buf, n).unwrap();
        // An L: 4×4 square minus its top-right 2×2 quarter.
        let l = [(1.0, 1.0), (3.0, 1.0), (3.0, 3.0), (5.0, 3.0), (5.0, 5.0), (1.0, 5.0)].map(|(x, y)| DVec2::new(x, y));
        cv.fill_polygon(&l, [7, 7, 7], &mut FillScratch::default());
        assert_eq!(count(&buf, n, 7), 12);
        assert_eq!(buf[n + 3], 0);
    }

    #[test]
    fn clipped_and_nan_safe() {
        let n = 8;
        let mut buf = vec![0u8; 3 * n * n];
        let mut cv = Canvas::new(&mut buf, n).unwrap();
        let big = [DVec2::new(-1e12, -1e12), DVec2::new(1e12, -1e12), DVec2::new(1e12, 1e12), DVec2::new(-1e12, 1e12)];
        cv.fill_convex(&big, [5, 5, 5]);
        let nan = [DVec2::new(f64::NAN, 0.0), DVec2::new(3.0, 3.0), DVec2::new(0.0, 3.0)];
        assert!(!cv.fill_convex(&nan, [1, 1, 1]));
        assert!(!cv.fill_polygon(&nan, [1, 1, 1], &mut FillScratch::default()));
        assert_eq!(count(&buf, n, 5), n * n);
    }
}
