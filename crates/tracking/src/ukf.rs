//! The unscented Kalman filter (Wan & van der Merwe 2000) over the CTRA state.

use actorcast_scene::{DVec2, StateCovariance, TrackedState, normalize_angle};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::config::UkfConfig;
use crate::ctra::{CtraState, ctra_from_tracked, ctra_step, tracked_from_ctra};
use crate::error::{TrackingError, finite};

pub use crate::ctra::N;
/// Number of sigma points, 2n + 1.
const NSIG: usize = 2 * N + 1;
/// Index of the heading (an angle: residuals wrapped, means circular).
const HEADING: usize = 2;

type V6 = SVector<f64, N>;
type M6 = SMatrix<f64, N, N>;

/// One detection of one actor: what a detector reports per frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Time, seconds.
    pub t: f64,
    /// Box centroid, world metres.
    pub position: DVec2,
    /// Box heading, radians counter-clockwise from world +x (any value; wrapped internally).
    pub heading: f64,
    /// Box length, m (> 0).
    pub length: f64,
    /// Box width, m (> 0).
    pub width: f64,
    /// Measured signed speed along the heading, m/s, when the detector gives one.
    pub speed: Option<f64>,
}

impl Detection {
    /// Checks every number is finite and the box has positive size; `record` names the detection.
    pub fn validate(&self, record: impl Fn() -> String) -> Result<(), TrackingError> {
        let r = &record;
        finite(r, "t", self.t)?;
        finite(r, "position.x", self.position.x)?;
        finite(r, "position.y", self.position.y)?;
        finite(r, "heading", self.heading)?;
        finite(r, "length", self.length)?;
        finite(r, "width", self.width)?;
        if let Some(v) = self.speed {
            finite(r, "speed", v)?;
        }
        if self.length <= 0.0 {
            return Err(TrackingError::Invalid { record: record(), field: "length", reason: format!("{} m is not positive", self.length) });
        }
        if self.width <= 0.0 {
            return Err(TrackingError::Invalid { record: record(), field: "width", reason: format!("{} m is not positive", self.width) });
        }
        Ok(())
    }
}

/// Scaled unscented transform weights (Wan & van der Merwe 2000, Eq. 15).
#[derive(Debug, Clone, Copy)]
struct Weights {
    /// √(n + λ): sigma points at x ± γ·(columns of the Cholesky factor of P).
    gamma: f64,
    wm: [f64; NSIG],
    wc: [f64; NSIG],
}

impl Weights {
    fn new(cfg: &UkfConfig) -> Self {
        let n = N as f64;
        let c = cfg.alpha * cfg.alpha * (n + cfg.kappa); // n + λ
        let lambda = c - n;
        let mut wm = [0.5 / c; NSIG];
        let mut wc = wm;
        wm[0] = lambda / c;
        wc[0] = lambda / c + 1.0 - cfg.alpha * cfg.alpha + cfg.beta;
        Self { gamma: c.sqrt(), wm, wc }
    }
}

/// An unscented Kalman filter tracking one actor with the CTRA model (see the crate docs for why
/// CTRA). State `(x, y, heading, speed, accel, yaw_rate)`; measurement `(x, y, heading)` plus the
/// speed when a detection carries one and [`UkfConfig::speed_sigma`] is set.
#[derive(Debug, Clone)]
pub struct Ukf {
    cfg: UkfConfig,
    w: Weights,
    x: V6,
    p: M6,
}

impl Ukf {
    /// Initialises a track from its first detection: position and heading as measured (σ from the
    /// measurement noise), speed from `first.speed` when given (σ = [`UkfConfig::speed_sigma`]) else
    /// 0 with σ = [`UkfConfig::init_speed_sigma`], acceleration and yaw rate 0 with their initial σ.
    /// The second update then fixes the speed from the displacement (an implicit two-point start).
    pub fn new(cfg: &UkfConfig, first: &Detection) -> Result<Ukf, TrackingError> {
        cfg.validate()?;
        first.validate(|| format!("first detection at t = {} s", first.t))?;
        let (speed, speed_sigma) = match (first.speed, cfg.speed_sigma) {
            (Some(v), Some(s)) => (v, s),
            _ => (0.0, cfg.init_speed_sigma),
        };
        let x = V6::from([first.position.x, first.position.y, normalize_angle(first.heading), speed, 0.0, 0.0]);
        let sd = [cfg.position_sigma, cfg.position_sigma, cfg.heading_sigma, speed_sigma, cfg.init_accel_sigma, cfg.init_yaw_rate_sigma];
        let p = M6::from_diagonal(&V6::from(sd.map(|s| s * s)));
        Ok(Self { cfg: cfg.clone(), w: Weights::new(cfg), x, p })
    }

