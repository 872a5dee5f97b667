//! PNG + SVG figures with `plotters`. Text uses DejaVu Sans embedded in the binary (the `dejavu`
//! crate, registered with plotters' `ab_glyph` font backend), so figures render on machines without
//! system fonts. PNGs are drawn into a memory buffer and encoded with `png`; both files are written
//! atomically.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use actorcast_scene::write_atomic;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use serde::{Deserialize, Serialize};

use crate::calibration::CalibrationReport;
use crate::error::MetricsError;
use crate::errors::ErrorKind;
use crate::evaluation::MetricsReport;
use crate::heatmap::ErrorHeatmap;
use crate::reliability::ReliabilityDiagram;

const FONT: &str = "sans-serif";

/// The two files a plot function writes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlotFiles {
    /// `<stem>.png`.
    pub png: PathBuf,
    /// `<stem>.svg`.
    pub svg: PathBuf,
}

/// Which map of an [`ErrorHeatmap`] to draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum HeatmapKind {
    /// |Along-track error| (Fig. 5 bottom).
    AlongTrack,
    /// |Cross-track error| (Fig. 5 top).
    CrossTrack,
}

fn ensure_fonts() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
                .and_then(|_| plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold()))
                .map_err(|_| "the embedded DejaVu Sans font could not be parsed".to_string())
        })
        .clone()
}

/// A figure drawable on any plotters backend.
trait Figure {
    fn size(&self) -> (u32, u32) {
        (900, 600)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn with_suffix(stem: &Path, ext: &str) -> PathBuf {
    let mut os = stem.as_os_str().to_os_string();
    os.push(".");
    os.push(ext);
    PathBuf::from(os)
}

fn render(fig: &impl Figure, stem: &Path) -> Result<PlotFiles, MetricsError> {
    let png_path = with_suffix(stem, "png");
    let svg_path = with_suffix(stem, "svg");
    let perr = |path: &Path| {
        let path = path.to_path_buf();
        move |reason: String| MetricsError::Plot { path: path.clone(), reason }
    };
    ensure_fonts().map_err(perr(&png_path))?;
    let (w, h) = fig.size();
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(perr(&png_path))?;
        root.present().map_err(s).map_err(perr(&png_path))?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().map_err(s).map_err(perr(&png_path))?;
        wr.write_image_data(&rgb).map_err(s).map_err(perr(&png_path))?;
        wr.finish().map_err(s).map_err(perr(&png_path))?;
    }
    write_atomic(&png_path, &png_bytes)?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(perr(&svg_path))?;
        root.present().map_err(s).map_err(perr(&svg_path))?;
    }
    write_atomic(&svg_path, svg.as_bytes())?;
    Ok(PlotFiles { png: png_path, svg: svg_path })
}

fn color(i: usize) -> RGBColor {
    // Colour-blind-friendly qualitative palette (Okabe & Ito 2008).
    const P: [RGBColor; 8] = [
        RGBColor(0, 114, 178),
        RGBColor(213, 94, 0),
        RGBColor(0, 158, 115),
        RGBColor(204, 121, 167),
        RGBColor(230, 159, 0),
        RGBColor(86, 180, 233),
        RGBColor(120, 120, 120),
        RGBColor(240, 228, 66),
    ];
    P[i % P.len()]
}

struct HorizonFig<'a> {
    report: &'a MetricsReport,
    kind: ErrorKind,
    title: &'a str,
}

impl Figure for HorizonFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(s)?;
        let k = self.kind;
        let pick = |h: &crate::HorizonMetrics| match k {
            ErrorKind::Displacement => h.displacement,
            ErrorKind::AlongTrack => h.along_track,
            ErrorKind::CrossTrack => h.cross_track,
        };
        let x_max = self.report.methods.iter().flat_map(|m| m.per_horizon.iter().map(|h| h.horizon_s)).fold(0.1, f64::max);
        let y_max = self
            .report
            .methods
            .iter()
            .flat_map(|m| m.per_horizon.iter().map(|h| pick(h).hi))
            .filter(|v| v.is_finite())
            .fold(0.05, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, (FONT, 24))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(65)
            .build_cartesian_2d(0f64..x_max, 0f64..y_max)
            .map_err(s)?;
        chart
            .configure_mesh()
            .x_desc("Prediction horizon [s]")
            .y_desc(format!("{} error [m]", k.label()))
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()
            .map_err(s)?;
        for (i, m) in self.report.methods.iter().enumerate() {
            let c = color(i);
            let mut band: Vec<(f64, f64)> = m.per_horizon.iter().map(|h| (h.horizon_s, pick(h).hi)).collect();
            band.extend(m.per_horizon.iter().rev().map(|h| (h.horizon_s, pick(h).lo)));
            chart.draw_series(std::iter::once(Polygon::new(band, c.mix(0.2).filled()))).map_err(s)?;
            let label = format!("{} (mean {:.2} m)", m.name, m.table_value(k).mean);
            chart
                .draw_series(LineSeries::new(m.per_horizon.iter().map(|h| (h.horizon_s, pick(h).mean)), c.stroke_width(2)))
                .map_err(s)?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 15))
            .draw()
            .map_err(s)?;
        Ok(())
    }
}

