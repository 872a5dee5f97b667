//! Per-sample outcome counts of the lane-association baseline ([`LaneAssoc::diagnose`]).

use std::ops::AddAssign;

use actorcast_scene::{DVec2, Sample, Scene, normalize_angle};
use serde::{Deserialize, Serialize};

use crate::lane_assoc::{FallbackReason, LaneAssoc, LaneAssocMode, mean_displacement};

/// An honest choice counts as wrong when its average displacement exceeds the oracle's by more than
/// this, metres (so near-identical candidates, e.g. overlapping lanes, do not count).
pub const WRONG_CHOICE_MARGIN_M: f64 = 0.5;
/// Candidate paths "diverge" (the sample is at a split) when their predicted end points lie more than
/// this apart, metres.
pub const SPLIT_SPREAD_M: f64 = 1.0;
/// The ground truth is "off the lanes" when even the oracle's candidate has an average cross-track
/// error above this, metres (no candidate path goes where the actor went: a missing lane or link, a
/// lane change, a turn into a driveway or parking lot).
pub const OFF_LANES_CTE_M: f64 = 1.0;
/// The actor's recent motion (over its history) is compared with the followed lane's direction only
/// when it moved at least this far, metres.
pub const MOTION_MIN_M: f64 = 1.0;
/// A followed lane "disagrees with the actor's motion" when its direction differs from the
/// direction of the actor's recent motion by more than this, degrees.
pub const MOTION_DISAGREE_DEG: f64 = 45.0;

/// What happened to each sample under [`LaneAssoc`], counted over any number of scenes.
///
/// Produced by [`LaneAssoc::diagnose`]; scenes are combined with [`LaneAssocDiagnostics::merge`] (or
/// `+=`); [`LaneAssocDiagnostics::rates`] gives every count as a rate of its denominator, in a stable
/// order with stable names, and [`LaneAssocDiagnostics::markdown`] renders them as a table. The struct
/// serializes with serde (field names are part of the API; new fields default to 0 on reading).
///
/// Every sample has exactly one outcome: `followed` or one `fallback_*` count
/// ([`LaneAssocDiagnostics::check`] verifies this and the other subset relations). The counts below
/// `followed` describe the samples that followed a lane; the `truth_*` counts those of them with a
/// full ground-truth future, where the honest ([`LaneAssocMode::BestAligned`]) and the oracle choice
/// are both evaluated whatever the baseline's own mode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LaneAssocDiagnostics {
    /// Scenes diagnosed.
    pub scenes: u64,
    /// Samples diagnosed.
    pub samples: u64,
    /// Samples that followed a lane path.
    pub followed: u64,
    /// Non-finite state: predicted stationary ([`FallbackReason::NonFinite`]).
    pub fallback_non_finite: u64,
    /// Standing still: predicted stationary ([`FallbackReason::Stationary`]).
    pub fallback_stationary: u64,
    /// Driving backwards ([`FallbackReason::Reversing`]).
    pub fallback_reversing: u64,
    /// No lane centerline within the radius ([`FallbackReason::NoLaneInRadius`]).
    pub fallback_no_lane_in_radius: u64,
    /// Lanes within the radius, none passing the heading gate ([`FallbackReason::HeadingGate`]).
    pub fallback_heading_gate: u64,
    /// No candidate agrees with the actor's kinematic extrapolation
    /// ([`FallbackReason::PoorAssociation`]).
    pub fallback_poor_association: u64,
    /// Pure pursuit gave a non-finite point ([`FallbackReason::NonFinitePath`]).
    pub fallback_non_finite_path: u64,
    /// Samples that reached association (not stationary, non-finite or reversing).
    pub associated_tried: u64,
    /// Of `associated_tried`: the nearest lane within the radius runs against the actor's heading
    /// (> 135°): a wrong-way actor, a flipped heading or a lane imported in the wrong direction.
    pub nearest_lane_opposite: u64,
    /// Sum over `associated_tried` of the lanes within the radius.
    pub lanes_in_radius_sum: u64,
    /// Sum over `followed` of the candidate paths.
    pub candidates_sum: u64,
    /// Of `followed`: the candidates' predicted end points spread over more than
    /// [`SPLIT_SPREAD_M`] (a split or overlapping lanes: a choice to make).
    pub at_split: u64,
    /// Of `followed`: the chosen path ends (a lane without successors) before the distance needed.
    pub dead_end_chosen: u64,
    /// Of `followed`: at least one candidate path ends before the distance needed.
    pub dead_end_any: u64,
    /// Of `followed`: the actor moved at least [`MOTION_MIN_M`] over its history, so its motion
    /// direction is compared with the followed lane.
    pub motion_checked: u64,
    /// Of `motion_checked`: the followed lane's direction differs from the actor's recent motion by
    /// more than [`MOTION_DISAGREE_DEG`].
    pub lane_against_motion: u64,
    /// Of `followed`: samples with a full ground-truth future (the `truth_*` counts and sums).
    pub truth_samples: u64,
    /// Of `truth_samples`: the honest choice is another candidate than the oracle's.
    pub truth_choice_differs: u64,
    /// Of `truth_samples`: the honest choice's average displacement exceeds the oracle's by more than
    /// [`WRONG_CHOICE_MARGIN_M`] (a wrong lane at a split).
    pub truth_wrong_choice: u64,
    /// Of `truth_samples`: even the oracle's candidate has an average cross-track error above
    /// [`OFF_LANES_CTE_M`] (no candidate goes where the actor went).
    pub truth_off_lanes: u64,
    /// Sum over `truth_samples` of the honest choice's average displacement, metres.
    pub honest_ade_sum: f64,
    /// Sum over `truth_samples` of the honest choice's average cross-track error, metres.
    pub honest_cte_sum: f64,
    /// Sum over `truth_samples` of the oracle choice's average displacement, metres.
    pub oracle_ade_sum: f64,
    /// Sum over `truth_samples` of the oracle choice's average cross-track error, metres.
    pub oracle_cte_sum: f64,
}

