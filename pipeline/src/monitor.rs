//! The object-motion monitor (paper Sec. II-E) as a pure, clock-driven state machine: fed with the
//! marker positions of every camera frame and their acquisition times, it says when to stop, when
//! the object is still again, and the re-registration to resume with (or to abort).
//!
//! ```text
//!                 reference still window
//!   Referencing ---------------------------> Tracking <---------------- resume ---+
//!        |                                     |  end marker moved > 5 mm           |
//!        |                                     v                                    |
//!        |                              WaitingForStill --- still window --> re-register
//!        |                                     ^   |  settle timeout               |
//!        |     markers back in view            |   v                               | abort
//!        +--> Lost (any marker unseen > 0.5 s)-+  Aborted <------------------------+
//! ```
//!
//! Numbers (defaults of [`MonitorParams`]), and why:
//! - **Motion**: an end marker's displacement from its reference, with its position the mean of
//!   its last 3 observations, exceeds 5 mm (the paper's threshold). A single 30 Hz frame has an
//!   along-ray noise of 1.5 mm, which makes 5 mm a 3.3 sigma event: two end markers at 30 Hz would
//!   raise a false stop every few minutes; the 3-frame mean makes it 5.8 sigma (never in
//!   practice) for 2 frames (67 ms) of extra latency (measured: 20 false stops in 5 minutes of a still
//!   scene with the single-frame test, none with the mean).
//! - **Onset**: walking back from the detection, the last time that marker's 3-frame mean was within
//!   2 mm of its reference. Frames after the onset were taken while the object moved; the
//!   controller resumes the sweep from the pose it had reached at the onset.
//! - **Still**: over the last 1.0 s every marker has at least 10 observations spanning at least
//!   0.8 s, its least-squares velocity is below 3 mm/s (the velocity estimate of 30 frames over
//!   1 s has about 1 mm/s of noise), and no observation is farther than 6 mm from the window mean
//!   (catches a jerk inside the window). The test must keep passing for 0.5 s more before the
//!   window is used: the first window that passes can still contain the slow end of the motion
//!   (a hand setting a limb down), which would bias the average by a few tenths of a mm. The window
//!   means are the averaged positions used for the registration (30 frames: noise down by 5.5x).
//!   An object creeping slower than 3 mm/s counts as still: each 5 mm of creep is then one stop and
//!   re-registration.
//! - **Watched markers**: the paper watches the two end markers; we watch every marker seen (a motion
//!   that turns the object about the line moves the side markers most), so a motion is seen by
//!   whichever markers are in view ([`MonitorParams::watch_all_markers`]).
//! - **Lost**: fewer than [`MonitorParams::min_visible_markers`] (3: the fewest that reveal any rigid
//!   motion, a turn about the axis through two markers included) seen within 0.5 s. The probe and the
//!   arm hide markers near the line's ends, where the end markers are (one or two of five, seen from an
//!   overhead camera); the markers still in view keep watching, so the sweep goes on. With fewer, the
//!   object is not watched and the controller must stop, without moving. Once enough are back the
//!   object may have moved meanwhile: the monitor waits for stillness and re-registers as after a
//!   motion. The reference needs every marker (the paper: visibility is guaranteed at initialisation).
//! - **Re-registration** needs [`MonitorParams::min_registration_markers`] (4: a fit of three plus one
//!   to cross-check it) still over the window; with fewer in view it waits (the controller lifts the
//!   probe out of the camera's line of sight meanwhile, see [`Monitor::markers_in_view`]). It uses the
//!   markers in view; the hidden ones' new reference positions are predicted by the registration.
//! - **Settle timeout**: no still window within 30 s of the detection ends the sweep.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::registration::{Decision, MarkerNoise, Registration, RegistrationParams, register_markers};

/// One marker in one camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerSample {
    /// The tracker's marker id.
    pub id: u32,
    /// Sphere centre in the camera frame, mm.
    pub position_camera_mm: Point3<f64>,
}

