//! The monitor on simulated 30 Hz marker streams: detection latency and onset, stillness, the
//! re-registration error on the path, false alarms, lost markers, a slipped marker, deformation
//! (abort) and a settle timeout.

use super::*;
use crate::registration::tests::scenario::{measure, motion, random_layout};
use nalgebra::{Translation3, UnitQuaternion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const FRAME_S: f64 = 1.0 / 30.0;

/// A scripted scene: the object's pose in the camera frame over time and what the camera sees.
struct Scene {
    markers_object: Vec<Point3<f64>>,
    path_object: Vec<Point3<f64>>,
    camera_from_object: Isometry3<f64>,
    /// The object motion (object frame): `start_s`, `duration_s`, the full motion.
    motion: (f64, f64, Isometry3<f64>),
    /// Marker index and slip applied with the motion (object frame, mm).
    slips: Vec<(usize, Vector3<f64>)>,
    /// After the start: a back-and-forth translation along the object x, amplitude and period.
    oscillation: Option<(f64, f64)>,
    /// Marker indices hidden during `[from, to)`.
    hidden: Vec<(usize, f64, f64)>,
    noise: MarkerNoise,
}

impl Scene {
    fn new(rng: &mut ChaCha8Rng, motion_object: Isometry3<f64>, start_s: f64, duration_s: f64) -> Self {
        let (markers_object, path_object, camera_from_object) = random_layout(rng);
        Self {
            markers_object,
            path_object,
            camera_from_object,
            motion: (start_s, duration_s, motion_object),
            slips: Vec::new(),
            hidden: Vec::new(),
            oscillation: None,
            noise: MarkerNoise::default(),
        }
    }

    /// Fraction of the motion done at `t` (smooth start and stop).
    fn progress(&self, t: f64) -> f64 {
        let (start, duration, _) = self.motion;
        let u = ((t - start) / duration).clamp(0.0, 1.0);
        0.5 - 0.5 * (std::f64::consts::PI * u).cos()
    }

    fn object_motion_at(&self, t: f64) -> Isometry3<f64> {
        let full = self.motion.2;
        let u = self.progress(t);
        let wobble = match self.oscillation {
            Some((amplitude, period)) if t > self.motion.0 => {
                amplitude * (std::f64::consts::TAU * (t - self.motion.0) / period).sin()
            }
            _ => 0.0,
        };
        Isometry3::from_parts(
            Translation3::from(full.translation.vector * u + Vector3::new(wobble, 0.0, 0.0)),
            UnitQuaternion::identity().slerp(&full.rotation, u),
        )
    }

    fn marker_camera(&self, k: usize, t: f64) -> Point3<f64> {
        let mut p = self.markers_object[k];
        for (index, slip) in &self.slips {
            if *index == k {
                p += slip * self.progress(t);
            }
        }
        self.camera_from_object * self.object_motion_at(t) * p
    }

    fn frame(&self, rng: &mut ChaCha8Rng, t: f64) -> Vec<MarkerSample> {
        (0..self.markers_object.len())
            .filter(|&k| {
                !self
                    .hidden
                    .iter()
                    .any(|&(h, from, to)| h == k && t >= from && t < to)
            })
            .map(|k| MarkerSample {
                id: 10 + k as u32,
                position_camera_mm: measure(rng, &self.marker_camera(k, t), &self.noise, 1),
            })
            .collect()
    }

    /// The true motion between the start and the end of the scripted motion, camera frame.
    fn true_after_from_before(&self) -> Isometry3<f64> {
        self.camera_from_object * self.motion.2 * self.camera_from_object.inverse()
    }

    fn path_camera(&self) -> Vec<Point3<f64>> {
        self.path_object
            .iter()
            .map(|p| self.camera_from_object * p)
            .collect()
    }

    /// Runs the monitor from 0 to `end_s`, returning every event that is not `Nothing`.
    fn run(&self, rng: &mut ChaCha8Rng, monitor: &mut Monitor, end_s: f64) -> Vec<(f64, MonitorEvent)> {
        let mut events = Vec::new();
        let frames = (end_s / FRAME_S) as usize;
        for i in 0..frames {
            let t = i as f64 * FRAME_S;
            let event = monitor.observe(&self.frame(rng, t), t);
            if !matches!(event, MonitorEvent::Nothing) {
                events.push((t, event));
            }
        }
        events
    }
}

fn monitor() -> Monitor {
    Monitor::new(MonitorParams::new(vec![10, 11, 12, 13, 14], vec![10, 11]))
}

fn path_error(estimate: &Isometry3<f64>, truth: &Isometry3<f64>, path: &[Point3<f64>]) -> f64 {
    let sum: f64 = path
        .iter()
        .map(|p| (estimate * p - truth * p).norm_squared())
        .sum();
    (sum / path.len() as f64).sqrt()
}

fn reregistration(events: &[(f64, MonitorEvent)]) -> Option<(f64, &Reregistration)> {
    events.iter().find_map(|(t, e)| match e {
        MonitorEvent::Reregistered(r) => Some((*t, r.as_ref())),
        _ => None,
    })
}

#[test]
fn motion_is_detected_and_the_object_re_registered() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let (mut latencies, mut onset_errors, mut errors, mut expected) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for trial in 0..20 {
        let motion_object = if trial % 2 == 0 {
            motion(&mut rng, 100.0, 0.0)
        } else {
            motion(&mut rng, 0.0, 25.0)
        };
        let scene = Scene::new(&mut rng, motion_object, 3.0, 2.0);
        let mut m = monitor();
        m.set_path(scene.path_camera());
        let events = scene.run(&mut rng, &mut m, 8.0);
        assert!(
            matches!(events[0].1, MonitorEvent::ReferenceSet { .. }),
            "{:?}",
            events[0]
        );
        let (detected_s, onset_s) = events
            .iter()
            .find_map(|(_, e)| match e {
                MonitorEvent::MotionDetected {
                    detected_s, onset_s, ..
                } => Some((*detected_s, *onset_s)),
                _ => None,
            })
            .expect("motion detected");
        // When a marker truly crossed 5 mm (every marker is watched).
        let crossing = (0..300)
            .map(|i| 3.0 + f64::from(i) * 0.002)
            .find(|&t| (0..5).any(|k| (scene.marker_camera(k, t) - scene.marker_camera(k, 0.0)).norm() > 5.0))
            .expect("the motion moves a marker 5 mm");
        latencies.push(detected_s - crossing);
        onset_errors.push(onset_s - 3.0);
        let (still_s, r) = reregistration(&events).expect("re-registered");
        // The motion ends at 5.0 s; a 1 s window, then 0.5 s more of stillness.
        assert!((6.0..7.0).contains(&still_s), "{still_s}");
        assert_eq!(r.registration.decision, Decision::Resume);
        assert!(r.registration.excluded_markers.is_empty());
        errors.push(path_error(
            &r.registration.after_from_before,
            &scene.true_after_from_before(),
            &scene.path_camera(),
        ));
        expected.push(r.registration.expected_path_error_mm);
        assert_eq!(*m.state(), MonitorState::Tracking);
        // The monitor's path is now in the new object pose.
        let mapped = m.path().expect("path");
        let truth = scene.true_after_from_before() * scene.path_camera()[0];
        assert!((mapped[0] - truth).norm() < 2.0);
        assert_eq!(events.len(), 3, "{events:?}");
    }
    let max = |v: &[f64]| v.iter().copied().fold(f64::MIN, f64::max);
    let min = |v: &[f64]| v.iter().copied().fold(f64::MAX, f64::min);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!(
        "monitor: detection latency {:.0}..{:.0} ms after the 5 mm crossing, onset error {:.0}..{:.0} ms, \
         path error mean {:.2} max {:.2} mm (expected {:.2} mm)",
        1000.0 * min(&latencies),
        1000.0 * max(&latencies),
        1000.0 * min(&onset_errors),
        1000.0 * max(&onset_errors),
        mean(&errors),
        max(&errors),
        mean(&expected)
    );
    // 3-frame mean: at most 2 frames plus the frame period after the crossing.
    // The 3-frame mean lags by at most 2 frames plus the frame period; noise can also make it cross
    // a little early.
    assert!(max(&latencies) < 0.11 && min(&latencies) > -0.1);
    assert!(min(&onset_errors) > -0.1 && max(&onset_errors) < 0.35);
    assert!(max(&errors) < 1.0, "{}", max(&errors));
}