/// Error vs horizon (Fig. 6): one curve per method in `report`, mean with its shaded confidence band,
/// x = horizon in seconds, y = the chosen error in metres. Writes `<stem>.png` and `<stem>.svg`.
pub fn plot_error_vs_horizon(report: &MetricsReport, kind: ErrorKind, title: &str, stem: &Path) -> Result<PlotFiles, MetricsError> {
    if report.methods.is_empty() {
        return Err(MetricsError::Plot { path: with_suffix(stem, "png"), reason: "the report holds no methods".into() });
    }
    render(&HorizonFig { report, kind, title }, stem)
}

struct ReliabilityFig<'a> {
    curves: &'a [(&'a str, &'a ReliabilityDiagram)],
    title: &'a str,
}

/// One reliability chart on `area`: the diagonal, then each `(colour index, legend label, diagram)`
/// as a line with markers, the legend in the upper left.
fn reliability_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    (caption, caption_px): (&str, u32),
    (x_desc, y_desc): (&str, &str),
    curves: &[(usize, String, &ReliabilityDiagram)],
) -> Result<(), String> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, caption_px))
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(65)
        .build_cartesian_2d(0f64..1f64, 0f64..1f64)
        .map_err(s)?;
    chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).label_style((FONT, 15)).axis_desc_style((FONT, 16)).draw().map_err(s)?;
    chart
        .draw_series(DashedLineSeries::new(vec![(0.0, 0.0), (1.0, 1.0)], 8, 6, BLACK.stroke_width(1)))
        .map_err(s)?
        .label("perfect calibration")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLACK.stroke_width(1)));
    for (i, label, d) in curves {
        let c = color(*i);
        let pts: Vec<(f64, f64)> = d.expected.iter().copied().zip(d.observed.iter().copied()).filter(|(_, o)| o.is_finite()).collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(s)?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled()))).map_err(s)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 14))
        .draw()
        .map_err(s)?;
    Ok(())
}

impl Figure for ReliabilityFig<'_> {
    fn size(&self) -> (u32, u32) {
        (700, 650)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(s)?;
        let curves: Vec<(usize, String, &ReliabilityDiagram)> = self
            .curves
            .iter()
            .enumerate()
            .map(|(i, (name, d))| {
                (i, format!("{name}, {:.1} s (cal. error {:.3}, n = {})", d.horizon_s, d.calibration_error(), d.samples), *d)
            })
            .collect();
        reliability_chart(
            root,
            (self.title, 24),
            ("Expected fraction p (half-normal quantile of predicted σ)", "Observed fraction of errors within it"),
            &curves,
        )?;
        Ok(())
    }
}

/// A reliability diagram (Fig. 4): one curve per `(label, diagram)` against the diagonal, with the
/// calibration error in the legend. Writes `<stem>.png` and `<stem>.svg`.
pub fn plot_reliability(curves: &[(&str, &ReliabilityDiagram)], title: &str, stem: &Path) -> Result<PlotFiles, MetricsError> {
    if curves.is_empty() {
        return Err(MetricsError::Plot { path: with_suffix(stem, "png"), reason: "no reliability curves to draw".into() });
    }
    render(&ReliabilityFig { curves, title }, stem)
}

struct CalibrationFig<'a> {
    curves: &'a [(&'a str, &'a CalibrationReport)],
    title: &'a str,
}

