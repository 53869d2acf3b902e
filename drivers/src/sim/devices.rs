//! The four device handles of the digital twin and its clock, all over one [`SharedWorld`].
//!
//! The handles implement the same traits as the real drivers. Sensor products are made on `poll`
//! from the snapshots the world recorded at their acquisition ticks, outside the world's lock.

use rayon::prelude::*;

use marus_pipeline::markers::{MarkerParams, detect_markers};
use marus_pipeline::synthetic::{GroundTruth, Renderer, SensorModel};
use marus_pipeline::{CameraIntrinsics, images::RgbdFrame};

use crate::device::{
    Clock, DeviceError, MarkerObservation, MarkerSource, RgbdCamera, RobotArm, RobotCommand, RobotState,
    SafetyViolation, Stamped, UltrasoundFrame, UltrasoundSource,
};

use super::ultrasound::render_bmode;
use super::world::{MarkerTick, SharedWorld, Snapshot, lock, stream_seed};

/// The simulated clock: reads the world's time; [`SimClock::advance`] steps the world.
#[derive(Debug, Clone)]
pub struct SimClock {
    world: SharedWorld,
}

impl SimClock {
    pub(crate) fn new(world: SharedWorld) -> Self {
        Self { world }
    }

    /// Lets `dt_s` pass: the world steps in whole 1/600 s steps up to the requested time, which
    /// accumulates, so a loop of short advances keeps pace with the clock it asks for.
    pub fn advance(&self, dt_s: f64) {
        lock(&self.world).advance(dt_s);
    }

    /// Steps the world until `t_s`.
    pub fn advance_to(&self, t_s: f64) {
        lock(&self.world).advance_to(t_s);
    }
}

impl Clock for SimClock {
    fn now_s(&self) -> f64 {
        lock(&self.world).time_s()
    }
}

/// The simulated arm (see `sim::robot`).
#[derive(Debug, Clone)]
pub struct SimRobot {
    world: SharedWorld,
}

impl SimRobot {
    pub(crate) fn new(world: SharedWorld) -> Self {
        Self { world }
    }
}

const ROBOT_NAME: &str = "sim robot";

impl RobotArm for SimRobot {
    fn name(&self) -> &'static str {
        ROBOT_NAME
    }

    fn command(&mut self, command: &RobotCommand) -> Result<(), DeviceError> {
        let mut world = lock(&self.world);
        let limits = &world.robot.options.limits;
        limits
            .check_command(command)
            .map_err(|violation| DeviceError::Refused {
                device: ROBOT_NAME.into(),
                violation,
            })?;
        // Like the iiwa driver: no motion on a state older than the envelope allows.
        if let Err(violation @ SafetyViolation::StaleState { .. }) =
            limits.check_state(&world.latest_state(), world.time_s())
        {
            return Err(DeviceError::Refused {
                device: ROBOT_NAME.into(),
                violation,
            });
        }
        if command.max_speed_mm_s <= 0.0 {
            return Err(DeviceError::Protocol {
                device: ROBOT_NAME.into(),
                message: format!("max_speed_mm_s must be positive, got {}", command.max_speed_mm_s),
            });
        }
        world.robot.set_target(command.clone());
        Ok(())
    }

    fn latest_state(&mut self) -> Result<Option<Stamped<RobotState>>, DeviceError> {
        let world = lock(&self.world);
        let state = world.latest_state();
        // Like the iiwa driver: a state older than the envelope allows is reported as late.
        if let Err(SafetyViolation::StaleState { age_s, .. }) =
            world.robot.options.limits.check_state(&state, world.time_s())
        {
            return Err(DeviceError::Timeout {
                device: ROBOT_NAME.into(),
                waited_s: age_s,
            });
        }
        Ok(Some(state))
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        lock(&self.world).robot.stop();
        Ok(())
    }
}

/// The simulated linear probe (see `sim::ultrasound`).
#[derive(Debug, Clone)]
pub struct SimUltrasound {
    world: SharedWorld,
}

impl SimUltrasound {
    pub(crate) fn new(world: SharedWorld) -> Self {
        Self { world }
    }
}

impl UltrasoundSource for SimUltrasound {
    fn name(&self) -> &'static str {
        "sim ultrasound"
    }

    fn poll(&mut self) -> Result<Vec<Stamped<UltrasoundFrame>>, DeviceError> {
        let (snapshots, phantom, geometry, options) = {
            let mut world = lock(&self.world);
            // A cut connection: what was in flight is lost, and the source says so once (as the
            // OpenIGTLink client does before it reconnects).
            if world.ultrasound_cuts_pending > 0 {
                world.ultrasound_cuts_pending -= 1;
                world.ultrasound_pending.clear();
                return Err(DeviceError::Disconnected {
                    device: self.name().to_string(),
                    reason: "the stream's connection dropped (scripted `ultrasound_cut`)".into(),
                });
            }
            let snapshots: Vec<Snapshot> = world.ultrasound_pending.drain(..).collect();
            (
                snapshots,
                world.phantom().clone(),
                world.bmode_geometry(),
                world.options().ultrasound.clone(),
            )
        };
        let probe_from_image = geometry.probe_from_image();
        Ok(snapshots
            .par_iter()
            .map(|s| {
                let object_from_probe = s.base_from_object.inverse() * s.base_from_probe;
                let image = render_bmode(&phantom, &object_from_probe, &geometry, &options);
                Stamped::new(
                    s.time_s,
                    UltrasoundFrame {
                        image,
                        probe_from_image,
                        reference_from_image: None,
                    },
                )
            })
            .collect())
    }

    fn dropped_frames(&self) -> u64 {
        lock(&self.world).ultrasound_dropped
    }
}

