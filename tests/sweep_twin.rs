//! End-to-end sweeps on the digital twin: no motion, a translation, a rotation, a motion too large to
//! resume, markers hidden from the camera, markers a motion carries under the arm, a gap in the robot's
//! state, and a robot whose force reading has the other sign. Each runs the whole system (planning from the
//! rendered camera frame, force-controlled sweep, live compounding, motion monitor, re-registration,
//! step-wise compounding) and checks measured errors against the ground truth of the twin.
//!
//! The compounding backend is the CPU one here (the same kernels as the GPU's, tested for parity in
//! `engine/tests/compound_backends.rs`), so the five sweeps stay within a few minutes.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use marus::report::SweepReport;
use marus::runner::RunOptions;
use marus::session::twin::{TwinOptions, TwinSweep, run_twin_sweep};
use marus_drivers::sim::scenario::MotionSpec;
use marus_drivers::sim::{MarkerOcclusion, Scenario, StateGap};
use marus_engine::Volume;
use marus_engine::compound::{BackendChoice, CompoundConfig, CompounderOptions, GeometrySpec, compound};
use marus_engine::io::{ReadLimits, frames_from_sequence, read_sequence};
use support::{temp_dir, volume};

fn options() -> TwinOptions {
    TwinOptions::with_run(RunOptions {
        backend: BackendChoice::Cpu,
        ..RunOptions::default()
    })
}

/// The README's example scenario with its motion replaced.
fn scenario(motions: Vec<MotionSpec>) -> Scenario {
    Scenario {
        motions,
        ..Scenario::default()
    }
}

fn run(name: &str, scenario: Scenario, options: &TwinOptions) -> (TwinSweep, tempfile::TempDir) {
    let dir = temp_dir(&format!("marus-{name}-"));
    let sweep = run_twin_sweep(scenario, options, dir.path(), &mut |_, _| {}).expect("the sweep runs");
    eprintln!("{name}: {}", serde_json::to_string(&sweep.report).unwrap());
    (sweep, dir)
}

/// The checks every completed sweep must pass: a continuous vessel within 1.5 mm of the truth, and a
/// recording that `marus compound`'s code path reads and compounds into the same vessel.
fn assert_completed_sweep(report: &SweepReport, sweep: &TwinSweep, segments: u32) {
    assert_eq!(report.outcome, "done", "{:?}", report.abort_reason);
    assert_eq!(report.segments, segments);
    let v = &report.vessel_centerline_error_mm;
    let compensated = v.compensated.expect("compensated vessel measured");
    assert!(
        compensated < 1.5,
        "vessel centre line error {compensated:.2} mm (bound 1.5 mm)"
    );
    let within = v.compensated_fraction_within_1_5_mm.unwrap();
    assert!(within >= 0.95, "only {within:.2} of the sections within 1.5 mm");
    assert!(
        v.compensated_sections >= 200,
        "{} sections imaged",
        v.compensated_sections
    );
    // Continuous: no jump of the lumen between consecutive 1 mm sections larger than 3 mm.
    let jump = v.compensated_max_jump_mm.unwrap();
    assert!(jump < 3.0, "the vessel breaks: {jump:.1} mm jump");
    // The paper's Fig. 5 figures to beat: 2.5 +- 1.8 mm computed, 2.0 +- 1.9 mm executed.
    let t = &report.trajectory_error_mm;
    assert!(
        t.computed.mean < 1.5 && t.executed.mean < 1.5,
        "trajectory errors {t:?}"
    );

    // Nothing recorded is lost: every frame is in the recording, and its corrected poses compound.
    let recording = sweep.files.recording.as_ref().expect("recording written");
    let sequence = read_sequence(recording, &ReadLimits::default()).unwrap();
    assert_eq!(sequence.frames.len(), report.frames);
    let frames = frames_from_sequence(&sequence, None, "ImageToReference").unwrap();
    let usable = frames.iter().filter(|f| f.valid).count();
    assert_eq!(
        usable, report.frames_compounded,
        "the compounded frames are the OK ones"
    );
    let offline = compound(
        &frames,
        &GeometrySpec::Auto {
            spacing_mm: [0.5; 3],
            recompute_spacing_z: false,
        },
        &CompoundConfig::default(),
        &CompounderOptions {
            backend: BackendChoice::Cpu,
            ..CompounderOptions::default()
        },
        |_, _| {},
    )
    .unwrap();
    let vessels = sweep.truth.vessels_object();
    let measured = marus::report::metrics::measure_vessel(
        &marus::report::metrics::Imaged {
            volume: &offline.volume,
            coverage: offline.accumulation.as_deref(),
        },
        &vessels[0].centerline_mm,
        vessels[0].radius_mm,
        &marus::report::metrics::VesselSearch::default(),
        None,
    );
    assert!(
        (measured.mean_error_mm - compensated).abs() < 0.3,
        "offline compounding of the recording: {:.2} mm vs live {compensated:.2} mm",
        measured.mean_error_mm
    );
    let live: Volume = volume(sweep.files.volume.as_ref().unwrap());
    assert!(live.voxels.iter().any(|v| *v > 0));
}

