//! The CTRA (constant turn rate and acceleration) kinematic model.

use actorcast_scene::{DVec2, TrackedState, normalize_angle};
use serde::{Deserialize, Serialize};

/// State dimension of the CTRA model (and of the UKF over it): `(x, y, heading, speed, accel, yaw_rate)`.
pub const N: usize = 6;

/// `|ω·dt|` below which [`ctra_step`] integrates with the power series instead of the closed form.
///
/// The closed form divides by ω², losing about `ε / (ω·dt)²` relative precision (≈ 10⁻¹² at this
/// limit); the series truncated after seven terms errs by `(ω·dt)⁷ / 7! ≈ 2·10⁻¹⁸` here, so both
/// branches agree to machine precision at the switch.
pub const SERIES_LIMIT: f64 = 1e-2;

/// The tracker's 6-D state (the paper's tracker outputs "position, velocity, acceleration, heading,
/// and heading change rate", §3): position of the box centroid, heading of the box, signed speed
/// along the heading, longitudinal acceleration, yaw rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CtraState {
    /// World x, m.
    pub x: f64,
    /// World y, m.
    pub y: f64,
    /// Heading, radians counter-clockwise from world +x.
    pub heading: f64,
    /// Signed speed along the heading, m/s (negative when reversing).
    pub speed: f64,
    /// Longitudinal acceleration (rate of change of `speed`), m/s².
    pub accel: f64,
    /// Yaw rate (heading change rate), rad/s.
    pub yaw_rate: f64,
}

impl CtraState {
    /// The state as `[x, y, heading, speed, accel, yaw_rate]` (the order of [`actorcast_scene::StateCovariance`]).
    pub fn to_array(&self) -> [f64; 6] {
        [self.x, self.y, self.heading, self.speed, self.accel, self.yaw_rate]
    }

    /// The inverse of [`CtraState::to_array`].
    pub fn from_array(a: [f64; 6]) -> Self {
        Self { x: a[0], y: a[1], heading: a[2], speed: a[3], accel: a[4], yaw_rate: a[5] }
    }

    /// Position as a vector.
    pub fn position(&self) -> DVec2 {
        DVec2::new(self.x, self.y)
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }

    /// World-frame velocity vector: `speed` along the heading.
    pub fn velocity(&self) -> DVec2 {
        DVec2::from_angle(self.heading) * self.speed
    }

    /// World-frame acceleration vector: `accel` along the heading plus the centripetal
    /// `speed · yaw_rate` across it (to the left for positive yaw rate).
    pub fn acceleration(&self) -> DVec2 {
        let f = DVec2::from_angle(self.heading);
        f * self.accel + f.perp() * (self.speed * self.yaw_rate)
    }
}

/// The displacement over `dt` of a point moving with speed `v + a·t` along heading `theta + w·t`,
/// i.e. `∫₀^dt (v + a t) (cos, sin)(θ + ω t) dt`, exactly.
fn displacement(theta: f64, v: f64, a: f64, w: f64, dt: f64) -> DVec2 {
    let wt = w * dt;
    if wt.abs() < SERIES_LIMIT {
        // e^{iθ} Σₙ (iωdt)ⁿ/n! · [v·dt/(n+1) + a·dt²/(n+2)], from expanding e^{iωt} under the integral.
        let (mut re, mut im) = (0.0, 0.0);
        // c = (i ω dt)^n / n!, as a complex number (cr, ci).
        let (mut cr, mut ci) = (1.0, 0.0);
        for n in 0..7 {
            let nf = n as f64;
            let m = v * dt / (nf + 1.0) + a * dt * dt / (nf + 2.0);
            re += cr * m;
            im += ci * m;
            // c ← c · (i ω dt) / (n + 1)
            let k = wt / (nf + 1.0);
            (cr, ci) = (-ci * k, cr * k);
        }
        let (s, c) = theta.sin_cos();
        DVec2::new(c * re - s * im, s * re + c * im)
    } else {
        let (s0, c0) = theta.sin_cos();
        let (s1, c1) = (theta + wt).sin_cos();
        let w2 = w * w;
        let vw_end = (v + a * dt) * w;
        let vw = v * w;
        DVec2::new((vw_end * s1 + a * c1 - vw * s0 - a * c0) / w2, (-vw_end * c1 + a * s1 + vw * c0 - a * s0) / w2)
    }
}

/// Advances a state by `dt` seconds with the exact CTRA integration: heading `θ + ω·dt`, speed
/// `v + a·dt`, acceleration and yaw rate constant, and the position integrated in closed form
/// (a power series when `|ω·dt|` < [`SERIES_LIMIT`], so ω → 0 is continuous and never divides by 0).
/// The returned heading is wrapped to (−π, π]. Non-finite inputs give non-finite outputs (no panic).
pub fn ctra_step(s: &CtraState, dt: f64) -> CtraState {
    let d = displacement(s.heading, s.speed, s.accel, s.yaw_rate, dt);
    CtraState {
        x: s.x + d.x,
        y: s.y + d.y,
        heading: normalize_angle(s.heading + s.yaw_rate * dt),
        speed: s.speed + s.accel * dt,
        accel: s.accel,
        yaw_rate: s.yaw_rate,
    }
}

