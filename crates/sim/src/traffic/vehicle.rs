//! A simulated vehicle, in parts: its body, the state of its kinematic bicycle model, where it is
//! on the lane graph and where it goes, its driver, and what it has been granted or is doing.

use glam::DVec2;

use super::TrueRec;

/// Vehicle body type (the size mix).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BodyKind {
    Car,
    Suv,
    Van,
    Truck,
    Bus,
}

/// The vehicle's box and axle geometry.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Body {
    pub kind: BodyKind,
    /// Box length, m.
    pub length: f64,
    /// Box width, m.
    pub width: f64,
    /// Distance between the axles, m (the rear axle is half a wheelbase behind the box centre).
    pub wheelbase: f64,
}

impl Body {
    /// Trucks and buses: slower, straight where they can, wider swept path at intersections.
    pub fn is_heavy(&self) -> bool {
        matches!(self.kind, BodyKind::Truck | BodyKind::Bus)
    }
}

/// State of the kinematic bicycle model (rear-axle reference).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Kinematics {
    /// Position of the rear axle's centre.
    pub rear_axle: DVec2,
    /// Heading, rad.
    pub heading: f64,
    /// Speed, m/s (never negative).
    pub speed: f64,
    /// Longitudinal acceleration, m/s² (jerk-limited towards the controller's target).
    pub accel: f64,
    /// Steering angle of the front wheels, rad.
    pub steer: f64,
}

/// Where the vehicle is on the lane graph and which lanes it will take.
#[derive(Debug, Clone)]
pub(crate) struct Route {
    /// Current lane.
    pub lane: usize,
    /// Station of the box centre along `lane`, m.
    pub station: f64,
    /// Lateral offset of the box centre from the current lane's centerline, m (left positive).
    pub lateral: f64,
    /// The lane before `lane` (its rear may still cover it), cleared by a lane change.
    pub previous: Option<usize>,
    /// The planned lanes, `path[0] == lane`, about [`super::LOOK`] + 20 m ahead.
    pub path: Vec<usize>,
    /// A fixed choice of exit: (direction, out direction) (none by default).
    pub exit_override: Option<(usize, usize)>,
    /// The link a driveway vehicle takes into the street.
    pub driveway_link: Option<usize>,
}

/// The driver's parameters (heterogeneous drivers).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Driver {
    /// Desired speed as a share of the speed limit.
    pub speed_factor: f64,
    /// IDM desired time gap, s.
    pub time_gap: f64,
    /// IDM maximum acceleration, m/s².
    pub max_accel: f64,
    /// IDM comfortable deceleration, m/s².
    pub comfortable_decel: f64,
    /// IDM minimum standstill gap, m.
    pub min_gap: f64,
    /// Comfortable lateral acceleration in curves, m/s².
    pub lateral_accel: f64,
    /// MOBIL politeness factor.
    pub politeness: f64,
    /// Duration of a lane change, s.
    pub lane_change_duration: f64,
    /// Seed of the vehicle's route choices (hashed per direction, so they are stable).
    pub route_seed: u64,
}

/// Right of way held or waited for at the stop line ahead.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct RightOfWay {
    /// The connector or driveway link the vehicle has been granted (released once its rear is off).
    pub grant: Option<usize>,
    /// When the vehicle came to a stop at an ungranted stop line or driveway curb (arrival order).
    pub stopped_since: Option<f64>,
}

/// A lane change in progress: the vehicle is already on the target lane, steering towards it
/// along a smoothed lateral-offset profile.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LaneChange {
    /// The lane it left (followed section by section while the change lasts).
    pub from_lane: usize,
    /// Lane index of `from_lane` within its direction.
    pub from_index: usize,
    /// Simulation time at the start, s.
    pub start_time: f64,
    /// Duration, s.
    pub duration: f64,
    /// Lateral offset from the target lane's centerline at the start, m.
    pub initial_offset: f64,
}

/// A temporary in-lane stop (delivery, pick-up) planned ahead of the vehicle.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TemporaryStop {
    /// Lane of the stop point.
    pub lane: usize,
    /// Station of the stop point, m.
    pub station: f64,
    /// How long the vehicle stands once there, s.
    pub duration: f64,
    /// When the stop ends (set on arrival), s.
    pub until: Option<f64>,
}

/// The vehicle's record: the true states and per-vehicle counters.
#[derive(Debug, Clone)]
pub(crate) struct History {
    /// 10 Hz step (of the full timeline, warm-up included) of `trace[0]`.
    pub first_step: usize,
    /// True state after every control step the vehicle was on the map.
    pub trace: Vec<TrueRec>,
    /// Lane changes started.
    pub lane_changes: u32,
    /// Transitions from moving to stopped.
    pub stops: u32,
    /// Whether the vehicle was stopped after the previous step.
    pub was_stopped: bool,
    /// Distance driven, m.
    pub distance: f64,
}

/// One simulated vehicle.
pub(crate) struct Vehicle {
    pub id: u64,
    pub body: Body,
    pub kinematics: Kinematics,
    pub route: Route,
    pub driver: Driver,
    pub right_of_way: RightOfWay,
    pub lane_change: Option<LaneChange>,
    pub temporary_stop: Option<TemporaryStop>,
    /// Parked at the curb for the whole scene (not on the lane graph).
    pub parked: bool,
    /// The observing ego vehicle.
    pub ego: bool,
    /// Left the map.
    pub done: bool,
    pub history: History,
}

impl Vehicle {
    /// Whether the vehicle takes part in this step (not parked, still on the map).
    pub fn active(&self) -> bool {
        !self.parked && !self.done
    }

    /// Centre of the box.
    pub fn center(&self) -> DVec2 {
        self.kinematics.rear_axle + DVec2::from_angle(self.kinematics.heading) * (0.5 * self.body.wheelbase)
    }
}
