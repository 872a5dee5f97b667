//! `cargo xtask bench --history DIR`: one PNG per figure over the stored runs of a folder, oldest
//! first: the raw median (top) and the normalised median (bottom), each with its min–max range over
//! the repeats. Text uses DejaVu Sans embedded in the binary (as `actorcast-metrics`' plots do), so
//! it renders on machines without system fonts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::record::{BenchRun, Figure};

const FONT: &str = "sans-serif";
const BLUE: RGBColor = RGBColor(0, 114, 178);
const ORANGE: RGBColor = RGBColor(213, 94, 0);

fn ensure_fonts() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .and_then(|_| plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold()))
            .is_ok()
    });
    if !ok {
        bail!("the embedded DejaVu Sans font could not be parsed");
    }
    Ok(())
}

/// Every `*.json` bench run in `dir`, oldest first (by `recorded_at`, then file name). Files that
/// are not bench runs are named on stderr and left out.
pub fn load_runs(dir: &Path) -> anyhow::Result<Vec<(PathBuf, BenchRun)>> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("--history {}: cannot read the folder", dir.display()))?;
    let mut runs = Vec::new();
    for e in entries {
        let path = e?.path();
        if path.extension().is_some_and(|x| x == "json") {
            match BenchRun::load(&path) {
                Ok(r) => runs.push((path, r)),
                Err(e) => eprintln!("--history: skipping {e:#}"),
            }
        }
    }
    runs.sort_by(|a, b| a.1.recorded_at.cmp(&b.1.recorded_at).then_with(|| a.0.cmp(&b.0)));
    Ok(runs)
}

/// Renders one PNG per figure key found in the runs of `dir` into `out`; returns the files written.
pub fn render(dir: &Path, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let runs = load_runs(dir)?;
    if runs.is_empty() {
        bail!("--history {}: no bench runs (*.json) in the folder", dir.display());
    }
    ensure_fonts()?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let labels: Vec<String> = runs
        .iter()
        .map(|(_, r)| {
            let sha: String = r.git_sha.chars().take(7).collect();
            let day: String = r.recorded_at.chars().take(16).map(|c| if c == 'T' { ' ' } else { c }).collect();
            format!("{sha}{} {day}", if r.git_dirty { "+" } else { "" })
        })
        .collect();
    let mut keys: BTreeMap<String, Vec<(usize, &Figure)>> = BTreeMap::new();
    for (i, (_, r)) in runs.iter().enumerate() {
        for f in &r.figures {
            keys.entry(f.key.clone()).or_default().push((i, f));
        }
    }
    let mut written = Vec::new();
    for (key, points) in &keys {
        let path = out.join(format!("{key}.png"));
        draw(&path, key, points, &labels).with_context(|| format!("drawing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

fn draw(path: &Path, key: &str, points: &[(usize, &Figure)], labels: &[String]) -> anyhow::Result<()> {
    let (w, h) = (1000u32, 700u32);
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let (top, bottom) = root.split_vertically(h / 2);
        let last = points.last().map(|p| p.1);
        let unit = last.map(|f| f.unit.clone()).unwrap_or_default();
        let title = last.map(|f| f.label.clone()).unwrap_or_else(|| key.to_string());
        panel(&top, &format!("{title} — raw, {unit}"), points, labels, |f| (&f.raw.median, &f.raw.min, &f.raw.max), BLUE)?;
        panel(
            &bottom,
            "normalised by the reference workload",
            points,
            labels,
            |f| (&f.normalised.median, &f.normalised.min, &f.normalised.max),
            ORANGE,
        )?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header()?;
        wr.write_image_data(&rgb)?;
        wr.finish()?;
    }
    Ok(actorcast_scene::write_atomic(path, &png_bytes)?)
}

type Pick = for<'a> fn(&'a Figure) -> (&'a f64, &'a f64, &'a f64);

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    points: &[(usize, &Figure)],
    labels: &[String],
    pick: Pick,
    color: RGBColor,
) -> anyhow::Result<()> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e}");
    let lo = points.iter().map(|(_, f)| *pick(f).1).fold(f64::INFINITY, f64::min);
    let hi = points.iter().map(|(_, f)| *pick(f).2).fold(0.0, f64::max);
    let pad = ((hi - lo) * 0.1).max(hi.abs() * 0.05).max(1e-9);
    let y0 = (lo - pad).max(0.0);
    let n = labels.len();
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), y0..(hi + pad))
        .map_err(e)?;
    let fmt_x = |x: &f64| {
        let i = x.round();
        if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < n { labels[i as usize].clone() } else { String::new() }
    };
    chart
        .configure_mesh()
        .x_labels(n.clamp(1, 10))
        .x_label_formatter(&fmt_x)
        .y_label_formatter(&|v| super::fmt_num(*v))
        .label_style((FONT, 13))
        .draw()
        .map_err(e)?;
    let line: Vec<(f64, f64)> = points.iter().map(|(i, f)| (*i as f64, *pick(f).0)).collect();
    chart.draw_series(LineSeries::new(line.clone(), color.stroke_width(2))).map_err(e)?;
    chart.draw_series(line.iter().map(|&(x, y)| Circle::new((x, y), 4, color.filled()))).map_err(e)?;
    chart
        .draw_series(points.iter().map(|(i, f)| {
            let (_, lo, hi) = pick(f);
            PathElement::new(vec![(*i as f64, *lo), (*i as f64, *hi)], color.stroke_width(1))
        }))
        .map_err(e)?;
    Ok(())
}