    /// Starts a filter at a tracked state (e.g. to propagate its uncertainty): the state's covariance
    /// when it has one, else the initial covariance of [`Ukf::new`] with σ_speed =
    /// [`UkfConfig::speed_sigma`] (or [`UkfConfig::init_speed_sigma`] when that is `None`).
    pub fn from_tracked(cfg: &UkfConfig, state: &TrackedState) -> Result<Ukf, TrackingError> {
        cfg.validate()?;
        state.validate(|| format!("tracked state at t = {} s", state.t))?;
        let s = ctra_from_tracked(state);
        let x = V6::from(s.to_array());
        let p = match &state.covariance {
            Some(c) => M6::from_fn(|i, j| c.0[i][j]),
            None => {
                let sv = cfg.speed_sigma.unwrap_or(cfg.init_speed_sigma);
                let sd = [cfg.position_sigma, cfg.position_sigma, cfg.heading_sigma, sv, cfg.init_accel_sigma, cfg.init_yaw_rate_sigma];
                M6::from_diagonal(&V6::from(sd.map(|s| s * s)))
            }
        };
        let f = Self { cfg: cfg.clone(), w: Weights::new(cfg), x, p };
        // Reject a covariance that cannot give sigma points now rather than at the first predict.
        f.sigma_points(&|| format!("tracked state at t = {} s", state.t))?;
        Ok(f)
    }

    /// The filter's configuration.
    pub fn config(&self) -> &UkfConfig {
        &self.cfg
    }

    /// Time update: propagates the sigma points `dt` seconds with [`ctra_step`] and adds the process
    /// noise (white jerk and yaw acceleration, piecewise constant over the step).
    pub fn predict(&mut self, dt: f64) -> Result<(), TrackingError> {
        let record = || format!("predict (dt = {dt} s)");
        if !(dt.is_finite() && dt > 0.0) {
            return Err(TrackingError::InvalidDt { record: "Ukf::predict".into(), dt });
        }
        let sig = self.sigma_points(&record)?;
        let moved: [V6; NSIG] = sig.map(|s| {
            let n = ctra_step(&CtraState::from_array(s.into()), dt);
            V6::from(n.to_array())
        });
        let x = self.mean(&moved);
        let mut p = self.process_noise(dt);
        for (i, s) in moved.iter().enumerate() {
            let d = residual(s, &x);
            p += self.w.wc[i] * d * d.transpose();
        }
        self.x = x;
        self.p = 0.5 * (p + p.transpose());
        self.check_finite(&record)
    }

    /// Measurement update with one detection (position, heading, and speed when present and
    /// [`UkfConfig::speed_sigma`] is set). The heading innovation is wrapped to (−π, π], so a
    /// detection at +179° updates a track at −179° by +2°, not −358°.
    pub fn update(&mut self, det: &Detection) -> Result<(), TrackingError> {
        let record = || format!("update with detection at t = {} s", det.t);
        det.validate(record)?;
        let c = &self.cfg;
        let (px, py, h) = (det.position.x, det.position.y, det.heading);
        match (det.speed, c.speed_sigma) {
            (Some(v), Some(sv)) => {
                let z = SVector::<f64, 4>::from([px, py, h, v]);
                let r = SVector::<f64, 4>::from([c.position_sigma, c.position_sigma, c.heading_sigma, sv]);
                self.update_m(z, r, &record)
            }
            _ => {
                let z = SVector::<f64, 3>::from([px, py, h]);
                let r = SVector::<f64, 3>::from([c.position_sigma, c.position_sigma, c.heading_sigma]);
                self.update_m(z, r, &record)
            }
        }
    }

