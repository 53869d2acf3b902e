//! Two runs of the same scenario and the same commands give identical data, bit for bit.
#![allow(clippy::unwrap_used, missing_docs)]

mod sim_support;

use marus_drivers::sim::Scenario;
use marus_drivers::sim::scenario::MotionSpec;
use marus_drivers::{MarkerSource, RgbdCamera, RobotArm, UltrasoundSource};
use nalgebra::{Point3, Vector3};
use sim_support::{command, down_at, twin_with_home};

/// Everything one scripted run produced.
#[derive(PartialEq)]
struct Run {
    ultrasound: Vec<(f64, Vec<u8>)>,
    markers: Vec<(f64, Vec<[f64; 3]>)>,
    states: Vec<(f64, [f64; 7], [f64; 3])>,
    camera: (f64, Vec<u8>, Vec<u16>, Vec<u16>),
}

fn scripted_run(scenario: Scenario) -> Run {
    let base_from_object = scenario.base_from_object_initial();
    let start = base_from_object * Point3::new(-60.0, 0.0, 0.0);
    let end = base_from_object * Point3::new(40.0, 0.0, 0.0);
    let mut devices = twin_with_home(scenario, down_at(start + Vector3::new(0.0, 0.0, 8.0)));
    let mut run = Run {
        ultrasound: Vec::new(),
        markers: Vec::new(),
        states: Vec::new(),
        camera: (0.0, Vec::new(), Vec::new(), Vec::new()),
    };
    devices
        .robot
        .command(&command(down_at(start), Some(5.0), 30.0))
        .unwrap();
    for k in 1..=300 {
        let t = f64::from(k) * 0.01;
        if k == 100 {
            devices
                .robot
                .command(&command(down_at(end), Some(5.0), 20.0))
                .unwrap();
            devices.handle.report_sweep_progress(0.5);
        }
        devices.clock.advance_to(t);
        let s = devices.robot.latest_state().unwrap().unwrap();
        let p = s.value.base_from_probe;
        let q = p.rotation.coords;
        run.states.push((
            s.time_s,
            [
                p.translation.x,
                p.translation.y,
                p.translation.z,
                q.x,
                q.y,
                q.z,
                q.w,
            ],
            s.value.wrench.force_n.into(),
        ));
        if k % 25 == 0 {
            for f in devices.ultrasound.poll().unwrap() {
                run.ultrasound.push((f.time_s, f.value.image.pixels().to_vec()));
            }
            for set in devices.markers.poll().unwrap() {
                run.markers.push((
                    set.time_s,
                    set.value
                        .iter()
                        .map(|o| o.position_camera_mm.coords.into())
                        .collect(),
                ));
            }
        }
    }
    let frame = devices.camera.poll().unwrap().unwrap();
    run.camera = (
        frame.time_s,
        frame.value.rgb.into_raw(),
        frame.value.depth.into_raw(),
        frame.value.ir.into_raw(),
    );
    run
}

#[test]
fn two_runs_of_one_scenario_are_identical() {
    let scenario = Scenario {
        motions: vec![MotionSpec {
            at_progress: 0.5,
            translate_mm: [0.0, 20.0, 0.0],
            rotate_deg: 5.0,
            duration_s: 1.0,
            ..MotionSpec::default()
        }],
        ..Scenario::default()
    };
    let a = scripted_run(scenario.clone());
    let b = scripted_run(scenario.clone());
    assert_eq!(a.ultrasound.len(), 151);
    assert_eq!(a.markers.len(), 91);
    assert!(
        a.ultrasound
            .iter()
            .any(|(_, pixels)| pixels.iter().any(|p| *p > 0)),
        "frames with signal"
    );
    assert!(a.ultrasound == b.ultrasound, "ultrasound frames differ");
    assert!(a.markers == b.markers, "marker sets differ");
    assert!(a.states == b.states, "robot states differ");
    assert!(a.camera == b.camera, "camera frames differ");
    // Another noise seed changes the sensor noise, not the world.
    let mut reseeded = scenario;
    reseeded.noise.seed = 8;
    let c = scripted_run(reseeded);
    assert!(c.markers != a.markers && c.camera.2 != a.camera.2);
    assert!(c.states == a.states && c.ultrasound == a.ultrasound);
}