/// Settings of the [`Monitor`]; see the module documentation for the defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct MonitorParams {
    /// Every marker on the object, in the order used for the registration.
    pub marker_ids: Vec<u32>,
    /// The two markers at the line's ends, watched for motion.
    pub end_marker_ids: Vec<u32>,
    /// Displacement of an end marker that stops the sweep, mm.
    pub motion_threshold_mm: f64,
    /// Observations averaged for the motion test.
    pub detection_frames: usize,
    /// Displacement below which a marker still counts as at its reference (onset search), mm.
    pub onset_threshold_mm: f64,
    /// Length of the stillness window, s.
    pub still_window_s: f64,
    /// Fewest observations of each marker in the window.
    pub min_still_frames: usize,
    /// Largest marker speed that counts as still, mm/s.
    pub still_speed_mm_s: f64,
    /// Largest distance of an observation from its window mean, mm.
    pub still_radius_mm: f64,
    /// How long the still test must keep passing before the window is used, s: the first window
    /// that passes can still hold the slow tail of the motion.
    pub settle_s: f64,
    /// A marker unseen for longer than this is out of view, s.
    pub lost_timeout_s: f64,
    /// With a reference, fewer markers in view than this is "lost" (stop); at least 3.
    pub min_visible_markers: usize,
    /// A re-registration waits until this many markers are still in view; at least 4.
    pub min_registration_markers: usize,
    /// Watch every marker in view for motion (`true`), or only the end markers (the paper).
    pub watch_all_markers: bool,
    /// Longest wait for stillness after a motion, s.
    pub settle_timeout_s: f64,
    /// Noise of one observation (the averaging is accounted for by the monitor).
    pub noise: MarkerNoise,
    /// The re-registration settings (its noise fields are overwritten with `noise` and the window
    /// counts).
    pub registration: RegistrationParams,
}

impl MonitorParams {
    /// Defaults for markers `marker_ids` of which `end_marker_ids` are the line's end markers.
    pub fn new(marker_ids: Vec<u32>, end_marker_ids: Vec<u32>) -> Self {
        Self {
            marker_ids,
            end_marker_ids,
            motion_threshold_mm: 5.0,
            detection_frames: 3,
            onset_threshold_mm: 2.0,
            still_window_s: 1.0,
            min_still_frames: 10,
            still_speed_mm_s: 3.0,
            still_radius_mm: 6.0,
            settle_s: 0.5,
            lost_timeout_s: 0.5,
            min_visible_markers: 3,
            min_registration_markers: 4,
            watch_all_markers: true,
            settle_timeout_s: 30.0,
            noise: MarkerNoise::default(),
            registration: RegistrationParams::default(),
        }
    }
}

/// Where the monitor is.
#[derive(Debug, Clone, PartialEq)]
pub enum MonitorState {
    /// Waiting for a still window to take the reference positions.
    Referencing,
    /// Reference set; watching the end markers.
    Tracking,
    /// A motion was detected (or markers came back): waiting for a still window.
    WaitingForStill {
        /// When the motion (or the loss) began, s.
        onset_s: f64,
        /// When it was detected, s.
        detected_s: f64,
        /// Since when the still test has passed without interruption, s.
        still_since_s: Option<f64>,
    },
    /// Some markers are not seen.
    Lost {
        /// Since when, s (the earliest last sighting of the missing markers).
        since_s: f64,
        /// Whether a reference existed when they were lost.
        had_reference: bool,
    },
    /// The sweep must end (registration rejected or settle timeout); terminal.
    Aborted,
}

/// The result of a re-registration after the object came to rest.
#[derive(Debug, Clone)]
pub struct Reregistration {
    /// The registration (transform, `e_mc`, excluded markers, decision, expected path error).
    pub registration: Registration,
    /// Reference positions used (before), in `marker_ids` order, mm.
    pub before_mm: Vec<Point3<f64>>,
    /// Averaged positions after the motion, mm (only the markers in `used_markers`).
    pub after_mm: Vec<Point3<f64>>,
    /// Indices (in `marker_ids` order) of the markers the registration used: those in view in the
    /// still window. `before_mm` holds the same subset; the registration's `excluded_markers` are
    /// already mapped to `marker_ids` indices.
    pub used_markers: Vec<usize>,
    /// When the motion began (use it for the breakpoint), s.
    pub onset_s: f64,
    /// When the object was found still (end of the still window), s.
    pub still_s: f64,
    /// The object's pose now relative to its pose at the first reference (camera frame):
    /// every accepted `after_from_before` composed.
    pub current_from_initial: Isometry3<f64>,
}

/// Why the monitor aborted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortReason {
    /// The re-registration was rejected (inconsistent markers or `e_mc` too large).
    RegistrationRejected,
    /// The object did not come to rest within the settle timeout.
    NotStill,
    /// The registration could not be computed (degenerate markers).
    RegistrationFailed,
}