/// Without compensation the vessel is visibly broken: most imaged sections are off or missing.
fn assert_uncompensated_broken(report: &SweepReport) {
    let v = &report.vessel_centerline_error_mm;
    let mean = v.uncompensated.unwrap();
    let within = v.uncompensated_fraction_within_1_5_mm.unwrap();
    assert!(
        mean > 3.0 && within < 0.8,
        "uncompensated vessel not broken: mean {mean:.2} mm, {within:.2} within"
    );
    assert!(v.uncompensated_max_jump_mm.unwrap() > 5.0);
}

#[test]
fn sweep_without_motion() {
    let (sweep, _dir) = run("still", scenario(Vec::new()), &options());
    let report = &sweep.report;
    assert_completed_sweep(report, &sweep, 1);
    assert!(report.motions.is_empty());
    // The contact force's sign was checked during the descent, not assumed.
    let confirmed = report
        .timeline
        .iter()
        .find(|(_, text)| text.starts_with("contact force sign confirmed"))
        .expect("the descent confirmed the force sign");
    eprintln!("{}", confirmed.1);
    // Without motion both volumes are the same frames in the same place.
    let v = &report.vessel_centerline_error_mm;
    assert!((v.compensated.unwrap() - v.uncompensated.unwrap()).abs() < 0.3);
}

#[test]
fn sweep_with_a_translation() {
    let motion = MotionSpec {
        at_progress: 0.4,
        translate_mm: [0.0, 80.0, 0.0],
        duration_s: 2.0,
        ..MotionSpec::default()
    };
    let (sweep, dir) = run("translation", scenario(vec![motion]), &options());
    let report = &sweep.report;
    assert_completed_sweep(report, &sweep, 2);
    assert_eq!(report.motions.len(), 1);
    let m = &report.motions[0];
    assert_eq!(m.decision, Some("resume"));
    // Detected while moving (the motion lasts 2 s) and stopped quickly.
    assert!(
        m.detection_latency_ms < 1000.0,
        "detected {:.0} ms after the onset",
        m.detection_latency_ms
    );
    assert!(m.stop_latency_ms.unwrap() < 1500.0);
    assert!(m.e_mc_mm.unwrap() < 10.0);
    // The paper's 3.1 +- 1.0 mm to beat; target under 1.5 mm on the sweep path.
    assert!(m.path_error_mm.unwrap() < 1.5, "path error {:?}", m.path_error_mm);
    assert_uncompensated_broken(report);
    assert_vessel_model(&sweep, dir.path());
}

