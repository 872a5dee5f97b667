//! The report's tables: Table 1 with the paper's numbers beside ours (keyed by [`MethodId`]), the
//! paper's ordering of methods and the Waymo Open Motion metrics.

use std::fmt::Write as _;

use actorcast_metrics::MetricsReport;

use super::Context;
use crate::eval::MethodId;

/// One row of the paper's Table 1, keyed by the id of the method of ours it stands beside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperRow {
    /// The [`MethodId`] (as a string) of our method this row compares with.
    pub id: &'static str,
    /// The row's name in the paper.
    pub paper_name: &'static str,
    /// Displacement error, metres.
    pub displacement: f64,
    /// Along-track error, metres.
    pub along_track: f64,
    /// Cross-track error, metres.
    pub cross_track: f64,
}

const fn row(id: &'static str, paper_name: &'static str, displacement: f64, along_track: f64, cross_track: f64) -> PaperRow {
    PaperRow { id, paper_name, displacement, along_track, cross_track }
}

/// Table 1 of the paper. The paper's Lane-assoc reports the best candidate path, so it stands
/// beside our oracle lane follower; model rows stand beside the preset models of the same
/// configuration (the `ablation` preset's keys; `mnv2-lstm-eq5` in every preset). Our Eq. 2 LSTM,
/// the honest and constant-speed lane followers and the beyond-the-paper variants have no row.
#[allow(clippy::approx_constant)] // 3.14 m is the paper's number, not π.
pub const PAPER_TABLE: &[PaperRow] = &[
    row("ukf", "UKF", 1.46, 1.21, 0.57),
    row("linear", "Linear", 1.19, 1.03, 0.43),
    row("lane-assoc-oracle", "Lane-assoc", 1.09, 1.09, 0.19),
    row("alexnet-nofade-nostate", "AlexNet (Eq. 2, no state, no fading)", 3.14, 3.11, 0.35),
    row("alexnet-fade-nostate", "AlexNet (Eq. 2, no state)", 1.24, 1.23, 0.22),
    row("alexnet-nofade-state", "AlexNet (Eq. 2, no fading)", 0.97, 0.94, 0.21),
    row("alexnet-fade-state", "AlexNet (Eq. 2)", 0.86, 0.83, 0.20),
    row("vgg19", "VGG-19 (Eq. 2)", 0.77, 0.75, 0.19),
    row("resnet50", "ResNet-50 (Eq. 2)", 0.76, 0.74, 0.18),
    row("mnv2-eq2", "MobileNet-v2 (Eq. 2)", 0.73, 0.70, 0.18),
    row("mnv2-eq5", "MobileNet-v2 (Eq. 5)", 0.71, 0.68, 0.18),
    row("mnv2-lstm-eq5", "MobileNet-v2 LSTM (Eq. 5)", 0.62, 0.60, 0.14),
];

/// The paper's row for one of our methods, if it has one.
pub fn paper_row(id: &MethodId) -> Option<&'static PaperRow> {
    PAPER_TABLE.iter().find(|r| r.id == id.as_str())
}

fn fmt_interval(i: &actorcast_metrics::Interval) -> String {
    format!("{:.3} [{:.3}, {:.3}]", i.mean, i.lo, i.hi)
}

/// Table 1: every method's errors beside the paper's.
pub(super) fn table1_section(ctx: &Context, md: &mut String, metrics: &MetricsReport) -> anyhow::Result<()> {
    writeln!(md, "## Table 1: average prediction errors (m)\n")?;
    writeln!(md, "| Method | Raster | State | Loss | Displacement | Along-track | Cross-track | Paper (D / A / C) |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|")?;
    for m in &metrics.methods {
        let id = ctx.methods.iter().find(|x| x.name() == m.name).map(|x| &x.id);
        let spec = ctx.trained.iter().find(|t| id.is_some_and(|id| id.as_str() == t.spec.key));
        let (raster, state, loss) = match spec {
            Some(t) => (
                t.spec.raster_label().to_string(),
                if t.spec.model.use_state { "yes" } else { "no" },
                if t.spec.model.along_cross() { "along/cross NLL".to_string() } else { t.spec.model.loss.equation().to_string() },
            ),
            None => (
                "–".to_string(),
                "yes",
                if matches!(id, Some(MethodId::Linear | MethodId::LinearPast)) { "Eq. 2".to_string() } else { "–".to_string() },
            ),
        };
        let paper = id
            .and_then(paper_row)
            .map(|r| format!("{:.2} / {:.2} / {:.2}", r.displacement, r.along_track, r.cross_track))
            .unwrap_or_else(|| "–".into());
        writeln!(
            md,
            "| {} | {raster} | {state} | {loss} | {} | {} | {} | {paper} |",
            m.name,
            fmt_interval(&m.displacement),
            fmt_interval(&m.along_track),
            fmt_interval(&m.cross_track)
        )?;
    }
    writeln!(md)?;
    writeln!(
        md,
        "Lane-assoc is our honest lane follower (best-aligned nearest lane); *Lane-assoc (oracle)* picks, like the \
         paper's Lane-assoc, the candidate path closest to the ground truth, so it sees the future. Both follow the \
         lane with Pure Pursuit for the distance the fitted linear model predicts (the paper names no speed model); \
         *Lane-assoc (constant speed)* holds the tracked speed instead.\n"
    )?;
    Ok(())
}