/// What one observation changed.
#[derive(Debug, Clone)]
pub enum MonitorEvent {
    /// Nothing new.
    Nothing,
    /// Reference positions taken (averaged over the still window).
    ReferenceSet {
        /// Time, s.
        time_s: f64,
    },
    /// An end marker moved: stop the robot.
    MotionDetected {
        /// The marker that moved.
        marker_id: u32,
        /// Its displacement from the reference (3-frame mean), mm.
        displacement_mm: f64,
        /// Estimated start of the motion, s.
        onset_s: f64,
        /// Time of the detecting observation, s.
        detected_s: f64,
    },
    /// Markers not seen for longer than the timeout: stop the robot.
    MarkersLost {
        /// The missing markers.
        ids: Vec<u32>,
        /// The earliest last sighting among them, s.
        since_s: f64,
    },
    /// All markers are seen again; the monitor now waits for stillness and re-registers.
    MarkersRecovered {
        /// Time, s.
        time_s: f64,
    },
    /// The object is still again and was re-registered: resume (new reference set) or abort.
    Reregistered(Box<Reregistration>),
    /// The sweep must end.
    Aborted(AbortReason),
}

/// The monitor: feed every camera frame to [`Monitor::observe`] in time order.
#[derive(Debug, Clone)]
pub struct Monitor {
    params: MonitorParams,
    state: MonitorState,
    history: Vec<VecDeque<(f64, Point3<f64>)>>,
    last_seen_s: Vec<Option<f64>>,
    reference: Option<Vec<Point3<f64>>>,
    reference_frames: usize,
    path_mm: Option<Vec<Point3<f64>>>,
    current_from_initial: Isometry3<f64>,
    started_s: Option<f64>,
}

/// Upper bound on the stored observations per marker (10 s at 30 Hz): keeps the window and onset
/// search bounded whatever the caller feeds.
const HISTORY_CAP: usize = 300;

impl Monitor {
    /// A monitor in [`MonitorState::Referencing`].
    pub fn new(params: MonitorParams) -> Self {
        let count = params.marker_ids.len();
        Self {
            params,
            state: MonitorState::Referencing,
            history: vec![VecDeque::new(); count],
            last_seen_s: vec![None; count],
            reference: None,
            reference_frames: 0,
            path_mm: None,
            current_from_initial: Isometry3::identity(),
            started_s: None,
        }
    }

    /// The current state.
    pub fn state(&self) -> &MonitorState {
        &self.state
    }

    /// The reference marker positions (in `marker_ids` order), once set.
    pub fn reference(&self) -> Option<&[Point3<f64>]> {
        self.reference.as_deref()
    }

    /// The remaining sweep path in the current reference frame (camera, mm), used for the expected
    /// path error of the next re-registration; the monitor maps it into each new object pose.
    pub fn set_path(&mut self, path_mm: Vec<Point3<f64>>) {
        self.path_mm = Some(path_mm);
    }

    /// The path as currently mapped.
    pub fn path(&self) -> Option<&[Point3<f64>]> {
        self.path_mm.as_deref()
    }

    /// Gives the marker positions of a frame from a source without identities (a camera-based detector)
    /// this monitor's ids: each detection goes to the marker expected nearest, within `gate_mm`, by an
    /// optimal assignment. A marker's expected position is its last observation when recent, else its
    /// reference (current while the object is still, predicted by the last re-registration for markers
    /// that were hidden); a marker hidden while the object moves has none until it is re-registered, so
    /// it cannot be confused with another. Before any observation, detections take the ids in order
    /// (all markers are in view when the reference is taken). Detections matching no marker are dropped.
    pub fn label(&self, positions: &[Point3<f64>], time_s: f64, gate_mm: f64) -> Vec<MarkerSample> {
        let ids = &self.params.marker_ids;
        if self.history.iter().all(VecDeque::is_empty) {
            return positions
                .iter()
                .zip(ids)
                .map(|(p, &id)| MarkerSample {
                    id,
                    position_camera_mm: *p,
                })
                .collect();
        }
        let moving = matches!(self.state, MonitorState::WaitingForStill { .. });
        let mut expected: Vec<Option<Point3<f64>>> = (0..ids.len())
            .map(|k| match (self.history[k].back(), &self.reference) {
                (Some(&(t, p)), _) if time_s - t <= self.params.lost_timeout_s => Some(p),
                _ if moving => None,
                (_, Some(reference)) => Some(reference[k]),
                (Some(&(_, p)), None) => Some(p),
                (None, None) => None,
            })
            .collect();
        self.predict_unseen(&mut expected, time_s);
        let cost: Vec<Vec<f64>> = expected
            .iter()
            .map(|e| {
                positions
                    .iter()
                    .map(|p| e.map_or(f64::INFINITY, |e| (p - e).norm()))
                    .collect()
            })
            .collect();
        crate::markers::assign_min_cost(&cost, gate_mm)
            .iter()
            .enumerate()
            .filter_map(|(k, d)| {
                d.map(|d| MarkerSample {
                    id: ids[k],
                    position_camera_mm: positions[d],
                })
            })
            .collect()
    }

