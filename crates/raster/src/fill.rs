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

/// One non-horizontal polygon edge, for the general (even-odd) fill.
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
}

/// Reusable buffers of the general polygon fill.
#[derive(Debug, Default)]
pub(crate) struct FillScratch {
    pub edges: Vec<Edge>,
    pub active: Vec<u32>,
    pub xs: Vec<f64>,
}

/// First row (or column) index whose centre is ≥ `y`, clamped to `[0, n]`.
///
/// Written without `f64::ceil`, which compiles to a libm call on baseline x86-64 (no SSE4.1) and
/// showed up in profiles.
#[inline]
fn first_center(y: f64, n: usize) -> usize {
    // Clamping first keeps the integer conversion exact; NaN clamps to … NaN, and `as` maps it to 0.
    let t = (y - 0.5).clamp(-1.0, n as f64);
    let i = t as i64; // truncation toward zero
    let c = if (i as f64) < t { i + 1 } else { i };
    c.clamp(0, n as i64) as usize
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
    #[inline]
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
    #[inline]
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

    /// Fills a simple polygon (any shape, even-odd rule) given in pixel coordinates, with an active-edge
    /// scanline. Returns whether any row was touched.
    pub fn fill_polygon(&mut self, v: &[DVec2], c: Rgb, s: &mut FillScratch) -> bool {
        let m = v.len();
        if m < 3 {
            return false;
        }
        let n = self.n;
        s.edges.clear();
        for i in 0..m {
            let (a, b) = (v[i], v[(i + 1) % m]);
            if !(a.is_finite() && b.is_finite()) {
                return false;
            }
            if a.y == b.y {
                continue;
            }
            let (t, bt) = if a.y < b.y { (a, b) } else { (b, a) };
            let (r0, r1) = (first_center(t.y, n), first_center(bt.y, n));
            if r0 >= r1 {
                continue;
            }
            s.edges.push(Edge { r0: r0 as i32, r1: r1 as i32, x0: t.x, y0: t.y, dxdy: (bt.x - t.x) / (bt.y - t.y) });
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
            for &e in &s.active {
                let e = &edges[e as usize];
                s.xs.push(e.x0 + (yc - e.y0) * e.dxdy);
            }
            // Few crossings per row: insertion sort.
            for i in 1..s.xs.len() {
                let mut j = i;
                while j > 0 && s.xs[j - 1] > s.xs[j] {
                    s.xs.swap(j - 1, j);
                    j -= 1;
                }
            }
            let row = r as usize;
            for pair in s.xs.chunks_exact(2) {
                let (a, b) = (first_center(pair[0], n), first_center(pair[1], n));
                if a < b {
                    self.span(row, a, b, c);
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