/// One row of [`LaneAssocDiagnostics::rates`]: `count` of `denominator` samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticRate {
    /// Stable snake_case name (the count's field name, or `mean_*` for a mean).
    pub name: &'static str,
    /// What it counts, in words.
    pub label: &'static str,
    /// The count (for a mean: the rounded sum is not given, see `rate`).
    pub count: u64,
    /// The field name of the denominator (`samples`, `followed`, …).
    pub of: &'static str,
    /// The denominator's value.
    pub denominator: u64,
    /// `count / denominator` (0 when the denominator is 0); for a `mean_*` row the mean itself.
    pub rate: f64,
}

impl LaneAssocDiagnostics {
    /// Adds `other`'s counts to these (diagnostics of several scenes or runs).
    pub fn merge(&mut self, other: &LaneAssocDiagnostics) {
        let o = other;
        self.scenes += o.scenes;
        self.samples += o.samples;
        self.followed += o.followed;
        self.fallback_non_finite += o.fallback_non_finite;
        self.fallback_stationary += o.fallback_stationary;
        self.fallback_reversing += o.fallback_reversing;
        self.fallback_no_lane_in_radius += o.fallback_no_lane_in_radius;
        self.fallback_heading_gate += o.fallback_heading_gate;
        self.fallback_poor_association += o.fallback_poor_association;
        self.fallback_non_finite_path += o.fallback_non_finite_path;
        self.associated_tried += o.associated_tried;
        self.nearest_lane_opposite += o.nearest_lane_opposite;
        self.lanes_in_radius_sum += o.lanes_in_radius_sum;
        self.candidates_sum += o.candidates_sum;
        self.at_split += o.at_split;
        self.dead_end_chosen += o.dead_end_chosen;
        self.dead_end_any += o.dead_end_any;
        self.motion_checked += o.motion_checked;
        self.lane_against_motion += o.lane_against_motion;
        self.truth_samples += o.truth_samples;
        self.truth_choice_differs += o.truth_choice_differs;
        self.truth_wrong_choice += o.truth_wrong_choice;
        self.truth_off_lanes += o.truth_off_lanes;
        self.honest_ade_sum += o.honest_ade_sum;
        self.honest_cte_sum += o.honest_cte_sum;
        self.oracle_ade_sum += o.oracle_ade_sum;
        self.oracle_cte_sum += o.oracle_cte_sum;
    }