#[test]
fn noise_alone_raises_no_stop() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let scene = Scene::new(&mut rng, Isometry3::identity(), 1e9, 1.0);
    let mut counts = Vec::new();
    for frames in [1, 3] {
        let mut params = MonitorParams::new(vec![10, 11, 12, 13, 14], vec![10, 11]);
        params.detection_frames = frames;
        let mut m = Monitor::new(params);
        let events = scene.run(&mut rng, &mut m, 300.0);
        counts.push(
            events
                .iter()
                .filter(|(_, e)| matches!(e, MonitorEvent::MotionDetected { .. }))
                .count(),
        );
    }
    eprintln!(
        "false stops in 5 minutes still: 1-frame test {}, 3-frame mean {}",
        counts[0], counts[1]
    );
    assert!(counts[0] > 0);
    assert_eq!(counts[1], 0);
}

#[test]
fn too_few_markers_in_view_stop_and_re_register_when_back() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut scene = Scene::new(&mut rng, Isometry3::identity(), 1e9, 1.0);
    // Three of five hidden leaves two: the object is no longer watched.
    scene.hidden = vec![(2, 3.0, 4.0), (3, 3.0, 4.0), (4, 3.2, 4.0)];
    let mut m = monitor();
    let events = scene.run(&mut rng, &mut m, 7.0);
    let lost = events
        .iter()
        .find(|(_, e)| matches!(e, MonitorEvent::MarkersLost { .. }))
        .expect("lost");
    // Lost once the second marker has been out of view for 0.5 s.
    assert!(lost.0 > 3.65 && lost.0 < 3.8, "{}", lost.0);
    let MonitorEvent::MarkersLost { ids, .. } = &lost.1 else {
        unreachable!()
    };
    assert_eq!(ids, &vec![12, 13, 14]);
    assert!(
        events
            .iter()
            .any(|(t, e)| matches!(e, MonitorEvent::MarkersRecovered { .. }) && *t >= 4.0 && *t < 4.1)
    );
    let (t, r) = reregistration(&events).expect("re-registered after the loss");
    assert!(t > 4.8);
    assert_eq!(r.registration.decision, Decision::Resume);
    // Nothing moved: the transform is the identity within the noise.
    let error = path_error(
        &r.registration.after_from_before,
        &Isometry3::identity(),
        &scene.path_camera(),
    );
    assert!(
        error < 2.5 * r.registration.expected_path_error_mm,
        "{error} vs {}",
        r.registration.expected_path_error_mm
    );
}

