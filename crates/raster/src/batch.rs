use crate::config::RasterConfig;
use crate::error::RasterError;

/// N rasters, layout N × 3 × size × size `u8`, planar (CHW): channel 0 = R, 1 = G, 2 = B; row 0 = top of
/// the image (the actor's forward direction is up); column 0 = left. Byte `((i · 3 + c) · size + row) · size + col`
/// is channel `c` of pixel (`col`, `row`) of raster `i`. This is the layout a CNN input tensor
/// `[N, 3, size, size]` takes directly (divide by 255 for [0, 1] floats).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RasterBatch {
    size: usize,
    len: usize,
    data: Vec<u8>,
}

impl RasterBatch {
    /// An empty batch for rasters of `cfg.size`.
    pub fn new(cfg: &RasterConfig) -> Self {
        Self::with_size(cfg.size)
    }

    /// An empty batch for rasters of `size` × `size` pixels.
    pub fn with_size(size: usize) -> Self {
        Self { size, len: 0, data: Vec::new() }
    }

    /// Number of rasters.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the batch holds no raster.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Image side, pixels.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Bytes of one raster: 3 · size².
    pub fn raster_len(&self) -> usize {
        3 * self.size * self.size
    }

    /// All rasters, N × 3 × size × size.
    pub fn as_slice(&self) -> &[u8] {
        &self.data
    }

    /// All rasters, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// Consumes the batch, returning its bytes.
    pub fn into_vec(self) -> Vec<u8> {
        self.data
    }

    /// Sets the size and length, reusing the allocation (new bytes are zero; kept bytes are left as they were).
    pub fn resize(&mut self, size: usize, len: usize) {
        self.size = size;
        self.len = len;
        self.data.resize(len * 3 * size * size, 0);
    }

    /// Raster `i`: 3 × size × size bytes. Panics when `i >= len()`, like slice indexing; see [`RasterBatch::get`].
    pub fn raster(&self, i: usize) -> &[u8] {
        let n = self.raster_len();
        &self.data[i * n..(i + 1) * n]
    }

    /// Raster `i`, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<&[u8]> {
        let n = self.raster_len();
        (i < self.len).then(|| &self.data[i * n..(i + 1) * n])
    }

    /// Raster `i`, mutable (e.g. to overlay trajectories with [`draw_trajectory`](crate::draw_trajectory)).
    pub fn raster_mut(&mut self, i: usize) -> Option<&mut [u8]> {
        let n = self.raster_len();
        (i < self.len).then(|| &mut self.data[i * n..(i + 1) * n])
    }

    /// Raster `i` as an 8-bit RGB PNG (for people).
    pub fn to_png(&self, i: usize) -> Result<Vec<u8>, RasterError> {
        let r = self.get(i).ok_or(RasterError::Index { index: i, len: self.len })?;
        planar_to_png(r, self.size, self.size)
    }
}

/// Interleaves one planar (3 × h × w) raster into RGB rows (h × w × 3).
pub fn planar_to_interleaved(raster: &[u8], width: usize, height: usize) -> Result<Vec<u8>, RasterError> {
    let plane = width * height;
    if raster.len() != 3 * plane {
        return Err(RasterError::Buffer { what: "planar raster", expected: 3 * plane, got: raster.len() });
    }
    let mut rgb = vec![0u8; 3 * plane];
    for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
        px[0] = raster[i];
        px[1] = raster[plane + i];
        px[2] = raster[2 * plane + i];
    }
    Ok(rgb)
}

/// Encodes interleaved RGB rows as a PNG.
pub fn rgb_to_png(rgb: &[u8], width: usize, height: usize) -> Result<Vec<u8>, RasterError> {
    if rgb.len() != 3 * width * height {
        return Err(RasterError::Buffer { what: "RGB image", expected: 3 * width * height, got: rgb.len() });
    }
    let (w, h) = (
        u32::try_from(width).map_err(|e| RasterError::Png(e.to_string()))?,
        u32::try_from(height).map_err(|e| RasterError::Png(e.to_string()))?,
    );
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(|e| RasterError::Png(e.to_string()))?;
        writer.write_image_data(rgb).map_err(|e| RasterError::Png(e.to_string()))?;
        writer.finish().map_err(|e| RasterError::Png(e.to_string()))?;
    }
    Ok(out)
}

/// Encodes one planar raster (3 × h × w) as an RGB PNG.
pub fn planar_to_png(raster: &[u8], width: usize, height: usize) -> Result<Vec<u8>, RasterError> {
    rgb_to_png(&planar_to_interleaved(raster, width, height)?, width, height)
}

/// A grid of rasters (`cols` per row, `gap` background pixels between them) as one interleaved RGB image;
/// returns `(rgb, width, height)`. For contact sheets.
pub fn contact_sheet(
    rasters: &[&[u8]],
    size: usize,
    cols: usize,
    gap: usize,
    gap_color: [u8; 3],
) -> Result<(Vec<u8>, usize, usize), RasterError> {
    let cols = cols.max(1).min(rasters.len().max(1));
    let rows = rasters.len().div_ceil(cols).max(1);
    let (w, h) = (cols * size + (cols + 1) * gap, rows * size + (rows + 1) * gap);
    let mut img: Vec<u8> = std::iter::repeat_n(gap_color, w * h).flatten().collect();
    let plane = size * size;
    for (i, r) in rasters.iter().enumerate() {
        if r.len() != 3 * plane {
            return Err(RasterError::Buffer { what: "contact sheet raster", expected: 3 * plane, got: r.len() });
        }
        let (x0, y0) = (gap + (i % cols) * (size + gap), gap + (i / cols) * (size + gap));
        for y in 0..size {
            for x in 0..size {
                let o = ((y0 + y) * w + x0 + x) * 3;
                let p = y * size + x;
                img[o] = r[p];
                img[o + 1] = r[plane + p];
                img[o + 2] = r[2 * plane + p];
            }
        }
    }
    Ok((img, w, h))
}