    /// The count of samples that fell back for `reason`.
    pub fn fallback(&self, reason: FallbackReason) -> u64 {
        match reason {
            FallbackReason::NonFinite => self.fallback_non_finite,
            FallbackReason::Stationary => self.fallback_stationary,
            FallbackReason::Reversing => self.fallback_reversing,
            FallbackReason::NoLaneInRadius => self.fallback_no_lane_in_radius,
            FallbackReason::HeadingGate => self.fallback_heading_gate,
            FallbackReason::PoorAssociation => self.fallback_poor_association,
            FallbackReason::NonFinitePath => self.fallback_non_finite_path,
        }
    }

    fn fallback_mut(&mut self, reason: FallbackReason) -> &mut u64 {
        match reason {
            FallbackReason::NonFinite => &mut self.fallback_non_finite,
            FallbackReason::Stationary => &mut self.fallback_stationary,
            FallbackReason::Reversing => &mut self.fallback_reversing,
            FallbackReason::NoLaneInRadius => &mut self.fallback_no_lane_in_radius,
            FallbackReason::HeadingGate => &mut self.fallback_heading_gate,
            FallbackReason::PoorAssociation => &mut self.fallback_poor_association,
            FallbackReason::NonFinitePath => &mut self.fallback_non_finite_path,
        }
    }

    /// Samples that did not follow a lane (all reasons).
    pub fn fallbacks(&self) -> u64 {
        FallbackReason::ALL.iter().map(|r| self.fallback(*r)).sum()
    }

    /// Samples that fell back because association failed (no lane in the radius, or none passing the
    /// heading gate): the association failures.
    pub fn association_failures(&self) -> u64 {
        self.fallback_no_lane_in_radius + self.fallback_heading_gate
    }

    /// Every count as a rate of its denominator, in a stable order: the outcome of all samples
    /// (`followed`, the `fallback_*` counts, `association_failures` of `samples`), then the
    /// association and path counts (of `associated_tried`, `followed`, `motion_checked`), then the
    /// choice counts (of `truth_samples`), then the means (`mean_lanes_in_radius`,
    /// `mean_candidates`, `mean_honest_ade_m`, `mean_honest_cte_m`, `mean_oracle_ade_m`,
    /// `mean_oracle_cte_m`).
    pub fn rates(&self) -> Vec<DiagnosticRate> {
        let row = |name, label, count: u64, of, denominator: u64| DiagnosticRate {
            name,
            label,
            count,
            of,
            denominator,
            rate: if denominator == 0 { 0.0 } else { count as f64 / denominator as f64 },
        };
        let mean = |name, label, sum: f64, of, denominator: u64| DiagnosticRate {
            name,
            label,
            count: denominator,
            of,
            denominator,
            rate: if denominator == 0 { 0.0 } else { sum / denominator as f64 },
        };
        let (n, f, t) = (self.samples, self.followed, self.truth_samples);
        vec![
            row("followed", "followed a lane", f, "samples", n),
            row(
                "association_failures",
                "association failed (no lane in radius or heading gate)",
                self.association_failures(),
                "samples",
                n,
            ),
            row("fallback_no_lane_in_radius", "fallback: no lane within the radius", self.fallback_no_lane_in_radius, "samples", n),
            row("fallback_heading_gate", "fallback: no lane passes the heading gate", self.fallback_heading_gate, "samples", n),
            row(
                "fallback_poor_association",
                "fallback: no lane agrees with the kinematic extrapolation",
                self.fallback_poor_association,
                "samples",
                n,
            ),
            row("fallback_stationary", "stationary (standing still)", self.fallback_stationary, "samples", n),
            row("fallback_reversing", "fallback: reversing", self.fallback_reversing, "samples", n),
            row("fallback_non_finite", "stationary: non-finite state", self.fallback_non_finite, "samples", n),
            row("fallback_non_finite_path", "fallback: non-finite path", self.fallback_non_finite_path, "samples", n),
            row(
                "nearest_lane_opposite",
                "nearest lane runs against the actor",
                self.nearest_lane_opposite,
                "associated_tried",
                self.associated_tried,
            ),
            row("at_split", "candidates diverge (split)", self.at_split, "followed", f),
            row("dead_end_chosen", "chosen path dead-ends before the distance needed", self.dead_end_chosen, "followed", f),
            row("dead_end_any", "some candidate dead-ends before the distance needed", self.dead_end_any, "followed", f),
            row(
                "lane_against_motion",
                "followed lane disagrees with the actor's motion",
                self.lane_against_motion,
                "motion_checked",
                self.motion_checked,
            ),
            row("truth_choice_differs", "honest choice ≠ oracle choice", self.truth_choice_differs, "truth_samples", t),
            row("truth_wrong_choice", "honest choice worse than the oracle's by > 0.5 m", self.truth_wrong_choice, "truth_samples", t),
            row("truth_off_lanes", "no candidate near the truth (oracle cross-track > 1 m)", self.truth_off_lanes, "truth_samples", t),
            mean(
                "mean_lanes_in_radius",
                "lanes within the radius",
                self.lanes_in_radius_sum as f64,
                "associated_tried",
                self.associated_tried,
            ),
            mean("mean_candidates", "candidate paths", self.candidates_sum as f64, "followed", f),
            mean("mean_honest_ade_m", "honest choice: displacement, m", self.honest_ade_sum, "truth_samples", t),
            mean("mean_honest_cte_m", "honest choice: cross-track, m", self.honest_cte_sum, "truth_samples", t),
            mean("mean_oracle_ade_m", "oracle choice: displacement, m", self.oracle_ade_sum, "truth_samples", t),
            mean("mean_oracle_cte_m", "oracle choice: cross-track, m", self.oracle_cte_sum, "truth_samples", t),
        ]
    }