    /// Where the markers not seen lately should be: the rigid motion that takes the reference positions
    /// of the markers in view to where they are now, applied to the others' reference positions. A
    /// marker hidden while the object moved (under the arm, say) comes back far from where it was last
    /// seen; without the prediction it could never be told apart again. Needs three markers in view.
    fn predict_unseen(&self, expected: &mut [Option<Point3<f64>>], time_s: f64) {
        let Some(reference) = &self.reference else { return };
        if expected.iter().all(Option::is_some) {
            return;
        }
        let recent = |k: usize| {
            self.history[k]
                .back()
                .filter(|(t, _)| time_s - t <= self.params.lost_timeout_s)
                .map(|(_, p)| *p)
        };
        let (from, to): (Vec<Point3<f64>>, Vec<Point3<f64>>) = (0..expected.len())
            .filter_map(|k| recent(k).map(|p| (reference[k], p)))
            .unzip();
        let Ok(now_from_reference) = crate::calibration::rigid::fit_rigid(&from, &to, 3) else {
            return;
        };
        for (k, e) in expected.iter_mut().enumerate() {
            if e.is_none() {
                *e = Some(now_from_reference * reference[k]);
            }
        }
    }

    /// One camera frame: the markers seen in it (unknown ids are ignored) at acquisition time
    /// `time_s`. Call it for frames without markers too (an empty slice), so lost markers are noticed.
    pub fn observe(&mut self, markers: &[MarkerSample], time_s: f64) -> MonitorEvent {
        if self.state == MonitorState::Aborted || !time_s.is_finite() {
            return MonitorEvent::Nothing;
        }
        self.started_s.get_or_insert(time_s);
        for sample in markers {
            if !sample.position_camera_mm.coords.iter().all(|c| c.is_finite()) {
                continue;
            }
            if let Some(k) = self.params.marker_ids.iter().position(|&id| id == sample.id) {
                let history = &mut self.history[k];
                if history.back().is_some_and(|&(t, _)| t >= time_s) {
                    continue; // out of order or duplicate
                }
                history.push_back((time_s, sample.position_camera_mm));
                if history.len() > HISTORY_CAP {
                    history.pop_front();
                }
                self.last_seen_s[k] = Some(time_s);
            }
        }

        if let Some(event) = self.check_lost(time_s) {
            return event;
        }
        match self.state.clone() {
            MonitorState::Referencing => {
                match self.still_window(time_s, f64::NEG_INFINITY, self.history.len()) {
                    Some((means, frames)) => {
                        self.reference = Some(means.into_iter().flatten().collect());
                        self.reference_frames = frames;
                        self.state = MonitorState::Tracking;
                        MonitorEvent::ReferenceSet { time_s }
                    }
                    None => MonitorEvent::Nothing,
                }
            }
            MonitorState::Tracking => self.check_motion(time_s),
            MonitorState::WaitingForStill {
                onset_s,
                detected_s,
                still_since_s,
            } => match (
                self.still_window(time_s, onset_s, self.params.min_registration_markers.max(4)),
                still_since_s,
            ) {
                (Some((after, frames)), Some(since)) if time_s - since >= self.params.settle_s => {
                    self.reregister(&after, frames, onset_s, time_s)
                }
                (still, since) => {
                    let still_since_s = if still.is_some() {
                        since.or(Some(time_s))
                    } else {
                        None
                    };
                    if time_s - detected_s > self.params.settle_timeout_s {
                        self.state = MonitorState::Aborted;
                        return MonitorEvent::Aborted(AbortReason::NotStill);
                    }
                    self.state = MonitorState::WaitingForStill {
                        onset_s,
                        detected_s,
                        still_since_s,
                    };
                    MonitorEvent::Nothing
                }
            },
            MonitorState::Lost {
                since_s,
                had_reference,
            } => {
                let back = self
                    .last_seen_s
                    .iter()
                    .filter(|seen| {
                        seen.is_some_and(|t| time_s - t <= self.params.lost_timeout_s && t > since_s)
                    })
                    .count();
                let needed = if had_reference {
                    self.min_in_view()
                } else {
                    self.history.len()
                };
                if back >= needed {
                    self.state = if had_reference {
                        MonitorState::WaitingForStill {
                            onset_s: since_s,
                            detected_s: time_s,
                            still_since_s: None,
                        }
                    } else {
                        MonitorState::Referencing
                    };
                    MonitorEvent::MarkersRecovered { time_s }
                } else {
                    MonitorEvent::Nothing
                }
            }
            MonitorState::Aborted => MonitorEvent::Nothing,
        }
    }

