//! The simulated arm: a kinematic probe holder with Cartesian target tracking under velocity and
//! acceleration limits, an admittance controller along the probe axis that holds a contact force on
//! tissue modelled as a spring, and its own safety envelope.
//!
//! ```text
//!   probe frame (the planner's convention, pipeline::planning):
//!     z = probe axis, into the surface (the beam);  y = long side of the face (the transducer array,
//!     the image's lateral axis);  x = y cross z, the moving direction.  Origin: centre of the face.
//!
//!   position mode:  p follows the target with |v| <= speed, |a| <= max_accel (a braking-distance profile)
//!   force mode:     across the probe axis as above; along it an admittance
//!                      M dv/dt = F_set - F_measured - D v
//!   tissue:         F = k * depth of the face centre below the top surface, along the surface normal
//! ```
//!
//! The contact is a point at the face centre: no friction, no tissue deformation in the images (the
//! spring only makes the force). The measured [`Wrench`] is the force the probe exerts on the tissue,
//! in the probe frame: pressing straight down gives `force_n.z > 0`; torques are zero (the contact is
//! at the probe frame's origin). `wrench_sign = -1` reports the reaction instead (a force sensor with the
//! other convention, as a real robot may have), while the arm's own force control stays right.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::device::{ControlMode, RobotCommand, RobotState, SafetyLimits, Wrench};

use super::phantom::SimPhantom;
use super::scenario::{SIM_MAX_FORCE_N, SIM_MAX_SPEED_MM_S};

/// Dynamics and safety settings of the simulated arm.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotOptions {
    /// The arm's own safety envelope: commands outside it are refused, a measured force above its
    /// force cap halts the arm.
    pub limits: SafetyLimits,
    /// Largest Cartesian acceleration of the probe, mm/s².
    pub max_accel_mm_s2: f64,
    /// Largest angular speed, rad/s.
    pub max_angular_speed_rad_s: f64,
    /// Largest angular acceleration, rad/s².
    pub max_angular_accel_rad_s2: f64,
    /// Deceleration after `stop`, mm/s².
    pub stop_decel_mm_s2: f64,
    /// Virtual mass of the admittance along the probe axis, N s²/mm.
    pub admittance_mass_n_s2_per_mm: f64,
    /// Virtual damping of the admittance, N s/mm.
    pub admittance_damping_n_s_per_mm: f64,
    /// Stiffness of the tissue spring, N/mm (gel: 1-2 N/mm, so 5 N indents a few mm).
    pub tissue_stiffness_n_per_mm: f64,
    /// How often the arm publishes its state, Hz (must divide the world's step rate).
    pub state_rate_hz: u32,
    /// Start pose of the probe; `None`: 250 mm above the object's origin, beside the block, probe
    /// pointing down (out of the camera's view of the top).
    pub home: Option<Isometry3<f64>>,
    /// Sign of the reported wrench: `1` the force the probe exerts, `-1` the reaction on the arm.
    pub wrench_sign: f64,
    /// Windows of simulated time in which the arm publishes no state (a stalled state topic). As the iiwa
    /// driver does, the arm then reports its newest state as late and refuses to move on it.
    pub state_gaps: Vec<StateGap>,
}

/// A window in which the arm's state stops arriving.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateGap {
    /// Start of the window, s.
    pub from_s: f64,
    /// End of the window (exclusive), s.
    pub to_s: f64,
}

impl StateGap {
    /// Whether `t_s` lies in the window.
    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.from_s && t_s < self.to_s
    }
}

impl Default for RobotOptions {
    fn default() -> Self {
        Self {
            limits: SafetyLimits {
                max_force_n: SIM_MAX_FORCE_N,
                max_speed_mm_s: SIM_MAX_SPEED_MM_S,
                ..SafetyLimits::default()
            }
            .with_workspace(&super::scenario::default_workspace()),
            max_accel_mm_s2: 500.0,
            max_angular_speed_rad_s: 1.0,
            max_angular_accel_rad_s2: 4.0,
            stop_decel_mm_s2: 1500.0,
            // With k = 1.5 N/mm: natural frequency sqrt(k/M) = 15.8 rad/s, damping ratio
            // D / (2 sqrt(k M)) = 1.05 (critically damped; settles in about 0.4 s), free-space approach
            // speed F/D = 25 mm/s at 5 N.
            admittance_mass_n_s2_per_mm: 0.006,
            admittance_damping_n_s_per_mm: 0.2,
            tissue_stiffness_n_per_mm: 1.5,
            state_rate_hz: 200,
            home: None,
            wrench_sign: 1.0,
            state_gaps: Vec::new(),
        }
    }
}

