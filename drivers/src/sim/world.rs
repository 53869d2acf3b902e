//! The one simulated world the four sim devices share: the phantom and its scripted motion, the arm,
//! the sensors' acquisition ticks, on a simulated clock advanced in fixed steps.
//!
//! Time: the world steps at [`STEP_RATE_HZ`] = 600 Hz (1/600 s), the least common multiple of the
//! default rates, so every acquisition lands exactly on a step: robot state 200 Hz (every 3 steps),
//! ultrasound 50 Hz (every 12), markers and camera 30 Hz (every 20). Step `n` is at `n / 600` s; device
//! rates must divide 600. Nothing depends on the wall clock, so a scenario and its seeds give the same
//! frames on every run, as fast as the CPU allows.
//!
//! Sweep progress (what `[[motion]] at_progress` refers to): the larger of
//! - what the runner reports with [`SimWorld::report_sweep_progress`] (the controller knows where it is
//!   along its plan), and
//! - if the runner handed over the planned path ([`SimWorld::set_planned_path`]): the arc length
//!   fraction of the point of that path nearest to the probe tip, while the probe is in contact
//!   (> 0.5 N) within 15 mm of the path. The path is kept in the object frame, so it stays valid
//!   while the object moves.
//!
//! The progress never decreases.
//!
//! Expensive products are made when polled, not at their tick: a tick records a [`Snapshot`] (the
//! true poses at that instant) and the device renders it on `poll`.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use nalgebra::{Isometry3, Matrix4, Point2, Point3, Translation3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::line::polyline;
use marus_pipeline::synthetic::{MARKER_DIAMETER_MM, Scene, Table, scene_sees};

use crate::device::{MarkerObservation, RobotState, Stamped};

use super::SimOptions;
use super::motion::MotionTimeline;
use super::phantom::{SimPhantom, Vessel};
use super::robot::{RobotModel, probe_pointing_down};
use super::scenario::{FaultSpec, FaultSpecKind, Scenario};
use super::ultrasound::BmodeGeometry;

/// Steps per second of the world.
pub const STEP_RATE_HZ: u32 = 600;

/// The world shared by the device handles.
pub type SharedWorld = Arc<Mutex<SimWorld>>;

/// Locks the world (a panic elsewhere cannot leave it half-stepped: every step completes under the lock,
/// so a poisoned lock still holds a consistent world).
pub fn lock(world: &SharedWorld) -> MutexGuard<'_, SimWorld> {
    world.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The true state at one acquisition tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot {
    /// Tick number of its sensor (frame index).
    pub index: u64,
    /// Acquisition time, s.
    pub time_s: f64,
    /// Where the probe really was.
    pub base_from_probe: Isometry3<f64>,
    /// Where the object really was.
    pub base_from_object: Isometry3<f64>,
}

/// What a marker tick left for the marker source.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum MarkerTick {
    /// Ready observations (truth mode).
    Observed(Stamped<Vec<MarkerObservation>>),
    /// A snapshot to render and detect on poll (IR mode).
    ToDetect(Snapshot),
}

/// Sweep progress measured along a planned path.
#[derive(Debug, Clone, PartialEq)]
struct PathProgress {
    path_object_mm: Vec<Point3<f64>>,
    length_mm: f64,
}

/// The world.
#[derive(Debug)]
pub struct SimWorld {
    scenario: Scenario,
    pub(crate) options: SimOptions,
    phantom: Arc<SimPhantom>,
    base_from_camera: Isometry3<f64>,
    intrinsics: CameraIntrinsics,
    bmode: BmodeGeometry,
    step: u64,
    requested_s: f64,
    pub(crate) robot: RobotModel,
    timeline: MotionTimeline,
    reported_progress: f64,
    path_progress: Option<PathProgress>,
    progress: f64,
    latest_state: Stamped<RobotState>,
    probe_history: Vec<(f64, Isometry3<f64>)>,
    pub(crate) ultrasound_pending: VecDeque<Snapshot>,
    pub(crate) ultrasound_dropped: u64,
    ultrasound_index: u64,
    pub(crate) marker_pending: VecDeque<MarkerTick>,
    pub(crate) marker_dropped: u64,
    marker_index: u64,
    camera_latest: Option<Snapshot>,
    camera_index: u64,
    marker_rng: ChaCha8Rng,
    /// When each of the scenario's `[[fault]]`s started (`None`: not yet).
    fault_started_s: Vec<Option<f64>>,
    /// Ultrasound connection cuts the source has yet to report (one per `ultrasound_cut` fault).
    pub(crate) ultrasound_cuts_pending: u32,
}