    /// How many markers were seen within the lost timeout before `time_s`.
    pub fn markers_in_view(&self, time_s: f64) -> usize {
        self.last_seen_s
            .iter()
            .filter(|seen| seen.is_some_and(|t| time_s - t <= self.params.lost_timeout_s))
            .count()
    }

    /// The fewest markers in view that still watch the object.
    fn min_in_view(&self) -> usize {
        self.params
            .min_visible_markers
            .max(3)
            .min(self.params.marker_ids.len())
    }

    fn check_lost(&mut self, time_s: f64) -> Option<MonitorEvent> {
        if matches!(self.state, MonitorState::Lost { .. } | MonitorState::Aborted) {
            return None;
        }
        let started = self.started_s.unwrap_or(time_s);
        let timeout = self.params.lost_timeout_s;
        let missing: Vec<(u32, f64)> = self
            .params
            .marker_ids
            .iter()
            .zip(&self.last_seen_s)
            .filter_map(|(&id, seen)| {
                let last = seen.unwrap_or(started);
                (time_s - last > timeout).then_some((id, last))
            })
            .collect();
        let in_view = self.params.marker_ids.len() - missing.len();
        let lost = if self.reference.is_none() {
            // Without a reference every marker is needed (the reference takes them all).
            !missing.is_empty()
        } else {
            let end_marker_missing = !self.params.watch_all_markers
                && missing
                    .iter()
                    .any(|(id, _)| self.params.end_marker_ids.contains(id));
            in_view < self.min_in_view() || end_marker_missing
        };
        if !lost {
            return None;
        }
        let since_s = missing.iter().map(|m| m.1).fold(f64::INFINITY, f64::min);
        self.state = MonitorState::Lost {
            since_s,
            had_reference: self.reference.is_some(),
        };
        Some(MonitorEvent::MarkersLost {
            ids: missing.iter().map(|m| m.0).collect(),
            since_s,
        })
    }

    /// Mean of the last `detection_frames` observations of marker `k` ending at history index `end`.
    fn recent_mean(&self, k: usize, end: usize) -> Option<Point3<f64>> {
        let frames = self.params.detection_frames.max(1);
        if end + 1 < frames {
            return None;
        }
        let history = &self.history[k];
        let sum: Vector3<f64> = (end + 1 - frames..=end).map(|i| history[i].1.coords).sum();
        Some(Point3::from(sum / frames as f64))
    }

    fn check_motion(&mut self, time_s: f64) -> MonitorEvent {
        let Some(reference) = self.reference.clone() else {
            return MonitorEvent::Nothing;
        };
        for &id in &self.params.end_marker_ids {
            let Some(k) = self.params.marker_ids.iter().position(|&m| m == id) else {
                continue;
            };
            let Some(last) = self.history[k].len().checked_sub(1) else {
                continue;
            };
            let Some(mean) = self.recent_mean(k, last) else {
                continue;
            };
            let displacement_mm = (mean - reference[k]).norm();
            if displacement_mm > self.params.motion_threshold_mm {
                let onset_s = self.onset(k, &reference[k], last);
                self.state = MonitorState::WaitingForStill {
                    onset_s,
                    detected_s: time_s,
                    still_since_s: None,
                };
                return MonitorEvent::MotionDetected {
                    marker_id: id,
                    displacement_mm,
                    onset_s,
                    detected_s: time_s,
                };
            }
        }
        MonitorEvent::Nothing
    }

    /// The last time before `end` at which marker `k`'s recent mean was within the onset threshold
    /// of its reference (the oldest stored observation if none is).
    fn onset(&self, k: usize, reference: &Point3<f64>, end: usize) -> f64 {
        let history = &self.history[k];
        for i in (0..end).rev() {
            if let Some(mean) = self.recent_mean(k, i)
                && (mean - reference).norm() <= self.params.onset_threshold_mm
            {
                return history[i].0;
            }
        }
        history.front().map_or(0.0, |h| h.0)
    }

