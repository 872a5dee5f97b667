use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::error::{SceneError, finite};

/// A tracked actor's identifier, unique within one scene.
pub type ActorId = u64;

/// Actor class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum ActorClass {
    /// Cars, vans, trucks, buses (the paper predicts these).
    Vehicle,
    /// Pedestrians.
    Pedestrian,
    /// Cyclists and motorcyclists.
    Cyclist,
    /// Anything else.
    Other,
}

impl ActorClass {
    /// Lower-case name, as used in logs and configs.
    pub fn as_str(self) -> &'static str {
        match self {
            ActorClass::Vehicle => "vehicle",
            ActorClass::Pedestrian => "pedestrian",
            ActorClass::Cyclist => "cyclist",
            ActorClass::Other => "other",
        }
    }
}

/// The covariance of the tracker's 6-D state, row-major, in the order
/// `(x [m], y [m], heading [rad], speed [m/s], acceleration [m/s²], yaw rate [rad/s])`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StateCovariance(pub [[f64; 6]; 6]);

/// One tracker output for one actor at one time step (§3: "bounding box, position, velocity,
/// acceleration, heading, and heading change rate").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackedState {
    /// Time, seconds (on the scene's grid).
    pub t: f64,
    /// Box centroid, world metres.
    pub position: DVec2,
    /// Velocity vector, world frame, m/s.
    pub velocity: DVec2,
    /// Acceleration vector, world frame, m/s².
    pub acceleration: DVec2,
    /// Heading of the box's length axis, radians counter-clockwise from world +x, in (−π, π].
    pub heading: f64,
    /// Heading change rate, rad/s.
    pub yaw_rate: f64,
    /// Box length (along heading), m.
    pub length: f64,
    /// Box width, m.
    pub width: f64,
    /// Tracker covariance, when the source provides one.
    pub covariance: Option<StateCovariance>,
}

impl TrackedState {
    /// A passenger car's box, length × width in metres: what [`moving`](Self::moving) gives.
    pub const CAR_BOX: (f64, f64) = (4.5, 1.9);

    /// An actor at `position` at time `t` s moving at the constant `velocity`: no acceleration, no
    /// yaw rate, heading along the velocity (0 when it stands still), a car's box
    /// ([`CAR_BOX`](Self::CAR_BOX)) and no covariance. Change any field with struct update syntax:
    ///
    /// ```
    /// use actorcast_scene::{DVec2, TrackedState};
    /// let truck = TrackedState { length: 12.0, ..TrackedState::moving(0.0, DVec2::ZERO, DVec2::new(0.0, 8.0)) };
    /// assert!((truck.heading - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    /// assert_eq!(truck.speed(), 8.0);
    /// ```
    pub fn moving(t: f64, position: DVec2, velocity: DVec2) -> Self {
        let heading = if velocity == DVec2::ZERO { 0.0 } else { velocity.y.atan2(velocity.x) };
        let (length, width) = Self::CAR_BOX;
        Self { t, position, velocity, acceleration: DVec2::ZERO, heading, yaw_rate: 0.0, length, width, covariance: None }
    }

    /// Signed speed along the heading, m/s (the paper's "velocity" state input, §3.3).
    pub fn speed(&self) -> f64 {
        self.velocity.dot(DVec2::from_angle(self.heading))
    }

    /// Longitudinal acceleration along the heading, m/s² (the paper's "acceleration" state input).
    pub fn longitudinal_acceleration(&self) -> f64 {
        self.acceleration.dot(DVec2::from_angle(self.heading))
    }

    /// The paper's 3-D state vector (§3.3): velocity [m/s], acceleration [m/s²], heading change rate [rad/s].
    pub fn state_vector(&self) -> [f64; 3] {
        [self.speed(), self.longitudinal_acceleration(), self.yaw_rate]
    }

    /// The box as an oriented rectangle.
    pub fn rect(&self) -> crate::OrientedRect {
        crate::OrientedRect { center: self.position, heading: self.heading, half_length: 0.5 * self.length, half_width: 0.5 * self.width }
    }

    /// Checks every number is finite and the box has positive size; `record` names the state in errors.
    pub fn validate(&self, record: impl Fn() -> String) -> Result<(), SceneError> {
        let r = &record;
        finite(r, "t", self.t)?;
        finite(r, "position.x", self.position.x)?;
        finite(r, "position.y", self.position.y)?;
        finite(r, "velocity.x", self.velocity.x)?;
        finite(r, "velocity.y", self.velocity.y)?;
        finite(r, "acceleration.x", self.acceleration.x)?;
        finite(r, "acceleration.y", self.acceleration.y)?;
        finite(r, "heading", self.heading)?;
        finite(r, "yaw_rate", self.yaw_rate)?;
        finite(r, "length", self.length)?;
        finite(r, "width", self.width)?;
        if self.length <= 0.0 {
            return Err(SceneError::Invalid { record: record(), field: "length", reason: format!("{} m is not positive", self.length) });
        }
        if self.width <= 0.0 {
            return Err(SceneError::Invalid { record: record(), field: "width", reason: format!("{} m is not positive", self.width) });
        }
        if let Some(c) = &self.covariance
            && let Some(v) = c.0.iter().flatten().find(|v| !v.is_finite())
        {
            return Err(SceneError::NonFinite { record: record(), field: "covariance", value: *v });
        }
        Ok(())
    }
}

/// One actor's states on the scene's time grid. `states[k]` is the state at grid step
/// `first_step + k`; `None` marks a gap (missed or invalid step).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Track {
    /// Unique id within the scene.
    pub id: ActorId,
    /// Actor class.
    pub class: ActorClass,
    /// Grid step of `states[0]`.
    pub first_step: usize,
    /// States from `first_step` on, with gaps.
    pub states: Vec<Option<TrackedState>>,
}

impl Track {
    /// The state at grid step `step`, if the actor was tracked then.
    pub fn state_at(&self, step: usize) -> Option<&TrackedState> {
        step.checked_sub(self.first_step).and_then(|k| self.states.get(k)).and_then(Option::as_ref)
    }

    /// One past the last grid step this track covers.
    /// (Saturating: a `first_step` so large that the sum overflows reports `usize::MAX`, which no grid
    /// holds, so [`crate::Scene::validate`] rejects the track instead of wrapping around.)
    pub fn end_step(&self) -> usize {
        self.first_step.saturating_add(self.states.len())
    }

    /// Iterates `(step, state)` over the present states in time order.
    pub fn iter(&self) -> impl Iterator<Item = (usize, &TrackedState)> + '_ {
        self.states.iter().enumerate().filter_map(move |(k, s)| s.as_ref().map(|s| (self.first_step.saturating_add(k), s)))
    }

    /// Number of present (non-gap) states.
    pub fn len_present(&self) -> usize {
        self.states.iter().filter(|s| s.is_some()).count()
    }
}