    /// [`LaneAssocDiagnostics::rates`] as a markdown table (`| outcome | count | of | rate |`; rates
    /// in per cent, means in their unit).
    pub fn markdown(&self) -> String {
        let mut s = String::from("| outcome | count | of | rate |\n|---|---:|---|---:|\n");
        for r in self.rates() {
            if r.name.starts_with("mean_") {
                s.push_str(&format!("| {} | | {} {} | {:.3} |\n", r.label, r.denominator, r.of, r.rate));
            } else {
                s.push_str(&format!("| {} | {} | {} {} | {:.1} % |\n", r.label, r.count, r.denominator, r.of, 100.0 * r.rate));
            }
        }
        s
    }

    /// Checks the counts are consistent: every sample has one outcome, and each subset count is at
    /// most its denominator. Returns the first violation.
    pub fn check(&self) -> Result<(), String> {
        let outcomes = self.followed + self.fallbacks();
        if outcomes != self.samples {
            return Err(format!("followed {} + fallbacks {} ≠ samples {}", self.followed, self.fallbacks(), self.samples));
        }
        let tried = self.samples - self.fallback_non_finite - self.fallback_stationary - self.fallback_reversing;
        if self.associated_tried != tried {
            return Err(format!("associated_tried {} ≠ samples less stationary/non-finite/reversing {tried}", self.associated_tried));
        }
        let subsets: [(&str, u64, &str, u64); 11] = [
            ("nearest_lane_opposite", self.nearest_lane_opposite, "associated_tried", self.associated_tried),
            ("followed", self.followed, "associated_tried", self.associated_tried),
            ("at_split", self.at_split, "followed", self.followed),
            ("dead_end_chosen", self.dead_end_chosen, "dead_end_any", self.dead_end_any),
            ("dead_end_any", self.dead_end_any, "followed", self.followed),
            ("motion_checked", self.motion_checked, "followed", self.followed),
            ("lane_against_motion", self.lane_against_motion, "motion_checked", self.motion_checked),
            ("truth_samples", self.truth_samples, "followed", self.followed),
            ("truth_wrong_choice", self.truth_wrong_choice, "truth_choice_differs", self.truth_choice_differs),
            ("truth_choice_differs", self.truth_choice_differs, "truth_samples", self.truth_samples),
            ("truth_off_lanes", self.truth_off_lanes, "truth_samples", self.truth_samples),
        ];
        for (a, x, b, y) in subsets {
            if x > y {
                return Err(format!("{a} {x} > {b} {y}"));
            }
        }
        if self.candidates_sum < self.followed {
            return Err(format!("candidates_sum {} < followed {}", self.candidates_sum, self.followed));
        }
        let sums = [self.honest_ade_sum, self.honest_cte_sum, self.oracle_ade_sum, self.oracle_cte_sum];
        if sums.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
            return Err(format!("error sums must be finite and ≥ 0: {sums:?}"));
        }
        // The oracle minimises displacement over the honest choice's candidates too.
        if self.oracle_ade_sum > self.honest_ade_sum + 1e-6 * (1.0 + self.honest_ade_sum) {
            return Err(format!("oracle displacement sum {} > honest {}", self.oracle_ade_sum, self.honest_ade_sum));
        }
        Ok(())
    }
}