/// The vessel segmented in every frame and compounded (the paper's Fig. 7): the compensated label
/// volume on the grey volume's grid, Dice >= 0.85 against the true lumen, its centre line within 0.5 mm
/// of the truth and its radius within 0.3 mm, continuous (no step over 1.5 mm between neighbouring
/// 1 mm sections); the uncompensated one measurably broken (Dice under 0.75, under 70 % of the
/// compensated centre line's length); every surface file a closed manifold.
fn assert_vessel_model(sweep: &TwinSweep, dir: &std::path::Path) {
    let v = sweep
        .report
        .vessel_model
        .as_ref()
        .expect("the vessel was modelled");
    eprintln!("vessel: {}", serde_json::to_string(v).unwrap());
    assert!(
        v.segmentation.frames >= 500 && v.segmentation.ms_per_frame < 20.0,
        "{:?}",
        v.segmentation
    );
    let compensated = v.compensated.as_ref().expect("a compensated vessel");
    let truth = compensated.truth.expect("the twin's truth");
    assert!(truth.dice >= 0.85, "Dice {:.3}", truth.dice);
    assert!(
        truth.centerline_error_mm <= 0.5,
        "centre line {:.2} mm",
        truth.centerline_error_mm
    );
    assert!(
        truth.radius_error_mm.abs() <= 0.3,
        "radius {:+.2} mm",
        truth.radius_error_mm
    );
    assert!(
        compensated.max_jump_mm < 1.5 && compensated.gaps == 0,
        "{compensated:?}"
    );
    let uncompensated = v.uncompensated.as_ref().expect("an uncompensated vessel");
    let broken = uncompensated.truth.expect("the twin's truth");
    assert!(
        broken.dice < 0.75 && uncompensated.length_mm < 0.7 * compensated.length_mm,
        "uncompensated not broken: Dice {:.3}, {:.0} of {:.0} mm",
        broken.dice,
        uncompensated.length_mm,
        compensated.length_mm
    );
    let grey: Volume = volume(&dir.join("volume.mha"));
    let labels: Volume = volume(&dir.join("vessel.mha"));
    assert_eq!(
        labels.geometry, grey.geometry,
        "vessel.mha and volume.mha share their grid"
    );
    let label_map: Volume = volume(&dir.join("vessel_label.mha"));
    assert!(label_map.voxels.iter().all(|&v| v <= 1));
    for name in ["vessel.mha", "vessel_uncompensated.mha"] {
        let mesh = marus_engine::surface::isosurface(&volume(&dir.join(name)), 127.5);
        mesh.check_closed_manifold()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(mesh.enclosed_volume_mm3() > 0.0);
    }
    for name in [
        "vessel.vtk",
        "vessel.stl",
        "vessel.json",
        "vessel_uncompensated.json",
    ] {
        assert!(dir.join(name).is_file(), "{name} missing");
    }
    let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
    for plot in ["Vessel centre lines seen from above", "Radius along the vessel"] {
        assert!(html.contains(plot), "report.html lacks the plot {plot:?}");
    }
    assert_surface_pictures(&html, compensated);
}

/// The report's pictures of the vessel surfaces: two views, compensated and uncompensated; seen across,
/// the compensated surface covers about its length times its diameter.
fn assert_surface_pictures(html: &str, compensated: &marus::report::VesselModelFigures) {
    use base64::Engine as _;
    let table = html
        .split("<h3>Vessel surfaces</h3>")
        .nth(1)
        .and_then(|rest| rest.split("</table>").next())
        .expect("report.html shows the vessel surfaces");
    let rows: Vec<&str> = table.split("<tr><th>").skip(2).collect();
    assert_eq!(rows.len(), 2, "two viewpoints");
    for row in &rows {
        let pictures: Vec<image::RgbImage> = row
            .split("data:image/png;base64,")
            .skip(1)
            .map(|rest| {
                let encoded = rest.split('"').next().unwrap();
                let bytes = base64::engine::general_purpose::STANDARD.decode(encoded).unwrap();
                image::load_from_memory(&bytes).unwrap().to_rgb8()
            })
            .collect();
        assert_eq!(pictures.len(), 2, "compensated and uncompensated");
        let px_per_mm: f64 = row
            .split("<small>")
            .nth(1)
            .and_then(|s| s.split(" px/mm").next())
            .and_then(|s| s.parse().ok())
            .expect("the view's scale");
        let covered = |p: &image::RgbImage| {
            p.pixels()
                .filter(|c| c.0 != [255, 255, 255] && c.0 != [0, 0, 0])
                .count() as f64
                / (px_per_mm * px_per_mm)
        };
        assert!(covered(&pictures[1]) > 0.0, "the uncompensated surface is drawn");
        if row.starts_with("across") {
            let expected = compensated.length_mm * 2.0 * compensated.mean_radius_mm;
            let area = covered(&pictures[0]);
            eprintln!("across: {area:.0} mm2 drawn, vessel {expected:.0} mm2");
            assert!(
                (area - expected).abs() < 0.1 * expected,
                "the compensated surface covers {area:.0} mm2 seen across, the vessel {expected:.0} mm2"
            );
        }
    }
}

#[test]
fn sweep_with_a_rotation() {
    let motion = MotionSpec {
        at_progress: 0.5,
        rotate_axis: [0.0, 0.0, 1.0],
        rotate_deg: 25.0,
        about_mm: [-40.0, 0.0, 0.0],
        duration_s: 2.5,
        ..MotionSpec::default()
    };
    let (sweep, dir) = run("rotation", scenario(vec![motion]), &options());
    let report = &sweep.report;
    assert_completed_sweep(report, &sweep, 2);
    let m = &report.motions[0];
    assert_eq!(m.decision, Some("resume"));
    assert!(m.path_error_mm.unwrap() < 1.5, "path error {:?}", m.path_error_mm);
    assert_uncompensated_broken(report);
    assert_vessel_model(&sweep, dir.path());
}