/// A standard normal draw (Box-Muller; one value per call keeps the stream simple to reason about).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    use rand::Rng;
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The seed of one named noise stream of a scenario.
pub(crate) fn stream_seed(seed: u64, stream: u64) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03)
}

impl SimWorld {
    /// A world at t = 0 for a validated scenario and checked options.
    pub(crate) fn new(scenario: Scenario, options: SimOptions) -> Self {
        let phantom = Arc::new(SimPhantom::from_scenario(&scenario));
        let base_from_object = scenario.base_from_object_initial();
        let home = options.robot.home.unwrap_or_else(|| {
            let beside =
                base_from_object * Point3::new(0.0, 0.5 * scenario.phantom.size_mm[1] + 150.0, 250.0);
            Isometry3::from_parts(Translation3::from(beside.coords), probe_pointing_down())
        });
        let robot = RobotModel::new(options.robot.clone(), home);
        let timeline = MotionTimeline::new(base_from_object, scenario.object_motions());
        let latest_state = Stamped::new(0.0, robot.state());
        let fault_started_s = vec![None; scenario.faults.len()];
        let mut world = Self {
            fault_started_s,
            ultrasound_cuts_pending: 0,
            base_from_camera: scenario.base_from_camera(),
            intrinsics: scenario.intrinsics(),
            bmode: BmodeGeometry::new(&options.ultrasound, scenario.sweep.image_depth_mm),
            marker_rng: ChaCha8Rng::seed_from_u64(stream_seed(scenario.noise.seed, 1)),
            scenario,
            options,
            phantom,
            step: 0,
            requested_s: 0.0,
            robot,
            timeline,
            reported_progress: 0.0,
            path_progress: None,
            progress: 0.0,
            latest_state,
            probe_history: vec![(0.0, home)],
            ultrasound_pending: VecDeque::new(),
            ultrasound_dropped: 0,
            ultrasound_index: 0,
            marker_pending: VecDeque::new(),
            marker_dropped: 0,
            marker_index: 0,
            camera_latest: None,
            camera_index: 0,
        };
        world.acquire();
        world
    }

    /// Advances the requested time by `dt_s` and steps to it.
    pub fn advance(&mut self, dt_s: f64) {
        if dt_s.is_finite() && dt_s > 0.0 {
            self.advance_to(self.requested_s + dt_s);
        }
    }

