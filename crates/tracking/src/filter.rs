//! Whole-track filtering on a fixed time grid, and forward propagation.

use actorcast_scene::TrackedState;

use crate::config::UkfConfig;
use crate::ctra::propagate;
use crate::error::TrackingError;
use crate::ukf::{Detection, Ukf};

/// Tolerance for a detection's `t` against its grid time `t0 + k·dt`, seconds (as the scene's grid).
pub const GRID_TOLERANCE: f64 = 1e-3;

fn check_dt(record: &str, dt: f64) -> Result<(), TrackingError> {
    if dt.is_finite() && dt > 0.0 { Ok(()) } else { Err(TrackingError::InvalidDt { record: record.into(), dt }) }
}

/// Filters one actor's detections on a fixed grid (index k = time t0 + k*dt); `None` = missed detection.
///
/// The output is aligned with the input: `None` before the filter initialises (at the first
/// detection), the filtered state at every detection, coasting states (predict only, growing
/// covariance) through gaps of up to [`UkfConfig::max_coast`] steps, and then `None` until the next
/// detection re-initialises the track. Box length and width are the running mean of the current
/// track segment's detections. States are stamped with the grid time `t0 + k·dt`.
///
/// Errors name the step: a non-finite or non-positive field of detection k, a detection whose `t`
/// is more than [`GRID_TOLERANCE`] off its grid time, `dt` ≤ 0, a non-finite `t0`, a bad config,
/// or a filter that diverged (non-finite / non-positive-definite covariance).
pub fn filter_detections(
    dets: &[Option<Detection>],
    t0: f64,
    dt: f64,
    cfg: &UkfConfig,
) -> Result<Vec<Option<TrackedState>>, TrackingError> {
    cfg.validate()?;
    check_dt("filter_detections", dt)?;
    if !t0.is_finite() {
        return Err(TrackingError::NonFinite { record: "filter_detections".into(), field: "t0", value: t0 });
    }
    let mut out = Vec::with_capacity(dets.len());
    let mut ukf: Option<Ukf> = None;
    let mut misses = 0usize;
    let (mut sum_len, mut sum_wid, mut count) = (0.0, 0.0, 0usize);
    for (k, d) in dets.iter().enumerate() {
        let t = t0 + k as f64 * dt;
        let at = |e: TrackingError| e.at(&format!("detection {k}"));
        match d {
            Some(det) => {
                det.validate(|| format!("detection {k}"))?;
                if (det.t - t).abs() > GRID_TOLERANCE {
                    return Err(TrackingError::Invalid {
                        record: format!("detection {k}"),
                        field: "t",
                        reason: format!("{} s is off the grid time t0 + k·dt = {t} s", det.t),
                    });
                }
                let f = match ukf.as_mut() {
                    Some(f) => {
                        f.predict(dt).map_err(at)?;
                        f.update(det).map_err(at)?;
                        f
                    }
                    None => {
                        (sum_len, sum_wid, count) = (0.0, 0.0, 0);
                        ukf.insert(Ukf::new(cfg, det).map_err(at)?)
                    }
                };
                misses = 0;
                sum_len += det.length;
                sum_wid += det.width;
                count += 1;
                out.push(Some(checked(f.tracked_state(t, sum_len / count as f64, sum_wid / count as f64), k)?));
            }
            None => match ukf.as_mut() {
                Some(f) if misses < cfg.max_coast => {
                    misses += 1;
                    f.predict(dt).map_err(at)?;
                    out.push(Some(checked(f.tracked_state(t, sum_len / count as f64, sum_wid / count as f64), k)?));
                }
                _ => {
                    ukf = None;
                    out.push(None);
                }
            },
        }
    }
    Ok(out)
}

/// The state, or [`TrackingError::Diverged`] when the filter produced a non-finite one (detections so
/// far apart, e.g. 10³⁰⁰ m in one step, that velocity or acceleration overflow).
fn checked(s: TrackedState, k: usize) -> Result<TrackedState, TrackingError> {
    match s.validate(|| format!("filtered state at detection {k}")) {
        Ok(()) => Ok(s),
        Err(_) => Err(TrackingError::Diverged { record: format!("filtered state at detection {k}"), field: "state" }),
    }
}

/// [`propagate`] with validation: the state must pass [`TrackedState::validate`], `dt` must be a
/// positive finite step, and every output must be finite (else [`TrackingError::Diverged`]).
pub fn try_propagate(state: &TrackedState, steps: usize, dt: f64) -> Result<Vec<TrackedState>, TrackingError> {
    state.validate(|| format!("tracked state at t = {} s", state.t))?;
    check_dt("propagate", dt)?;
    let out = propagate(state, steps, dt);
    if let Some(s) = out.iter().find(|s| !(s.position.is_finite() && s.velocity.is_finite() && s.acceleration.is_finite())) {
        return Err(TrackingError::Diverged { record: format!("propagated state at t = {} s", s.t), field: "position" });
    }
    Ok(out)
}

/// Forward propagation with uncertainty: runs the UKF time update `steps` times from `state`
/// ([`Ukf::from_tracked`]: its covariance, or the configured initial one) so every output carries the
/// predicted covariance (process noise from `cfg`). The means equal the unscented-transform means,
/// which differ from [`propagate`]'s point propagation by second-order terms.
pub fn propagate_with_covariance(state: &TrackedState, steps: usize, dt: f64, cfg: &UkfConfig) -> Result<Vec<TrackedState>, TrackingError> {
    check_dt("propagate_with_covariance", dt)?;
    let mut f = Ukf::from_tracked(cfg, state)?;
    let mut out = Vec::with_capacity(steps);
    for k in 1..=steps {
        f.predict(dt)?;
        out.push(f.tracked_state(state.t + k as f64 * dt, state.length, state.width));
    }
    Ok(out)
}