/// The probe pointing straight down (probe z = -base z) with its moving direction along base x.
pub fn probe_pointing_down() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

/// Where the probe tip touches the phantom, if it does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Depth of the face centre below the top surface, mm.
    pub depth_mm: f64,
    /// The force the probe exerts on the tissue, base frame, N.
    pub force_base_n: Vector3<f64>,
}

/// The contact of a probe at `base_from_probe` with the phantom at `base_from_object`.
pub fn contact(
    phantom: &SimPhantom,
    stiffness_n_per_mm: f64,
    base_from_probe: &Isometry3<f64>,
    base_from_object: &Isometry3<f64>,
) -> Option<Contact> {
    let tip_in_object =
        base_from_object.inverse_transform_point(&Point3::from(base_from_probe.translation.vector));
    if !phantom.over_footprint(&tip_in_object) || tip_in_object.z < -phantom.shape.size_mm[2] {
        return None;
    }
    let depth_mm = phantom.depth_below_top_mm(&tip_in_object);
    (depth_mm > 0.0).then(|| {
        let inward = -(base_from_object.rotation * phantom.top_normal_at(&tip_in_object));
        Contact {
            depth_mm,
            force_base_n: inward * (stiffness_n_per_mm * depth_mm),
        }
    })
}

/// The arm's state and its integrator.
#[derive(Debug, Clone)]
pub(crate) struct RobotModel {
    pub(crate) options: RobotOptions,
    pub(crate) pose: Isometry3<f64>,
    velocity_mm_s: Vector3<f64>,
    angular_velocity_rad_s: Vector3<f64>,
    target: Option<RobotCommand>,
    pub(crate) halted: bool,
    pub(crate) contact: Option<Contact>,
    /// How many times the measured force tripped the arm's own force cap.
    pub(crate) force_trips: u32,
}

impl RobotModel {
    pub(crate) fn new(options: RobotOptions, home: Isometry3<f64>) -> Self {
        Self {
            options,
            pose: home,
            velocity_mm_s: Vector3::zeros(),
            angular_velocity_rad_s: Vector3::zeros(),
            target: None,
            halted: false,
            contact: None,
            force_trips: 0,
        }
    }

    pub(crate) fn mode(&self) -> ControlMode {
        match &self.target {
            Some(RobotCommand {
                contact_force_n: Some(_),
                ..
            }) if !self.halted => ControlMode::DesiredForce,
            _ => ControlMode::Position,
        }
    }

    pub(crate) fn wrench(&self) -> Wrench {
        let force_base = self.contact.map_or_else(Vector3::zeros, |c| c.force_base_n);
        Wrench {
            force_n: self.pose.rotation.inverse() * force_base * self.options.wrench_sign,
            torque_nm: Vector3::zeros(),
        }
    }

    pub(crate) fn state(&self) -> RobotState {
        RobotState {
            base_from_probe: self.pose,
            wrench: self.wrench(),
            mode: self.mode(),
            halted: self.halted,
        }
    }

    pub(crate) fn velocity_mm_s(&self) -> Vector3<f64> {
        self.velocity_mm_s
    }

    /// Accepts a command (already checked against the envelope): it replaces the current target and
    /// releases a halt.
    pub(crate) fn set_target(&mut self, command: RobotCommand) {
        self.target = Some(command);
        self.halted = false;
    }

    pub(crate) fn stop(&mut self) {
        self.target = None;
        self.halted = true;
    }