pub(super) fn womd_section(ctx: &Context, md: &mut String, metrics: &MetricsReport) -> anyhow::Result<()> {
    writeln!(
        md,
        "## Waymo Open Motion metrics (k = 1, 3 s)
"
    )?;
    let used = metrics.methods.first().and_then(|m| m.womd.as_ref()).map(|w| w.selection.used()).unwrap_or("none");
    let who = match used {
        "tracks_to_predict" => "the scenes' `tracks_to_predict`",
        "all_moving" => "every moving vehicle (the scenes name no `tracks_to_predict`)",
        "mixed" => "`tracks_to_predict` where a scene names them, every moving vehicle elsewhere",
        _ => "no objects",
    };
    writeln!(
        md,
        "As Waymo's `motion_metrics` defines them, on the 2 Hz points up to 3 s of every test window (t_j every {} steps, not only the source's current step) of {who}: minADE over the points up to the horizon, minFDE at it, and the miss rate with the speed-scaled lateral / longitudinal thresholds (1 m / 2 m at 3 s) in the ground truth's heading.\n",
        ctx.preset.eval_stride
    )?;
    writeln!(md, "{}", metrics.womd_table_markdown())?;
    Ok(())
}

pub(super) fn ordering_section(md: &mut String, metrics: &MetricsReport, best: &str) -> anyhow::Result<()> {
    let chain = [best, "Lane-assoc", "Linear", "UKF"];
    let found: Vec<_> = chain.iter().filter_map(|n| metrics.method(n)).collect();
    if found.len() != chain.len() {
        return Ok(());
    }
    writeln!(md, "### The paper's ordering\n")?;
    let mut all = true;
    for w in found.windows(2) {
        let (a, b) = (&w[0].displacement, &w[1].displacement);
        let ok = a.hi < b.lo;
        all &= ok;
        writeln!(
            md,
            "- {} ({:.3} m) {} {} ({:.3} m){}",
            w[0].name,
            a.mean,
            if a.mean < b.mean { "<" } else { "≥" },
            w[1].name,
            b.mean,
            if ok { ", intervals do not overlap" } else { ", intervals overlap or order differs" }
        )?;
    }
    writeln!(md, "\n**{}**: {}.\n", if all { "Holds" } else { "Does not hold" }, chain.join(" < "))?;
    if let (Some(b), Some(o)) = (metrics.method(best), metrics.method("Lane-assoc (oracle)")) {
        let d = b.displacement.mean - o.displacement.mean;
        writeln!(
            md,
            "Distance to the oracle lane follower: {best} is {:.3} m {} Lane-assoc (oracle) ({:.3} m); the paper's best model beats its (oracle) Lane-assoc by 0.47 m.\n",
            d.abs(),
            if d < 0.0 { "better than" } else { "worse than" },
            o.displacement.mean
        )?;
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::presets::{Preset, PresetName};

    #[test]
    fn paper_rows_are_keyed_by_method_id() {
        let d = |id: MethodId| paper_row(&id).map(|r| (r.displacement, r.along_track, r.cross_track));
        assert_eq!(d(MethodId::Ukf), Some((1.46, 1.21, 0.57)));
        assert_eq!(d(MethodId::LaneAssocOracle), Some((1.09, 1.09, 0.19)));
        assert_eq!(d(MethodId::LaneAssoc), None);
        assert_eq!(d(MethodId::LaneAssocConstantSpeed), None);
        assert_eq!(d(MethodId::Model("mnv2-lstm-eq5".into())), Some((0.62, 0.60, 0.14)));
        assert_eq!(d(MethodId::Model("mnv2-lstm-eq2".into())), None);
        assert_eq!(d(MethodId::Model("mnv2-lstm-eq5-ac".into())), None);
    }

    #[test]
    fn the_ablation_preset_has_every_model_row_and_the_names_agree() {
        // Every model row of the paper has an ablation model, and that model's display name is the
        // paper's with our width multiplier added.
        let p = Preset::new(PresetName::Ablation, 0);
        for r in PAPER_TABLE.iter().skip(3) {
            let m = p.models.iter().find(|m| m.key == r.id).unwrap_or_else(|| panic!("no ablation model {}", r.id));
            let name = m.method_name();
            let without_width: Vec<&str> = name.split(' ').filter(|w| !w.starts_with('×')).collect();
            assert_eq!(without_width.join(" "), r.paper_name, "{}", r.id);
        }
        let with_rows = p.models.iter().filter(|m| paper_row(&MethodId::Model(m.key.clone())).is_some()).count();
        assert_eq!(with_rows, PAPER_TABLE.len() - 3);
    }
}