    /// The measurement `z = (first M state components)` — x, y, heading [, speed] — fused through
    /// the unscented transform with diagonal noise σ = `r`.
    fn update_m<const M: usize>(
        &mut self,
        z: SVector<f64, M>,
        r: SVector<f64, M>,
        record: &dyn Fn() -> String,
    ) -> Result<(), TrackingError> {
        let sig = self.sigma_points(record)?;
        let zs: [SVector<f64, M>; NSIG] = sig.map(|s| SVector::<f64, M>::from_fn(|i, _| s[i]));
        let mut zhat = SVector::<f64, M>::zeros();
        for (i, zi) in zs.iter().enumerate() {
            zhat += self.w.wm[i] * zi;
        }
        zhat[HEADING] = circular_mean(zs.iter().map(|v| v[HEADING]), &self.w.wm);
        let mut s = SMatrix::<f64, M, M>::from_diagonal(&r.map(|v| v * v));
        let mut pxz = SMatrix::<f64, N, M>::zeros();
        for i in 0..NSIG {
            let mut dz = zs[i] - zhat;
            dz[HEADING] = normalize_angle(dz[HEADING]);
            let dx = residual(&sig[i], &self.x);
            s += self.w.wc[i] * dz * dz.transpose();
            pxz += self.w.wc[i] * dx * dz.transpose();
        }
        let s = 0.5 * (s + s.transpose());
        let chol = s.cholesky().ok_or_else(|| TrackingError::NotPositiveDefinite { record: record(), what: "innovation covariance S" })?;
        // K = Pxz S⁻¹, solved as S Kᵀ = Pxzᵀ (S symmetric) with the Cholesky factor.
        let k = chol.solve(&pxz.transpose()).transpose();
        let mut y = z - zhat;
        y[HEADING] = normalize_angle(y[HEADING]);
        let mut x = self.x + k * y;
        x[HEADING] = normalize_angle(x[HEADING]);
        let p = self.p - k * s * k.transpose();
        self.x = x;
        self.p = 0.5 * (p + p.transpose());
        self.check_finite(record)
    }

    /// The current state estimate (heading in (−π, π]).
    pub fn state(&self) -> CtraState {
        CtraState::from_array(self.x.into())
    }

    /// The current state covariance, in [`StateCovariance`] order.
    pub fn covariance(&self) -> StateCovariance {
        StateCovariance(std::array::from_fn(|i| std::array::from_fn(|j| self.p[(i, j)])))
    }

    /// The estimate as a [`TrackedState`] at time `t` with the given box: velocity = speed along the
    /// heading, acceleration = accel along the heading + centripetal `speed · yaw_rate` across it,
    /// covariance filled.
    pub fn tracked_state(&self, t: f64, length: f64, width: f64) -> TrackedState {
        TrackedState { covariance: Some(self.covariance()), ..tracked_from_ctra(&self.state(), t, length, width) }
    }

    /// Sigma points `x`, `x ± γ Lᵢ` with `L Lᵀ = P` (nalgebra's Cholesky). A P that fails the
    /// factorisation is symmetrised and retried with growing diagonal jitter before giving up.
    fn sigma_points(&self, record: &dyn Fn() -> String) -> Result<[V6; NSIG], TrackingError> {
        let l = sqrt_pd(&self.p).ok_or_else(|| TrackingError::NotPositiveDefinite { record: record(), what: "state covariance P" })?;
        let mut out = [self.x; NSIG];
        for i in 0..N {
            let d = self.w.gamma * l.column(i);
            out[1 + i] = self.x + d;
            out[1 + N + i] = self.x - d;
        }
        Ok(out)
    }

    /// Weighted mean of sigma points, circular for the heading.
    fn mean(&self, pts: &[V6; NSIG]) -> V6 {
        let mut m = V6::zeros();
        for (i, p) in pts.iter().enumerate() {
            m += self.w.wm[i] * p;
        }
        m[HEADING] = circular_mean(pts.iter().map(|p| p[HEADING]), &self.w.wm);
        m
    }

    /// Discrete process noise `Q = G diag(σ_j², σ_ψ̈²) Gᵀ` for a jerk `j` and a yaw acceleration ψ̈
    /// held constant over the step: the jerk moves (along the heading) position by `j dt³/6`, speed by
    /// `j dt²/2` and acceleration by `j dt`; the yaw acceleration moves heading by `ψ̈ dt²/2`, yaw rate
    /// by `ψ̈ dt` and, through the heading, the position across the heading by `v ψ̈ dt³/6`.
    fn process_noise(&self, dt: f64) -> M6 {
        let (s, c) = self.x[HEADING].sin_cos();
        let v = self.x[3];
        let (t2, t3) = (dt * dt / 2.0, dt * dt * dt / 6.0);
        let gj = V6::from([t3 * c, t3 * s, 0.0, t2, dt, 0.0]);
        let gy = V6::from([-v * t3 * s, v * t3 * c, t2, 0.0, 0.0, dt]);
        let (qj, qy) = (self.cfg.jerk_sigma.powi(2), self.cfg.yaw_accel_sigma.powi(2));
        qj * gj * gj.transpose() + qy * gy * gy.transpose()
    }