impl Figure for CalibrationFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(s)?;
        let pts = |r: &CalibrationReport| -> Vec<(f64, f64)> {
            r.per_step
                .iter()
                .filter(|st| st.samples > 0 && st.calibration_error.is_finite())
                .map(|st| (st.horizon_s, st.calibration_error))
                .collect()
        };
        let x_max = self.curves.iter().flat_map(|(_, r)| pts(r)).map(|p| p.0).fold(0.1, f64::max);
        let y_max = (self.curves.iter().flat_map(|(_, r)| pts(r)).map(|p| p.1).fold(0.02, f64::max) * 1.15).min(0.5);
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, (FONT, 24))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(65)
            .build_cartesian_2d(0f64..x_max, 0f64..y_max)
            .map_err(s)?;
        chart
            .configure_mesh()
            .x_desc("Prediction horizon [s]")
            .y_desc("Calibration error (mean |observed − expected|)")
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()
            .map_err(s)?;
        for (i, (name, r)) in self.curves.iter().enumerate() {
            let c = color(i);
            let p = pts(r);
            let label = format!("{name} (mean {:.3})", r.mean_over_horizon.calibration_error);
            chart
                .draw_series(LineSeries::new(p.iter().copied(), c.stroke_width(2)))
                .map_err(s)?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3)));
            chart.draw_series(p.iter().map(|&q| Circle::new(q, 3, c.filled()))).map_err(s)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 15))
            .draw()
            .map_err(s)?;
        Ok(())
    }
}

/// Calibration error vs horizon: one line per `(label, report)` (a method, or a variant such as
/// "raw" and "recalibrated"), x = horizon in seconds, y = [`crate::ReliabilityDiagram::calibration_error`]
/// of that step; the legend gives the mean over the horizon. Writes `<stem>.png` and `<stem>.svg`.
pub fn plot_calibration_vs_horizon(curves: &[(&str, &CalibrationReport)], title: &str, stem: &Path) -> Result<PlotFiles, MetricsError> {
    if curves.is_empty() || curves.iter().all(|(_, r)| r.per_step.iter().all(|st| st.samples == 0)) {
        return Err(MetricsError::Plot { path: with_suffix(stem, "png"), reason: "no calibration curves to draw".into() });
    }
    render(&CalibrationFig { curves, title }, stem)
}

struct ReliabilityPanelsFig<'a> {
    curves: &'a [(&'a str, &'a [ReliabilityDiagram])],
    steps: &'a [usize],
    title: &'a str,
}

impl Figure for ReliabilityPanelsFig<'_> {
    fn size(&self) -> (u32, u32) {
        (620 * self.steps.len().max(1) as u32, 680)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(s)?;
        let root = root.titled(self.title, (FONT, 24)).map_err(s)?;
        let panels = root.split_evenly((1, self.steps.len().max(1)));
        for (panel, &h) in panels.iter().zip(self.steps) {
            let horizon_s = self.curves.iter().find_map(|(_, ds)| ds.iter().find(|d| d.horizon_step == h)).map(|d| d.horizon_s);
            let caption = match horizon_s {
                Some(t) => format!("{t:.1} s"),
                None => format!("horizon step {h}"),
            };
            // One colour per variant, the same in every panel.
            let curves: Vec<(usize, String, &ReliabilityDiagram)> = self
                .curves
                .iter()
                .enumerate()
                .filter_map(|(i, (name, ds))| {
                    let d = ds.iter().find(|d| d.horizon_step == h)?;
                    Some((i, format!("{name} (cal. error {:.3}, n = {})", d.calibration_error(), d.samples), d))
                })
                .collect();
            reliability_chart(panel, (&caption, 20), ("Expected fraction p", "Observed fraction of errors within q_p(σ)"), &curves)?;
        }
        Ok(())
    }
}

/// Reliability diagrams of several variants side by side, one panel per horizon step in
/// `horizon_steps` (e.g. `&[10, 30]`: 1 s and 3 s), each variant in the same colour in every panel.
/// `curves` holds, per variant, its diagrams (e.g. [`crate::MethodMetrics::reliability`] or
/// [`crate::CalibrationStats::diagrams`]); a variant without a diagram at a step is left out of that
/// panel. Writes `<stem>.png` and `<stem>.svg`.
pub fn plot_reliability_panels(
    curves: &[(&str, &[ReliabilityDiagram])],
    horizon_steps: &[usize],
    title: &str,
    stem: &Path,
) -> Result<PlotFiles, MetricsError> {
    let any = horizon_steps.iter().any(|h| curves.iter().any(|(_, ds)| ds.iter().any(|d| d.horizon_step == *h)));
    if horizon_steps.is_empty() || !any {
        return Err(MetricsError::Plot {
            path: with_suffix(stem, "png"),
            reason: format!("no reliability diagram at horizon steps {horizon_steps:?} to draw"),
        });
    }
    render(&ReliabilityPanelsFig { curves, steps: horizon_steps, title }, stem)
}