/// The simulated RGB-D camera: renders the newest 30 Hz tick when polled.
#[derive(Debug, Clone)]
pub struct SimCamera {
    world: SharedWorld,
    renderer: Renderer,
    sensor: SensorModel,
    seed: u64,
    last_index: Option<u64>,
}

impl SimCamera {
    pub(crate) fn new(world: SharedWorld) -> Self {
        let (intrinsics, sensor, seed) = {
            let w = lock(&world);
            (w.intrinsics().clone(), camera_sensor(&w), w.scenario().noise.seed)
        };
        Self {
            world,
            renderer: Renderer::new(intrinsics),
            sensor,
            seed,
            last_index: None,
        }
    }

    /// Like [`RgbdCamera::poll`], with the renderer's ground truth of the frame (true line pixels and
    /// their visibility, true marker centres).
    pub fn poll_with_truth(&mut self) -> Option<(Stamped<RgbdFrame>, GroundTruth)> {
        let (snapshot, scene) = {
            let world = lock(&self.world);
            let snapshot = world.camera_latest()?;
            if self.last_index.is_some_and(|last| snapshot.index <= last) {
                return None;
            }
            (snapshot, world.scene_at(&snapshot))
        };
        self.last_index = Some(snapshot.index);
        let rendered = self.renderer.render(
            &scene,
            &self.sensor,
            stream_seed(self.seed, 1000 + snapshot.index),
        );
        Some((Stamped::new(snapshot.time_s, rendered.frame), rendered.truth))
    }
}

/// The sensor model of the scenario's camera: an Azure Kinect with the scenario's depth noise.
fn camera_sensor(world: &super::world::SimWorld) -> SensorModel {
    let mut sensor = world
        .options()
        .camera
        .sensor
        .unwrap_or_else(SensorModel::azure_kinect);
    sensor.depth_noise_sd_mm = world.scenario().noise.depth_sd_mm;
    sensor
}

impl RgbdCamera for SimCamera {
    fn name(&self) -> &'static str {
        "sim camera"
    }

    fn intrinsics(&mut self) -> Result<CameraIntrinsics, DeviceError> {
        Ok(self.renderer.camera().clone())
    }

    fn poll(&mut self) -> Result<Option<Stamped<RgbdFrame>>, DeviceError> {
        Ok(self.poll_with_truth().map(|(frame, _)| frame))
    }
}

/// The simulated marker source: true centres with the scenario's noise (default), or detection in the
/// rendered IR image (`MarkerMode::IrDetection`).
#[derive(Debug, Clone)]
pub struct SimMarkers {
    world: SharedWorld,
    detector: Option<(Renderer, SensorModel, u64)>,
}

impl SimMarkers {
    pub(crate) fn new(world: SharedWorld) -> Self {
        let detector = {
            let w = lock(&world);
            (w.options().markers.mode == super::MarkerMode::IrDetection).then(|| {
                (
                    Renderer::new(w.intrinsics().clone()),
                    camera_sensor(&w),
                    w.scenario().noise.seed,
                )
            })
        };
        Self { world, detector }
    }

    /// Marker sets the source had to discard because nobody polled (counted since start).
    pub fn dropped_sets(&self) -> u64 {
        lock(&self.world).marker_dropped
    }
}

impl MarkerSource for SimMarkers {
    fn name(&self) -> &'static str {
        "sim markers"
    }

    fn poll(&mut self) -> Result<Vec<Stamped<Vec<MarkerObservation>>>, DeviceError> {
        let (ticks, scenes) = {
            let mut world = lock(&self.world);
            let ticks: Vec<MarkerTick> = world.marker_pending.drain(..).collect();
            let scenes: Vec<_> = ticks
                .iter()
                .map(|t| match t {
                    MarkerTick::ToDetect(s) => Some(world.scene_at(s)),
                    MarkerTick::Observed(_) => None,
                })
                .collect();
            (ticks, scenes)
        };
        let mut sets = Vec::with_capacity(ticks.len());
        for (tick, scene) in ticks.into_iter().zip(scenes) {
            match (tick, scene, &self.detector) {
                (MarkerTick::Observed(set), _, _) => sets.push(set),
                (MarkerTick::ToDetect(snapshot), Some(scene), Some((renderer, sensor, seed))) => {
                    let frame = renderer
                        .render(&scene, sensor, stream_seed(*seed, 5000 + snapshot.index))
                        .frame;
                    let detected = detect_markers(
                        &frame.ir,
                        &frame.depth,
                        renderer.camera(),
                        &MarkerParams::default(),
                    );
                    let set = detected
                        .markers
                        .iter()
                        .map(|d| MarkerObservation {
                            id: None,
                            position_camera_mm: d.centre(),
                        })
                        .collect();
                    sets.push(Stamped::new(snapshot.time_s, set));
                }
                (MarkerTick::ToDetect(_), _, _) => {}
            }
        }
        Ok(sets)
    }
}