    /// The window means of the markers in view if they are all still over the window ending at
    /// `time_s` (and starting after `not_before_s`) and at least `needed` of them are, with the
    /// smallest observation count. A marker without enough observations in the window (out of view)
    /// has no mean; one in view that moves makes the window not still.
    fn still_window(
        &self,
        time_s: f64,
        not_before_s: f64,
        needed: usize,
    ) -> Option<(Vec<Option<Point3<f64>>>, usize)> {
        let window = self.params.still_window_s;
        let start = (time_s - window).max(not_before_s);
        if time_s - start < 0.8 * window {
            return None;
        }
        let mut means = Vec::with_capacity(self.history.len());
        let mut min_frames = usize::MAX;
        for history in &self.history {
            let samples: Vec<(f64, Point3<f64>)> =
                history.iter().copied().filter(|(t, _)| *t > start).collect();
            let spans_window =
                samples.len() >= 2 && samples[samples.len() - 1].0 - samples[0].0 >= 0.8 * window;
            if samples.len() < self.params.min_still_frames.max(2) || !spans_window {
                means.push(None);
                continue;
            }
            let n = samples.len() as f64;
            let mean_t = samples.iter().map(|s| s.0).sum::<f64>() / n;
            let mean_p: Vector3<f64> = samples.iter().map(|s| s.1.coords).sum::<Vector3<f64>>() / n;
            let (mut stt, mut stp) = (0.0, Vector3::zeros());
            for (t, p) in &samples {
                stt += (t - mean_t) * (t - mean_t);
                stp += (p.coords - mean_p) * (t - mean_t);
            }
            let velocity = if stt > 0.0 { stp / stt } else { Vector3::zeros() };
            if velocity.norm() > self.params.still_speed_mm_s {
                return None;
            }
            if samples
                .iter()
                .any(|(_, p)| (p.coords - mean_p).norm() > self.params.still_radius_mm)
            {
                return None;
            }
            means.push(Some(Point3::from(mean_p)));
            min_frames = min_frames.min(samples.len());
        }
        (means.iter().flatten().count() >= needed.min(self.history.len())).then_some((means, min_frames))
    }

    fn reregister(
        &mut self,
        after: &[Option<Point3<f64>>],
        frames: usize,
        onset_s: f64,
        time_s: f64,
    ) -> MonitorEvent {
        let Some(reference) = self.reference.clone() else {
            if after.iter().all(Option::is_some) {
                self.reference = Some(after.iter().flatten().copied().collect());
                self.reference_frames = frames;
                self.state = MonitorState::Tracking;
                return MonitorEvent::ReferenceSet { time_s };
            }
            return MonitorEvent::Nothing;
        };
        let used: Vec<usize> = (0..after.len()).filter(|&k| after[k].is_some()).collect();
        let before: Vec<Point3<f64>> = used.iter().map(|&k| reference[k]).collect();
        let after_used: Vec<Point3<f64>> = used.iter().filter_map(|&k| after[k]).collect();
        let mut params = self.params.registration.clone();
        params.noise_before = MarkerNoise {
            frames_averaged: self.reference_frames,
            ..self.params.noise
        };
        params.noise_after = MarkerNoise {
            frames_averaged: frames,
            ..self.params.noise
        };
        let Ok(mut registration) = register_markers(&before, &after_used, self.path_mm.as_deref(), &params)
        else {
            self.state = MonitorState::Aborted;
            return MonitorEvent::Aborted(AbortReason::RegistrationFailed);
        };
        for index in &mut registration.excluded_markers {
            *index = used[*index];
        }
        if registration.decision == Decision::Resume {
            let motion = registration.after_from_before;
            self.current_from_initial = motion * self.current_from_initial;
            if let Some(path) = &mut self.path_mm {
                for p in path.iter_mut() {
                    *p = motion * *p;
                }
            }
            // Markers in view take their measured position (a slipped one stays where it now is on
            // the skin); hidden ones are predicted by the registration.
            let new_reference = (0..reference.len())
                .map(|k| after[k].unwrap_or_else(|| motion * reference[k]))
                .collect();
            self.reference = Some(new_reference);
            self.reference_frames = frames;
            self.state = MonitorState::Tracking;
        } else {
            self.state = MonitorState::Aborted;
        }
        MonitorEvent::Reregistered(Box::new(Reregistration {
            registration,
            before_mm: before,
            after_mm: after_used,
            used_markers: used,
            onset_s,
            still_s: time_s,
            current_from_initial: self.current_from_initial,
        }))
    }
}

#[cfg(test)]
mod tests;