impl AddAssign<&LaneAssocDiagnostics> for LaneAssocDiagnostics {
    fn add_assign(&mut self, rhs: &LaneAssocDiagnostics) {
        self.merge(rhs);
    }
}

/// Average cross-track error of `pred` against the sample's truth (actor frame; the truth heading
/// at each step gives the along/cross axes, as in `actorcast-metrics`).
fn mean_cross_track(pred: &[DVec2], sample: &Sample) -> f64 {
    let n = pred.len().min(sample.future.len()).min(sample.future_headings.len());
    if n == 0 {
        return 0.0;
    }
    (0..n).map(|k| (pred[k] - sample.future[k]).perp_dot(DVec2::from_angle(sample.future_headings[k])).abs()).sum::<f64>() / n as f64
}

impl LaneAssoc {
    /// Diagnoses `samples` of `scene` (one sample of the scene each; the map and grid step are the
    /// scene's): which outcome each sample has under this baseline (followed a lane, or which
    /// fallback), and for the samples that followed a lane, how many candidates, splits and dead ends
    /// there were, whether the lane agrees with the actor's motion and, with a ground-truth future,
    /// whether the honest choice picked the oracle's candidate. The outcome counts use this
    /// baseline's own mode; the `truth_*` counts always compare the honest and the oracle choice.
    /// Never panics; a sample with a non-finite state is counted, not an error.
    pub fn diagnose(&self, scene: &Scene, samples: &[Sample]) -> LaneAssocDiagnostics {
        let mut d = LaneAssocDiagnostics { scenes: 1, ..Default::default() };
        let dt = scene.grid.dt;
        for sample in samples {
            d.samples += 1;
            let plan = self.plan(&scene.map, sample, dt);
            if !matches!(plan.fallback, Some(FallbackReason::NonFinite | FallbackReason::Stationary | FallbackReason::Reversing)) {
                d.associated_tried += 1;
                d.lanes_in_radius_sum += plan.lanes_in_radius as u64;
                d.nearest_lane_opposite += u64::from(plan.nearest_opposite);
            }
            if let Some(r) = plan.fallback {
                *d.fallback_mut(r) += 1;
                continue;
            }
            let dec = self.decide(&plan, sample, dt);
            if dec.poor {
                d.fallback_poor_association += 1;
                continue;
            }
            let runs = &dec.runs;
            let has_truth = sample.future.len() == plan.h && sample.future_headings.len() == plan.h;
            let honest = dec.honest;
            let ades: Vec<f64> = if has_truth { runs.iter().map(|p| mean_displacement(p, &sample.future)).collect() } else { Vec::new() };
            let oracle = if has_truth { dec.oracle(&sample.future) } else { None };
            let chosen = match self.mode() {
                LaneAssocMode::Oracle if has_truth => oracle,
                _ => honest,
            };
            let Some(ci) = chosen.filter(|&i| runs[i].iter().all(|p| p.is_finite())) else {
                d.fallback_non_finite_path += 1;
                continue;
            };
            d.followed += 1;
            d.candidates_sum += plan.cands.len() as u64;
            let ends: Vec<DVec2> = runs.iter().filter_map(|p| p.last().copied()).filter(|p| p.is_finite()).collect();
            let spread = ends.iter().flat_map(|a| ends.iter().map(move |b| a.distance(*b))).fold(0.0, f64::max);
            d.at_split += u64::from(spread > SPLIT_SPREAD_M);
            let short = |i: usize| plan.cands[i].dead_end && plan.cands[i].length < plan.travel;
            d.dead_end_chosen += u64::from(short(ci));
            d.dead_end_any += u64::from((0..plan.cands.len()).any(short));
            if let Some(first) = sample.history.first() {
                let moved = sample.current.position - first.position;
                if moved.length() >= MOTION_MIN_M {
                    d.motion_checked += 1;
                    let dh = normalize_angle(plan.cands[ci].lane_heading - moved.y.atan2(moved.x)).abs();
                    d.lane_against_motion += u64::from(dh > MOTION_DISAGREE_DEG.to_radians());
                }
            }
            if let (true, Some(hi), Some(oi)) = (has_truth, honest, oracle) {
                d.truth_samples += 1;
                d.truth_choice_differs += u64::from(hi != oi);
                d.truth_wrong_choice += u64::from(ades[hi] > ades[oi] + WRONG_CHOICE_MARGIN_M);
                let (hc, oc) = (mean_cross_track(&runs[hi], sample), mean_cross_track(&runs[oi], sample));
                d.truth_off_lanes += u64::from(oc > OFF_LANES_CTE_M);
                d.honest_ade_sum += ades[hi];
                d.oracle_ade_sum += ades[oi];
                d.honest_cte_sum += hc;
                d.oracle_cte_sum += oc;
            }
        }
        d
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn merge_rates_and_check() {
        let a = LaneAssocDiagnostics {
            scenes: 1,
            samples: 10,
            followed: 7,
            fallback_stationary: 1,
            fallback_no_lane_in_radius: 2,
            associated_tried: 9,
            candidates_sum: 14,
            truth_samples: 7,
            honest_ade_sum: 7.0,
            oracle_ade_sum: 5.0,
            ..Default::default()
        };
        a.check().unwrap();
        let mut m = LaneAssocDiagnostics::default();
        m += &a;
        m.merge(&a);
        assert_eq!((m.scenes, m.samples, m.followed, m.fallbacks(), m.association_failures()), (2, 20, 14, 6, 4));
        m.check().unwrap();
        let r = m.rates();
        let get = |n: &str| r.iter().find(|x| x.name == n).unwrap().clone();
        assert!((get("followed").rate - 0.7).abs() < 1e-12 && get("followed").of == "samples");
        assert!((get("mean_candidates").rate - 2.0).abs() < 1e-12);
        assert!((get("mean_honest_ade_m").rate - 1.0).abs() < 1e-12);
        // Zero denominators give 0, not NaN.
        assert!(LaneAssocDiagnostics::default().rates().iter().all(|x| x.rate == 0.0));
        LaneAssocDiagnostics::default().check().unwrap();
        assert!(m.markdown().contains("| followed a lane | 14 | 20 samples | 70.0 % |"));
        // Inconsistent counts are reported, not accepted.
        let bad = LaneAssocDiagnostics { followed: 8, ..a.clone() };
        assert!(bad.check().unwrap_err().contains("samples"));
        let bad = LaneAssocDiagnostics { truth_wrong_choice: 1, ..a.clone() };
        assert!(bad.check().is_err());
        let bad = LaneAssocDiagnostics { oracle_ade_sum: 8.0, ..a };
        assert!(bad.check().is_err());
        // Reading JSON with fields missing (an older file) defaults them to 0.
        let old: LaneAssocDiagnostics = serde_json::from_str(r#"{"samples": 3, "fallback_stationary": 3, "scenes": 1}"#).unwrap();
        old.check().unwrap();
    }
}