#[test]
fn two_hidden_markers_keep_the_watch_and_the_re_registration_waits_for_four() {
    let mut rng = ChaCha8Rng::seed_from_u64(29);
    let motion_object = motion(&mut rng, 60.0, 10.0);
    let mut scene = Scene::new(&mut rng, motion_object, 3.0, 2.0);
    // Two markers hidden from before the motion until 7 s (the probe over the line's end, say).
    scene.hidden = vec![(0, 2.0, 7.0), (4, 2.0, 7.0)];
    let mut m = monitor();
    m.set_path(scene.path_camera());
    let events = scene.run(&mut rng, &mut m, 10.0);
    assert!(
        !events
            .iter()
            .any(|(_, e)| matches!(e, MonitorEvent::MarkersLost { .. })),
        "{events:?}"
    );
    assert!(
        events
            .iter()
            .any(|(_, e)| matches!(e, MonitorEvent::MotionDetected { .. }))
    );
    let (t, r) = reregistration(&events).expect("re-registered once four were back");
    assert!(r.used_markers.len() >= 4, "{:?}", r.used_markers);
    assert_eq!(m.markers_in_view(10.0), 5);
    assert!(t > 7.0, "waited for a fourth marker, re-registered at {t}");
    assert_eq!(r.registration.decision, Decision::Resume);
    let error = path_error(
        &r.registration.after_from_before,
        &scene.true_after_from_before(),
        &scene.path_camera(),
    );
    assert!(error < 1.5, "path error {error} mm");
}

#[test]
fn one_hidden_marker_neither_stops_nor_spoils_the_re_registration() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let motion_object = motion(&mut rng, 80.0, 15.0);
    let mut scene = Scene::new(&mut rng, motion_object, 3.0, 2.0);
    // An end marker hidden (by the arm, say) from before the motion to the end.
    scene.hidden = vec![(0, 2.0, 1e9)];
    let mut m = monitor();
    m.set_path(scene.path_camera());
    let events = scene.run(&mut rng, &mut m, 8.0);
    assert!(
        !events
            .iter()
            .any(|(_, e)| matches!(e, MonitorEvent::MarkersLost { .. })),
        "{events:?}"
    );
    assert!(
        events
            .iter()
            .any(|(t, e)| matches!(e, MonitorEvent::MotionDetected { .. }) && *t > 3.0 && *t < 4.5),
        "{events:?}"
    );
    let (_, r) = reregistration(&events).expect("re-registered with four markers");
    assert_eq!(r.used_markers, vec![1, 2, 3, 4]);
    assert_eq!(r.registration.decision, Decision::Resume);
    let error = path_error(
        &r.registration.after_from_before,
        &scene.true_after_from_before(),
        &scene.path_camera(),
    );
    assert!(error < 1.5, "path error {error} mm");
    // The hidden marker's reference was carried along by the registration, closely enough that it
    // raises no false stop (5 mm) when it comes back into view.
    let predicted = m.reference().expect("reference")[0];
    let truth = scene.marker_camera(0, 8.0);
    assert!((predicted - truth).norm() < 5.0, "{}", (predicted - truth).norm());
}