    fn check_finite(&self, record: &dyn Fn() -> String) -> Result<(), TrackingError> {
        const NAMES: [&str; N] = ["x", "y", "heading", "speed", "accel", "yaw_rate"];
        if let Some(i) = self.x.iter().position(|v| !v.is_finite()) {
            return Err(TrackingError::Diverged { record: record(), field: NAMES[i] });
        }
        if self.p.iter().any(|v| !v.is_finite()) {
            return Err(TrackingError::Diverged { record: record(), field: "covariance" });
        }
        Ok(())
    }
}

/// `a − b` with the heading component wrapped to (−π, π].
fn residual(a: &V6, b: &V6) -> V6 {
    let mut d = a - b;
    d[HEADING] = normalize_angle(d[HEADING]);
    d
}

/// Weighted circular mean `atan2(Σ wᵢ sin θᵢ, Σ wᵢ cos θᵢ)`, so angles straddling ±π average near ±π.
fn circular_mean(angles: impl Iterator<Item = f64>, w: &[f64; NSIG]) -> f64 {
    let (mut s, mut c) = (0.0, 0.0);
    for (a, wi) in angles.zip(w) {
        let (sa, ca) = a.sin_cos();
        s += wi * sa;
        c += wi * ca;
    }
    s.atan2(c)
}

/// Lower Cholesky factor of a (numerically) positive definite matrix; retries with relative
/// diagonal jitter 10⁻¹², 10⁻⁹, 10⁻⁶ of the mean diagonal when round-off made it indefinite.
fn sqrt_pd(p: &M6) -> Option<M6> {
    if !p.iter().all(|v| v.is_finite()) {
        return None;
    }
    if let Some(c) = p.cholesky() {
        return Some(c.l());
    }
    let sym = 0.5 * (p + p.transpose());
    let scale = (sym.trace() / N as f64).abs().max(1e-12);
    [1e-12, 1e-9, 1e-6].iter().find_map(|eps| (sym + M6::identity() * (eps * scale)).cholesky().map(|c| c.l()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn det(t: f64, x: f64, y: f64, h: f64) -> Detection {
        Detection { t, position: DVec2::new(x, y), heading: h, length: 4.5, width: 1.9, speed: None }
    }

    #[test]
    fn weights_sum_to_one() {
        for cfg in [UkfConfig::default(), UkfConfig { alpha: 0.3, kappa: 1.0, ..Default::default() }] {
            let w = Weights::new(&cfg);
            assert!((w.wm.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn init_uses_detection_speed_and_second_update_fixes_unknown_speed() {
        let cfg = UkfConfig::default();
        let mut d = det(0.0, 0.0, 0.0, 0.0);
        d.speed = Some(7.0);
        let f = Ukf::new(&cfg, &d).unwrap();
        assert_eq!(f.state().speed, 7.0);
        let mut f = Ukf::new(&cfg, &det(0.0, 0.0, 0.0, 0.0)).unwrap();
        assert_eq!(f.state().speed, 0.0);
        f.predict(0.1).unwrap();
        f.update(&det(0.1, 1.0, 0.0, 0.0)).unwrap();
        assert!((f.state().speed - 10.0).abs() < 1.5, "{:?}", f.state());
    }

    #[test]
    fn heading_update_across_pi_moves_the_short_way() {
        let cfg = UkfConfig::default();
        let pi = std::f64::consts::PI;
        let mut f = Ukf::new(&cfg, &det(0.0, 0.0, 0.0, pi - 0.01)).unwrap();
        f.update(&det(0.0, 0.0, 0.0, -pi + 0.01)).unwrap();
        let h = f.state().heading;
        assert!(h.abs() > pi - 0.011, "heading jumped the long way: {h}");
        let c = f.covariance().0;
        assert!(c[2][2] < cfg.heading_sigma.powi(2), "variance must shrink: {}", c[2][2]);
    }

    #[test]
    fn rejects_bad_dt_and_indefinite_covariance() {
        let cfg = UkfConfig::default();
        let mut f = Ukf::new(&cfg, &det(0.0, 0.0, 0.0, 0.0)).unwrap();
        for dt in [0.0, -0.1, f64::NAN, f64::INFINITY] {
            let e = f.predict(dt).unwrap_err();
            assert!(e.to_string().contains("`dt`"), "{e}");
        }
        let mut st = f.tracked_state(0.0, 4.0, 2.0);
        st.covariance = Some(StateCovariance([[0.0; 6]; 6]));
        if let Some(c) = st.covariance.as_mut() {
            c.0[0][0] = -1.0;
        }
        let e = Ukf::from_tracked(&cfg, &st).unwrap_err();
        assert!(matches!(e, TrackingError::NotPositiveDefinite { .. }), "{e}");
    }
}