struct HeatmapFig<'a> {
    map: &'a ErrorHeatmap,
    kind: HeatmapKind,
    title: &'a str,
    vmax: f64,
}

impl Figure for HeatmapFig<'_> {
    fn size(&self) -> (u32, u32) {
        (900, 500)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(s)?;
        let (w, _) = root.dim_in_pixel();
        let (main, bar) = root.split_horizontally(w.saturating_sub(120));
        let m = self.map;
        let values = match self.kind {
            HeatmapKind::AlongTrack => &m.along_track,
            HeatmapKind::CrossTrack => &m.cross_track,
        };
        // Cell width: the smallest spacing between prediction times (the grid step for stride 1).
        let cell = m.times.windows(2).map(|w| w[1] - w[0]).filter(|d| *d > 1e-9).fold(f64::INFINITY, f64::min);
        let cell = if cell.is_finite() { cell } else { m.dt };
        let t_max = m.times.last().copied().unwrap_or(0.0) + cell;
        let h_max = m.horizon() as f64 * m.dt;
        let mut chart = ChartBuilder::on(&main)
            .caption(self.title, (FONT, 22))
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..t_max, 0f64..h_max.max(m.dt))
            .map_err(s)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("Time of prediction t_j [s]")
            .y_desc("Prediction horizon [s]")
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()
            .map_err(s)?;
        let vmax = self.vmax.max(1e-6);
        let cmap = |v: f64| -> RGBColor { ColorMap::<RGBColor, f64>::get_color_normalized(&ViridisRGB, v.min(vmax), 0.0, vmax) };
        chart
            .draw_series(m.times.iter().zip(values).flat_map(|(&t, col)| {
                col.iter()
                    .enumerate()
                    .map(move |(h, &v)| Rectangle::new([(t, h as f64 * m.dt), (t + cell, (h + 1) as f64 * m.dt)], cmap(v).filled()))
            }))
            .map_err(s)?;
        let mut cb = ChartBuilder::on(&bar)
            .caption("error [m]", (FONT, 15))
            .margin_top(14)
            .margin_bottom(62)
            .margin_left(10)
            .set_label_area_size(LabelAreaPosition::Right, 50)
            .build_cartesian_2d(0f64..1f64, 0f64..vmax)
            .map_err(s)?;
        cb.configure_mesh().disable_mesh().disable_x_axis().label_style((FONT, 14)).draw().map_err(s)?;
        let n = 64;
        cb.draw_series((0..n).map(|i| {
            let a = vmax * i as f64 / n as f64;
            let b = vmax * (i + 1) as f64 / n as f64;
            Rectangle::new([(0.0, a), (1.0, b)], cmap(0.5 * (a + b)).filled())
        }))
        .map_err(s)?;
        Ok(())
    }
}

/// A time × horizon heatmap (Fig. 5) of one of `map`'s errors: x = prediction time t_j (s), y =
/// horizon (s), colour = error (m, viridis, with a colour bar). `vmax` fixes the colour scale's top
/// (pass the same value to compare methods; `None` uses the map's own maximum). Writes `<stem>.png`
/// and `<stem>.svg`.
pub fn plot_heatmap(map: &ErrorHeatmap, kind: HeatmapKind, title: &str, vmax: Option<f64>, stem: &Path) -> Result<PlotFiles, MetricsError> {
    if map.times.is_empty() || map.horizon() == 0 {
        return Err(MetricsError::Plot { path: with_suffix(stem, "png"), reason: "the heatmap is empty".into() });
    }
    let vmax = vmax.filter(|v| v.is_finite() && *v > 0.0).unwrap_or_else(|| map.max_error());
    render(&HeatmapFig { map, kind, title, vmax }, stem)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn embedded_font_draws_text() {
        ensure_fonts().unwrap();
        let (w, h) = (200u32, 60u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).unwrap();
            root.draw_text("Horizon [s]", &TextStyle::from((FONT, 24).into_font()).color(&BLACK), (5, 15)).unwrap();
            root.present().unwrap();
        }
        let dark = buf.chunks(3).filter(|p| p[0] < 128).count();
        // "Horizon [s]" at 24 px covers a few hundred dark pixels; none would appear without glyphs.
        assert!(dark > 150, "only {dark} dark pixels: text did not render");
    }
}