#[test]
fn motion_too_large_to_resume_aborts_and_keeps_everything() {
    // The camera sits above the near half of the block's range; a 330 mm push along the block (still
    // within the robot's reach) carries four of the five markers out of its view for good.
    let motion = MotionSpec {
        at_progress: 0.4,
        translate_mm: [330.0, 0.0, 0.0],
        duration_s: 3.0,
        ..MotionSpec::default()
    };
    let mut scenario = scenario(vec![motion]);
    scenario.camera.position_mm = [450.0, 0.0, 800.0];
    let (sweep, dir) = run("too-large", scenario, &options());
    let report = &sweep.report;
    assert_eq!(report.outcome, "aborted");
    let reason = report.abort_reason.as_deref().unwrap();
    assert!(reason.contains("markers"), "{reason}");
    // The part swept before the motion is compounded and written, the recording holds every frame.
    assert!(
        report.frames_compounded > 300,
        "{} frames compounded",
        report.frames_compounded
    );
    let volume = volume(&dir.path().join("volume.mha"));
    assert!(volume.voxels.iter().filter(|v| **v > 0).count() > 10_000);
    let sequence = read_sequence(&dir.path().join("recording.igs.mha"), &ReadLimits::default()).unwrap();
    assert_eq!(sequence.frames.len(), report.frames);
    assert!(dir.path().join("report.json").exists() && dir.path().join("report.html").exists());
    assert!(
        !dir.path().join("recording.partial").exists(),
        "the journal was turned into the recording"
    );
    // The robot stopped within the motion and never moved towards the vanished object.
    let m = &report.motions[0];
    assert!(m.stop_latency_ms.unwrap() < 1500.0);
}

#[test]
fn hidden_markers_stop_the_robot_until_they_are_seen_again() {
    // Three of the five markers covered for 2.5 s in the middle of the sweep (a hand over them): two
    // left in view cannot watch the object.
    let mut options = options();
    options.sim.markers.occlusions = vec![MarkerOcclusion {
        markers: vec![2, 3, 4],
        from_s: 20.0,
        to_s: 22.5,
    }];
    let (sweep, _dir) = run("occluded", scenario(Vec::new()), &options);
    let report = &sweep.report;
    assert_completed_sweep(report, &sweep, 2);
    let m = &report.motions[0];
    assert_eq!(m.cause, "markers_lost");
    assert!(
        m.detected_s >= 20.0 && m.detected_s < 21.0,
        "lost at {:.2} s",
        m.detected_s
    );
    let halted = m.halted_s.unwrap();
    let reregistered = report
        .timeline
        .iter()
        .find(|(t, note)| *t > halted && note.contains("re-registered"))
        .map(|(t, _)| *t)
        .expect("re-registered after the markers came back");
    assert!(reregistered > 22.5);
    // No motion while blind: the probe stood still from the halt until the markers were back.
    let still = sweep.truth.base_from_probe_at(halted).translation.vector;
    let mut t = halted;
    while t < 22.5 {
        let drift = (sweep.truth.base_from_probe_at(t).translation.vector - still).norm();
        assert!(
            drift < 0.5,
            "the probe moved {drift:.2} mm at {t:.2} s while blind"
        );
        t += 0.05;
    }
    // Nothing moved, so the re-registration is the identity within the noise.
    assert!(m.path_error_mm.unwrap() < 1.0, "{:?}", m.path_error_mm);
}

/// A robot whose wrench reads the reaction (pressing gives -z along the probe axis) while its own force
/// control holds the contact: the controller finds the sign during the descent and stops there with a
/// message that says what to set, instead of descending for ever or sweeping with every frame refused.
#[test]
fn a_reversed_force_reading_stops_the_sweep_during_the_descent() {
    let mut options = options();
    options.sim.robot.wrench_sign = -1.0;
    let (sweep, dir) = run("reversed-force", scenario(Vec::new()), &options);
    let report = &sweep.report;
    assert_eq!(report.outcome, "aborted");
    let reason = report.abort_reason.as_deref().unwrap();
    assert!(
        reason.starts_with(
            "contact force reads negative along the probe axis: set `force_sign = -1` or check the tool frame"
        ),
        "{reason}"
    );
    // Stopped at the first contact: nothing was compounded, and it took no longer than the approach
    // and a descent (the still sweep takes tens of seconds).
    assert_eq!(report.frames_compounded, 0);
    assert!(
        report.duration_s < 20.0,
        "stopped after {:.1} s",
        report.duration_s
    );
    // The reading that stopped it is the pressing force with its sign reversed: at least half of the
    // 5 N asked for.
    let reading: f64 = reason
        .split('(')
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .expect("the message gives the reading");
    assert!(reading <= -2.5, "{reading} N");
    assert!(dir.path().join("report.json").exists());
}