    /// One integration step of `dt_s` with the object at `base_from_object`.
    pub(crate) fn step(&mut self, dt_s: f64, phantom: &SimPhantom, base_from_object: &Isometry3<f64>) {
        let o = &self.options;
        let max_accel = o.max_accel_mm_s2;
        let hard_cap = o.limits.max_speed_mm_s;
        let position = self.pose.translation.vector;
        let (acceleration, angular_target) = match (&self.target, self.halted) {
            (Some(command), false) => {
                let speed = command.max_speed_mm_s.min(hard_cap);
                let error = command.base_from_probe.translation.vector - position;
                let desired_acceleration = match command.contact_force_n {
                    None => {
                        (approach_velocity(&error, speed, 0.9 * max_accel, dt_s) - self.velocity_mm_s) / dt_s
                    }
                    Some(force_setpoint_n) => {
                        let axis = self.pose.rotation * Vector3::z();
                        let lateral_error = error - axis * axis.dot(&error);
                        let axial_speed = axis.dot(&self.velocity_mm_s);
                        let lateral_velocity = self.velocity_mm_s - axis * axial_speed;
                        let lateral_acceleration =
                            (approach_velocity(&lateral_error, speed, 0.9 * max_accel, dt_s)
                                - lateral_velocity)
                                / dt_s;
                        let measured_n = self.contact.map_or(0.0, |c| c.force_base_n.dot(&axis));
                        let mut axial_acceleration =
                            (force_setpoint_n - measured_n - o.admittance_damping_n_s_per_mm * axial_speed)
                                / o.admittance_mass_n_s2_per_mm;
                        // Do not accelerate past the commanded speed along the axis.
                        if (axial_speed >= speed && axial_acceleration > 0.0)
                            || (axial_speed <= -speed && axial_acceleration < 0.0)
                        {
                            axial_acceleration = 0.0;
                        }
                        lateral_acceleration + axis * axial_acceleration
                    }
                };
                (desired_acceleration, Some(command.base_from_probe.rotation))
            }
            _ => (-self.velocity_mm_s / dt_s, None),
        };
        let accel_limit = if self.halted || self.target.is_none() {
            o.stop_decel_mm_s2
        } else {
            max_accel
        };
        let acceleration = cap_norm(acceleration, accel_limit);
        self.velocity_mm_s = cap_norm(self.velocity_mm_s + acceleration * dt_s, hard_cap);
        let mut new_position = position + self.velocity_mm_s * dt_s;
        if let Some(command) = self
            .target
            .as_ref()
            .filter(|c| c.contact_force_n.is_none() && !self.halted)
        {
            // Land exactly on a reached target (no sub-micrometre dithering).
            let target = command.base_from_probe.translation.vector;
            if (target - new_position).norm() < 1e-6 && self.velocity_mm_s.norm() <= max_accel * dt_s {
                new_position = target;
                self.velocity_mm_s = Vector3::zeros();
            }
        }

        // Orientation: the same braking profile on the rotation angle.
        let alpha = o.max_angular_accel_rad_s2;
        let desired_angular = match angular_target {
            Some(target) => {
                let error = (target * self.pose.rotation.inverse()).scaled_axis();
                approach_velocity(&error, o.max_angular_speed_rad_s, 0.9 * alpha, dt_s)
            }
            None => Vector3::zeros(),
        };
        let angular_acceleration = cap_norm((desired_angular - self.angular_velocity_rad_s) / dt_s, alpha);
        self.angular_velocity_rad_s += angular_acceleration * dt_s;
        let mut rotation =
            UnitQuaternion::from_scaled_axis(self.angular_velocity_rad_s * dt_s) * self.pose.rotation;
        if let Some(target) = angular_target
            && target.angle_to(&rotation) < 1e-9
            && self.angular_velocity_rad_s.norm() <= alpha * dt_s
        {
            rotation = target;
            self.angular_velocity_rad_s = Vector3::zeros();
        }
        self.pose = Isometry3::from_parts(Translation3::from(new_position), rotation);

        self.contact = contact(
            phantom,
            self.options.tissue_stiffness_n_per_mm,
            &self.pose,
            base_from_object,
        );
        let force_n = self.contact.map_or(0.0, |c| c.force_base_n.norm());
        if force_n > self.options.limits.max_force_n && !self.halted {
            self.force_trips += 1;
            self.stop();
        }
    }
}

/// The velocity towards `error` (a vector to go) that can still brake at `accel` before arriving,
/// capped at `speed` and at arriving within one step.
fn approach_velocity(error: &Vector3<f64>, speed: f64, accel: f64, dt_s: f64) -> Vector3<f64> {
    let distance = error.norm();
    if distance < 1e-12 {
        return Vector3::zeros();
    }
    let magnitude = speed.min((2.0 * accel * distance).sqrt()).min(distance / dt_s);
    error * (magnitude / distance)
}

fn cap_norm(v: Vector3<f64>, cap: f64) -> Vector3<f64> {
    let norm = v.norm();
    if norm > cap && norm > 0.0 {
        v * (cap / norm)
    } else {
        v
    }
}