#[test]
fn slipped_marker_is_excluded_by_the_monitor() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let motion_object = motion(&mut rng, 0.0, 20.0);
    let mut scene = Scene::new(&mut rng, motion_object, 3.0, 2.0);
    scene.slips = vec![(3, Vector3::new(9.0, -7.0, 0.0))];
    let mut m = monitor();
    let events = scene.run(&mut rng, &mut m, 8.0);
    let (_, r) = reregistration(&events).expect("re-registered");
    assert_eq!(r.registration.excluded_markers, vec![3]);
    assert_eq!(r.registration.decision, Decision::Resume);
    assert!(
        path_error(
            &r.registration.after_from_before,
            &scene.true_after_from_before(),
            &scene.path_camera()
        ) < 1.0
    );
}

#[test]
fn deformation_aborts_and_the_monitor_stays_aborted() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let motion_object = motion(&mut rng, 120.0, 0.0);
    let mut scene = Scene::new(&mut rng, motion_object, 3.0, 2.0);
    // Two markers slip in different directions: no single outlier explains it.
    scene.slips = vec![
        (2, Vector3::new(15.0, 0.0, 0.0)),
        (4, Vector3::new(0.0, 15.0, 0.0)),
    ];
    let mut m = monitor();
    let events = scene.run(&mut rng, &mut m, 8.0);
    let (_, r) = reregistration(&events).expect("re-registered");
    assert_eq!(
        r.registration.decision,
        Decision::Abort,
        "{:?}",
        r.registration.excluded_markers
    );
    assert_eq!(*m.state(), MonitorState::Aborted);
    assert!(matches!(
        m.observe(&scene.frame(&mut rng, 9.0), 9.0),
        MonitorEvent::Nothing
    ));
}

#[test]
fn an_object_that_never_settles_aborts() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    // Moved back and forth by 30 mm every 4 s from t = 2 s on.
    let mut scene = Scene::new(&mut rng, Isometry3::identity(), 2.0, 1.0);
    scene.oscillation = Some((30.0, 4.0));
    let mut m = monitor();
    let events = scene.run(&mut rng, &mut m, 45.0);
    let aborted = events
        .iter()
        .find(|(_, e)| matches!(e, MonitorEvent::Aborted(AbortReason::NotStill)));
    let detected = events
        .iter()
        .find_map(|(t, e)| matches!(e, MonitorEvent::MotionDetected { .. }).then_some(*t));
    let (Some((t, _)), Some(d)) = (aborted, detected) else {
        panic!("{events:?}")
    };
    assert!((t - d - 30.0).abs() < 0.1, "{t} {d}");
}

#[test]
fn detections_without_ids_are_labelled_through_motions_and_occlusions() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let motion_object = motion(&mut rng, 90.0, 20.0);
    let mut scene = Scene::new(&mut rng, motion_object, 3.0, 2.0);
    // One marker hidden through the motion and beyond; another hidden briefly afterwards.
    scene.hidden = vec![(1, 2.5, 8.0), (3, 8.5, 9.0)];
    let mut m = monitor();
    m.set_path(scene.path_camera());
    let mut wrong = 0;
    let mut reregistered = false;
    // The first frame fixes which label each true marker gets.
    let mut label_of = std::collections::HashMap::new();
    for i in 0..(11.0 / FRAME_S) as usize {
        let t = i as f64 * FRAME_S;
        let mut frame = scene.frame(&mut rng, t);
        // The detector's order says nothing about identity.
        frame.reverse();
        let positions: Vec<Point3<f64>> = frame.iter().map(|s| s.position_camera_mm).collect();
        let labelled = m.label(&positions, t, 15.0);
        for sample in &labelled {
            let truth = frame
                .iter()
                .find(|s| s.position_camera_mm == sample.position_camera_mm)
                .map(|s| s.id);
            let expected = *label_of.entry(truth).or_insert(sample.id);
            if expected != sample.id {
                wrong += 1;
            }
        }
        reregistered |= matches!(m.observe(&labelled, t), MonitorEvent::Reregistered(_));
        if t > 9.5 {
            assert_eq!(labelled.len(), 5, "every marker is labelled again at {t}");
        }
    }
    assert!(reregistered);
    assert_eq!(wrong, 0, "mislabelled detections");
}