/// The CTRA state of a tracked state: speed and acceleration are the components of the velocity
/// and acceleration vectors along the heading ([`TrackedState::speed`],
/// [`TrackedState::longitudinal_acceleration`]).
pub fn ctra_from_tracked(state: &TrackedState) -> CtraState {
    CtraState {
        x: state.position.x,
        y: state.position.y,
        heading: state.heading,
        speed: state.speed(),
        accel: state.longitudinal_acceleration(),
        yaw_rate: state.yaw_rate,
    }
}

/// A tracked state (no covariance) from a CTRA state; heading wrapped to (−π, π].
pub fn tracked_from_ctra(s: &CtraState, t: f64, length: f64, width: f64) -> TrackedState {
    TrackedState {
        t,
        position: s.position(),
        velocity: s.velocity(),
        acceleration: s.acceleration(),
        heading: normalize_angle(s.heading),
        yaw_rate: s.yaw_rate,
        length,
        width,
        covariance: None,
    }
}

/// Forward-propagates a tracked state `steps` steps of `dt` with the CTRA model: the UKF baseline of
/// §4 ("We used UKF to predict future motion by forward propagating estimated states in time").
///
/// Returns the states at `t + dt, …, t + steps·dt` (box size kept, `covariance: None`; see
/// [`crate::propagate_with_covariance`] for the uncertainty). This is the infallible form: a
/// non-finite input gives non-finite outputs and never panics; validate first with
/// [`TrackedState::validate`] or use [`crate::try_propagate`].
pub fn propagate(state: &TrackedState, steps: usize, dt: f64) -> Vec<TrackedState> {
    let mut s = ctra_from_tracked(state);
    (1..=steps)
        .map(|k| {
            s = ctra_step(&s, dt);
            tracked_from_ctra(&s, state.t + k as f64 * dt, state.length, state.width)
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn closed(theta: f64, v: f64, a: f64, w: f64, dt: f64) -> DVec2 {
        let (s0, c0) = theta.sin_cos();
        let (s1, c1) = (theta + w * dt).sin_cos();
        let w2 = w * w;
        DVec2::new(
            ((v + a * dt) * w * s1 + a * c1 - v * w * s0 - a * c0) / w2,
            (-(v + a * dt) * w * c1 + a * s1 + v * w * c0 - a * s0) / w2,
        )
    }

    #[test]
    fn series_and_closed_form_agree_at_the_switch() {
        for &w in &[SERIES_LIMIT / 0.1 * 1.0001, SERIES_LIMIT / 0.1 * 0.9999, -SERIES_LIMIT / 0.1 * 0.9999] {
            let a = displacement(0.7, 12.0, -2.0, w, 0.1);
            let b = closed(0.7, 12.0, -2.0, w, 0.1);
            assert!((a - b).length() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn zero_yaw_rate_is_exact_straight_line() {
        let s = CtraState { x: 1.0, y: 2.0, heading: 0.5, speed: 10.0, accel: 1.5, yaw_rate: 0.0 };
        let n = ctra_step(&s, 2.0);
        let dist = 10.0 * 2.0 + 0.5 * 1.5 * 4.0;
        assert!((n.x - (1.0 + dist * 0.5f64.cos())).abs() < 1e-12);
        assert!((n.y - (2.0 + dist * 0.5f64.sin())).abs() < 1e-12);
        assert!((n.speed - 13.0).abs() < 1e-12);
        assert_eq!(n.heading, 0.5);
    }

    #[test]
    fn tiny_yaw_rate_is_continuous() {
        let base = CtraState { x: 0.0, y: 0.0, heading: -2.0, speed: 8.0, accel: -1.0, yaw_rate: 0.0 };
        let p0 = ctra_step(&base, 0.1).position();
        for &w in &[1e-300, 1e-12, 1e-8, -1e-8] {
            let p = ctra_step(&CtraState { yaw_rate: w, ..base }, 0.1).position();
            assert!(p.is_finite() && (p - p0).length() < 1e-8, "{w}: {p} vs {p0}");
        }
    }

    #[test]
    fn acceleration_vector_has_centripetal_part() {
        let s = CtraState { heading: 0.0, speed: 10.0, accel: 1.0, yaw_rate: 0.2, ..Default::default() };
        let a = s.acceleration();
        assert!((a - DVec2::new(1.0, 2.0)).length() < 1e-12);
        let ts = tracked_from_ctra(&s, 0.0, 4.5, 1.8);
        let back = ctra_from_tracked(&ts);
        assert!((back.speed - 10.0).abs() < 1e-12 && (back.accel - 1.0).abs() < 1e-12);
    }
}