/// The arm's state stops arriving for 0.4 s in the middle of the sweep (a stalled state topic; the arm
/// then reports its state late and refuses to move, as the iiwa driver does): the controller halts
/// while the state is stale and resumes when it is fresh, instead of aborting, and the report says so.
#[test]
fn a_gap_in_the_robot_state_halts_the_sweep_until_the_state_is_back() {
    let mut options = options();
    options.sim.robot.state_gaps = vec![StateGap {
        from_s: 20.0,
        to_s: 20.4,
    }];
    let (sweep, _dir) = run("state-gap", scenario(Vec::new()), &options);
    let report = &sweep.report;
    assert_completed_sweep(report, &sweep, 1);
    let late: Vec<_> = report
        .faults
        .iter()
        .filter(|f| f.role == "robot" && f.kind == "late")
        .collect();
    assert!(
        !late.is_empty(),
        "the late state is reported: {:?}",
        report.faults
    );
    assert!(late.iter().all(|f| f.response == "halt_while_stale"));
    // The state is late 0.1 s into the gap (the envelope's largest state age) and fresh again at its end.
    let first = late[0].time_s;
    assert!(
        (20.09..20.2).contains(&first),
        "first late report at {first:.3} s"
    );
    assert!(late.iter().all(|f| f.last_s < 20.45), "{late:?}");
    let halted = report
        .timeline
        .iter()
        .find(|(t, note)| (20.0..20.4).contains(t) && note.contains("Halted(StaleRobot)"))
        .map(|(t, _)| *t)
        .expect("the sweep halted during the gap");
    assert!(
        halted - 20.0 < 0.2,
        "halted {:.0} ms into the gap",
        (halted - 20.0) * 1e3
    );
    // Nothing commanded the arm while its state was stale: it stood where it was.
    let still = sweep.truth.base_from_probe_at(halted).translation.vector;
    let mut t = halted;
    while t < 20.4 {
        let drift = (sweep.truth.base_from_probe_at(t).translation.vector - still).norm();
        assert!(
            drift < 0.5,
            "the probe moved {drift:.2} mm at {t:.2} s on a stale state"
        );
        t += 0.02;
    }
    assert!(report.abort_reason.is_none());
}

/// A 120 mm shift across the block halfway carries two markers under the forearm, which leaves the
/// probe towards +y: after the halt only three markers are in view, too few to re-register. Lifting the
/// probe along its axis does not uncover them; the controller then sends the probe to where it stood at
/// the start (where the camera saw every marker), the markers hidden during the motion are recognised
/// where the three in view say they must be, the object is re-registered, and the sweep resumes and is
/// done with a continuous vessel.
#[test]
fn markers_carried_under_the_arm_by_a_motion_are_uncovered_and_the_sweep_is_done() {
    let motion = MotionSpec {
        at_progress: 0.5,
        translate_mm: [0.0, 120.0, 0.0],
        duration_s: 2.0,
        ..MotionSpec::default()
    };
    let mut scenario = scenario(vec![motion]);
    scenario.markers.points_xy_mm = vec![
        [-155.0, -5.0],
        [155.0, 4.0],
        [-60.0, 40.0],
        [0.0, -48.0],
        [-25.0, -38.0],
    ];
    let (sweep, _dir) = run("under-the-arm", scenario, &options());
    let report = &sweep.report;
    let note_at = |text: &str| {
        report
            .timeline
            .iter()
            .find(|(_, note)| note.starts_with(text))
            .map(|(t, _)| *t)
    };
    let lifted = note_at("lifting the probe: only 3 markers in view").expect("the probe was lifted first");
    let parked = note_at("moving the probe to its start pose: still only 3 markers in view")
        .expect("then sent back to its start pose");
    let reregistered =
        note_at("monitor: re-registered on markers [0, 1, 2, 3, 4]").expect("re-registered on all five");
    assert!(
        lifted < parked && parked < reregistered,
        "{lifted:.2} {parked:.2} {reregistered:.2}"
    );
    assert_completed_sweep(report, &sweep, 2);
    let m = &report.motions[0];
    assert_eq!(m.decision, Some("resume"));
    assert!(m.path_error_mm.unwrap() < 1.5, "path error {:?}", m.path_error_mm);
}