    /// Current time, s: the time of the last step (at most one step behind the requested time).
    pub fn time_s(&self) -> f64 {
        self.step as f64 / f64::from(STEP_RATE_HZ)
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The options.
    pub fn options(&self) -> &SimOptions {
        &self.options
    }

    /// The phantom (object frame).
    pub fn phantom(&self) -> &Arc<SimPhantom> {
        &self.phantom
    }

    /// Steps until the last step not after `t_s` (no-op for a past time). The requested time is
    /// remembered, so many small advances add up even when each is shorter than a step.
    pub fn advance_to(&mut self, t_s: f64) {
        if !t_s.is_finite() {
            return;
        }
        self.requested_s = self.requested_s.max(t_s);
        // A hair of tolerance so that t_s = n / 600 lands on step n.
        let target = (self.requested_s * f64::from(STEP_RATE_HZ) + 1e-6).floor();
        if !target.is_finite() || target <= self.step as f64 {
            return;
        }
        let target = target as u64;
        while self.step < target {
            self.step_once();
        }
    }

    fn step_once(&mut self) {
        self.step += 1;
        let now = self.time_s();
        self.timeline.trigger(self.progress, now);
        self.trigger_faults(now);
        let base_from_object = self.timeline.base_from_object(now);
        let dt = 1.0 / f64::from(STEP_RATE_HZ);
        self.robot.step(dt, &self.phantom, &base_from_object);
        self.acquire();
    }

    /// Starts every `[[fault]]` whose progress has come.
    fn trigger_faults(&mut self, now_s: f64) {
        for (fault, started) in self.scenario.faults.iter().zip(&mut self.fault_started_s) {
            if started.is_none() && self.progress >= fault.at_progress {
                *started = Some(now_s);
                if fault.kind == FaultSpecKind::UltrasoundCut {
                    self.ultrasound_cuts_pending += 1;
                }
            }
        }
    }

    /// The `[[fault]]`s of `kind` under way at `t_s`.
    fn faults_at(&self, kind: FaultSpecKind, t_s: f64) -> impl Iterator<Item = &FaultSpec> {
        self.scenario
            .faults
            .iter()
            .zip(&self.fault_started_s)
            .filter(move |(f, started)| {
                f.kind == kind && started.is_some_and(|s| t_s >= s && t_s < s + f.duration_s)
            })
            .map(|(f, _)| f)
    }

    fn fault_at(&self, kind: FaultSpecKind, t_s: f64) -> bool {
        self.faults_at(kind, t_s).next().is_some()
    }

    /// When each `[[fault]]` started (`None`: it did not), in the scenario's order.
    pub fn fault_start_times_s(&self) -> &[Option<f64>] {
        &self.fault_started_s
    }

    /// The robot's state as its sensors report it: the measured force replaced while a `contact_lost`
    /// or `force_spike` fault lasts (the arm's own force control still feels the real contact).
    fn measured_state(&self, now_s: f64) -> RobotState {
        let mut state = self.robot.state();
        let axial = if self.fault_at(FaultSpecKind::ContactLost, now_s) {
            Some(0.0)
        } else {
            self.faults_at(FaultSpecKind::ForceSpike, now_s)
                .find_map(|f| f.force_n)
        };
        if let Some(force_n) = axial {
            state.wrench.force_n = nalgebra::Vector3::new(0.0, 0.0, force_n * self.options.robot.wrench_sign);
        }
        state
    }

    /// Records whatever is due at the current step.
    fn acquire(&mut self) {
        let now = self.time_s();
        let step = self.step;
        let due = |rate_hz: u32| step.is_multiple_of(u64::from(STEP_RATE_HZ / rate_hz));
        let base_from_object = self.timeline.base_from_object(now);
        let snapshot = |index: u64, robot: &RobotModel| Snapshot {
            index,
            time_s: now,
            base_from_probe: robot.pose,
            base_from_object,
        };
        let state_gap = self.options.robot.state_gaps.iter().any(|gap| gap.contains(now))
            || self.fault_at(FaultSpecKind::RobotStateGap, now);
        if due(self.options.robot.state_rate_hz) && !state_gap {
            self.latest_state = Stamped::new(now, self.measured_state(now));
            if step > 0 {
                self.probe_history.push((now, self.robot.pose));
            }
            self.update_path_progress(&base_from_object);
        }
        let ultrasound_silent = self.fault_at(FaultSpecKind::UltrasoundGap, now)
            || self.fault_at(FaultSpecKind::UltrasoundCut, now);
        let camera_silent = self.fault_at(FaultSpecKind::CameraDropout, now);
        if due(self.options.ultrasound.frame_rate_hz) && !ultrasound_silent {
            self.ultrasound_pending
                .push_back(snapshot(self.ultrasound_index, &self.robot));
            self.ultrasound_index += 1;
            while self.ultrasound_pending.len() > self.options.ultrasound.max_pending_frames {
                self.ultrasound_pending.pop_front();
                self.ultrasound_dropped += 1;
            }
        }
        if due(self.options.camera.frame_rate_hz) && !camera_silent {
            self.camera_latest = Some(snapshot(self.camera_index, &self.robot));
            self.camera_index += 1;
        }
        let marker_rate = match self.options.markers.mode {
            super::MarkerMode::Truth => self.options.markers.rate_hz,
            super::MarkerMode::IrDetection => self.options.markers.ir_rate_hz,
        };
        if due(marker_rate) && !camera_silent {
            let tick = snapshot(self.marker_index, &self.robot);
            self.marker_index += 1;
            let entry = match self.options.markers.mode {
                super::MarkerMode::Truth => {
                    MarkerTick::Observed(Stamped::new(now, self.observe_markers(&tick)))
                }
                super::MarkerMode::IrDetection => MarkerTick::ToDetect(tick),
            };
            self.marker_pending.push_back(entry);
            while self.marker_pending.len() > self.options.markers.max_pending {
                self.marker_pending.pop_front();
                self.marker_dropped += 1;
            }
        }
    }

    fn update_path_progress(&mut self, base_from_object: &Isometry3<f64>) {
        let Some(path) = &self.path_progress else { return };
        let Some(contact) = self.robot.contact else { return };
        if contact.force_base_n.norm() < 0.5 || path.length_mm <= 0.0 {
            return;
        }
        let tip = base_from_object.inverse_transform_point(&Point3::from(self.robot.pose.translation.vector));
        if let Some(closest) = polyline::closest(&tip, &path.path_object_mm)
            && closest.distance < 15.0
        {
            self.progress = self.progress.max(closest.arc_length / path.length_mm);
        }
    }

    /// Reports the sweep progress (fraction of the planned path done); it triggers scripted motions.
    pub fn report_sweep_progress(&mut self, fraction: f64) {
        if fraction.is_finite() {
            self.reported_progress = self.reported_progress.max(fraction.clamp(0.0, 1.0));
            self.progress = self.progress.max(self.reported_progress);
        }
    }

    /// Hands over the planned path (base frame, as planned now) so the world measures the progress itself.
    pub fn set_planned_path(&mut self, path_base_mm: &[Point3<f64>]) {
        let object_from_base = self.timeline.base_from_object(self.time_s()).inverse();
        let path_object_mm: Vec<Point3<f64>> = path_base_mm.iter().map(|p| object_from_base * p).collect();
        let length_mm = polyline::length(&path_object_mm);
        self.path_progress = Some(PathProgress {
            path_object_mm,
            length_mm,
        });
    }

    /// The sweep progress the motions are triggered by.
    pub fn sweep_progress(&self) -> f64 {
        self.progress
    }

    /// The newest published robot state.
    pub(crate) fn latest_state(&self) -> Stamped<RobotState> {
        self.latest_state.clone()
    }

    /// The newest camera tick.
    pub(crate) fn camera_latest(&self) -> Option<Snapshot> {
        self.camera_latest
    }

    // -----------------------------------------------------------------------------------------------------
    // Ground truth

    /// The true `base_from_object` at `t_s` (any past time; a future time assumes no new motion starts).
    pub fn base_from_object(&self, t_s: f64) -> Isometry3<f64> {
        self.timeline.base_from_object(t_s)
    }

    /// When each scripted motion started (`None`: not yet).
    pub fn motion_start_times_s(&self) -> Vec<Option<f64>> {
        self.timeline.start_times_s().to_vec()
    }

    /// Whether the object is moving at `t_s`.
    pub fn object_moving_at(&self, t_s: f64) -> bool {
        self.timeline.moving_at(t_s)
    }

    /// The true camera pose.
    pub fn base_from_camera(&self) -> Isometry3<f64> {
        self.base_from_camera
    }

    /// The true camera intrinsics.
    pub fn intrinsics(&self) -> &CameraIntrinsics {
        &self.intrinsics
    }

    /// The vessels, object frame at the start (the object frame moves with the object).
    pub fn vessels_object(&self) -> &[Vessel] {
        &self.phantom.vessels
    }

    /// The true centre line of the drawn stroke on the surface, object frame, every `spacing_mm`.
    pub fn line_object_mm(&self, spacing_mm: f64) -> Vec<Point3<f64>> {
        self.phantom.line_on_surface(spacing_mm)
    }

    /// The same line in the base frame at `t_s`.
    pub fn line_base_mm(&self, t_s: f64, spacing_mm: f64) -> Vec<Point3<f64>> {
        let base_from_object = self.base_from_object(t_s);
        self.line_object_mm(spacing_mm)
            .into_iter()
            .map(|p| base_from_object * p)
            .collect()
    }

    /// Marker sphere centres, object frame (scenario order).
    pub fn markers_object_mm(&self) -> Vec<Point3<f64>> {
        self.phantom.markers.iter().map(|m| m.centre_mm).collect()
    }

    /// Marker sphere centres in the camera frame at `t_s`, without noise.
    pub fn markers_camera_mm(&self, t_s: f64) -> Vec<Point3<f64>> {
        let camera_from_object = self.base_from_camera.inverse() * self.base_from_object(t_s);
        self.markers_object_mm()
            .into_iter()
            .map(|p| camera_from_object * p)
            .collect()
    }

    /// The true probe pose now.
    pub fn base_from_probe(&self) -> Isometry3<f64> {
        self.robot.pose
    }

    /// The true probe pose at a past time `t_s`, interpolated between published states (clamped to the
    /// recorded span).
    pub fn base_from_probe_at(&self, t_s: f64) -> Isometry3<f64> {
        let history = &self.probe_history;
        let after = history.partition_point(|(t, _)| *t < t_s);
        if after == 0 {
            return history[0].1;
        }
        if after >= history.len() {
            return self.robot.pose;
        }
        let (t0, p0) = history[after - 1];
        let (t1, p1) = history[after];
        let u = if t1 > t0 { (t_s - t0) / (t1 - t0) } else { 0.0 };
        p0.lerp_slerp(&p1, u)
    }

    /// The probe's true velocity now, mm/s.
    pub fn probe_velocity_mm_s(&self) -> nalgebra::Vector3<f64> {
        self.robot.velocity_mm_s()
    }

    /// The true contact force now (the probe on the tissue), N; 0 without contact.
    pub fn contact_force_n(&self) -> f64 {
        self.robot.contact.map_or(0.0, |c| c.force_base_n.norm())
    }

    /// How deep the probe face is in the gel now, mm (0 without contact).
    pub fn indentation_mm(&self) -> f64 {
        self.robot.contact.map_or(0.0, |c| c.depth_mm)
    }

    /// How often the measured force tripped the arm's own force cap.
    pub fn force_trips(&self) -> u32 {
        self.robot.force_trips
    }

    /// The B-mode pixel lattice.
    pub fn bmode_geometry(&self) -> BmodeGeometry {
        self.bmode
    }

    /// The probe calibration (pixel to probe mm).
    pub fn probe_from_image(&self) -> Matrix4<f64> {
        self.bmode.probe_from_image()
    }

    /// The scene the camera sees at a snapshot: phantom, line, markers, the arm and probe, the table.
    pub fn scene_at(&self, snapshot: &Snapshot) -> Scene {
        let object_from_base = snapshot.base_from_object.inverse();
        let occluders = self
            .options
            .arm
            .solids(&snapshot.base_from_probe)
            .iter()
            .map(|s| s.in_object(&object_from_base))
            .collect();
        Scene {
            phantom: self.phantom.shape,
            skin_rgb: [222, 178, 150],
            skin_texture_strength: 0.05,
            line: Some(self.phantom.line.clone()),
            markers: self.phantom.markers.clone(),
            occluders,
            table: self.options.camera.table.then_some(Table {
                rgb: [120, 118, 112],
                ir_albedo: 0.7,
            }),
            camera_from_object: self.base_from_camera.inverse() * snapshot.base_from_object,
            texture_seed: self.scenario.phantom.speckle_seed,
        }
    }

    /// The scene at the current instant.
    pub fn scene_now(&self) -> Scene {
        let now = self.time_s();
        self.scene_at(&Snapshot {
            index: 0,
            time_s: now,
            base_from_probe: self.robot.pose,
            base_from_object: self.base_from_object(now),
        })
    }

    /// Which markers the camera sees at a snapshot (in view and nothing in front of the centre).
    pub fn markers_visible(&self, snapshot: &Snapshot) -> Vec<bool> {
        let mut scene = self.scene_at(snapshot);
        scene.line = None;
        scene.table = None;
        scene
            .markers
            .iter()
            .enumerate()
            .map(|(index, m)| {
                let occluded = self.options.markers.occlusions.iter().any(|o| {
                    o.markers.contains(&index) && snapshot.time_s >= o.from_s && snapshot.time_s < o.to_s
                }) || self
                    .faults_at(FaultSpecKind::MarkerDropout, snapshot.time_s)
                    .any(|f| f.markers.contains(&index));
                if occluded {
                    return false;
                }
                let centre = scene.camera_from_object * m.centre_mm;
                self.intrinsics
                    .project(&centre)
                    .is_some_and(|px| self.intrinsics.contains(px))
                    && scene_sees(&scene, &centre, m.radius_mm + 0.5)
            })
            .collect()
    }

    /// True marker positions with noise, hidden ones left out, in image scan order of their pixels.
    fn observe_markers(&mut self, snapshot: &Snapshot) -> Vec<MarkerObservation> {
        let visible = self.markers_visible(snapshot);
        let camera_from_object = self.base_from_camera.inverse() * snapshot.base_from_object;
        let [across, along] = self.scenario.noise.marker_sd_mm;
        let mut seen: Vec<(Point2<f64>, MarkerObservation)> = Vec::new();
        let report_ids = self.options.markers.report_ids;
        for (index, (marker, visible)) in self.phantom.markers.iter().zip(visible).enumerate() {
            // Draw for every marker, seen or not, so the noise of one does not depend on another's visibility.
            let noise = nalgebra::Vector3::new(
                across * gaussian(&mut self.marker_rng),
                across * gaussian(&mut self.marker_rng),
                along * gaussian(&mut self.marker_rng),
            );
            if !visible {
                continue;
            }
            let centre = camera_from_object * marker.centre_mm;
            let pixel = self.intrinsics.project(&centre).unwrap_or_else(Point2::origin);
            seen.push((
                pixel,
                MarkerObservation {
                    id: report_ids.then_some(index as u32),
                    position_camera_mm: centre + noise,
                },
            ));
        }
        // A blob that is no marker (a reflection, a sticker): on the skin, where a marker's centre would be.
        let spurious: Vec<[f64; 2]> = self
            .faults_at(FaultSpecKind::SpuriousMarker, snapshot.time_s)
            .filter_map(|f| f.position_xy_mm)
            .collect();
        for xy in spurious {
            let on_skin = self.phantom.top_point(Point2::new(xy[0], xy[1]));
            let centre = camera_from_object * (on_skin + nalgebra::Vector3::z() * (0.5 * MARKER_DIAMETER_MM));
            if let Some(pixel) = self.intrinsics.project(&centre) {
                seen.push((
                    pixel,
                    MarkerObservation {
                        id: report_ids.then_some(u32::MAX),
                        position_camera_mm: centre,
                    },
                ));
            }
        }
        seen.sort_by(|a, b| a.0.y.total_cmp(&b.0.y).then(a.0.x.total_cmp(&b.0.x)));
        seen.into_iter().map(|(_, o)| o).collect()
    }
}
