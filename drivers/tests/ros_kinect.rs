//! The Azure Kinect driver against a real ROS 1 master and a rospy camera (`tests/ros/kinect_standin.py`)
//! publishing frames rendered here with `marus_pipeline::synthetic`, on the Kinect driver's topics with
//! its encodings and stamping.

#![cfg(feature = "ros")]
#![allow(clippy::unwrap_used, clippy::too_many_lines)]

#[path = "ros/harness.rs"]
mod harness;

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use harness::{RosMaster, StandIn, wait_for};
use marus_drivers::ros::{RosKinect, RosKinectConfig};
use marus_drivers::{Clock, RgbdCamera, SystemClock};
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::images::{IrImage, RgbdFrame};
use marus_pipeline::markers::{MarkerParams, detect_markers};
use marus_pipeline::synthetic::random::{SceneRanges, random_sweep_scene};
use marus_pipeline::synthetic::{Renderer, Scene, SensorModel};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

/// The Kinect's 720p colour camera at half resolution (keeps the messages small).
fn colour_camera() -> CameraIntrinsics {
    let full = CameraIntrinsics::azure_kinect_720p();
    CameraIntrinsics {
        width: 640,
        height: 360,
        fx: full.fx / 2.0,
        fy: full.fy / 2.0,
        cx: f64::midpoint(full.cx, 0.5) - 0.5,
        cy: f64::midpoint(full.cy, 0.5) - 0.5,
        ..full
    }
}

/// A depth/IR camera like the Kinect's NFOV mode at half resolution, wider than the colour view.
fn ir_camera() -> CameraIntrinsics {
    CameraIntrinsics {
        width: 320,
        height: 288,
        fx: 252.0,
        fy: 252.1,
        cx: 160.3,
        cy: 143.2,
        distortion: vec![0.55, -0.1, 0.0002, -0.0001, 0.0, 0.9, 0.05, 0.0],
        ..CameraIntrinsics::azure_kinect_720p()
    }
}

/// The pose of the colour camera in the depth camera: 32 mm aside, the depth camera tilted by 6 degrees.
fn depth_from_rgb() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(-32.0, -1.8, 3.9),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -6f64.to_radians()),
    )
}

fn scene(seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    random_sweep_scene(&mut rng, &SceneRanges::default(), &colour_camera()).scene
}

fn info_json(camera: &CameraIntrinsics) -> serde_json::Value {
    json!({
        "width": camera.width,
        "height": camera.height,
        "distortion_model": "rational_polynomial",
        "D": camera.distortion,
        "K": [camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0],
    })
}

/// Writes frame `index` as the raw payloads the stand-in publishes: BGRA8, u16 LE depth, u16 LE IR.
fn write_frame(dir: &Path, index: usize, frame: &RgbdFrame, ir: &IrImage) -> serde_json::Value {
    let bgra: Vec<u8> = frame.rgb.pixels().flat_map(|p| [p[2], p[1], p[0], 255]).collect();
    let le = |v: &[u16]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let names = [
        format!("f{index}_rgb.bgra"),
        format!("f{index}_depth.u16"),
        format!("f{index}_ir.u16"),
    ];
    std::fs::write(dir.join(&names[0]), bgra).unwrap();
    std::fs::write(dir.join(&names[1]), le(frame.depth.as_raw())).unwrap();
    std::fs::write(dir.join(&names[2]), le(ir.as_raw())).unwrap();
    json!({ "rgb": names[0], "depth": names[1], "ir": names[2] })
}

fn config(master: &RosMaster) -> RosKinectConfig {
    RosKinectConfig {
        master_uri: master.uri.clone(),
        connect_timeout_s: 20.0,
        ..RosKinectConfig::default()
    }
}

fn poll_frame(camera: &mut RosKinect, timeout: Duration) -> marus_drivers::Stamped<RgbdFrame> {
    wait_for("a paired frame", timeout, || camera.poll().unwrap())
}

#[test]
fn frames_arrive_pixel_exact_with_intrinsics_and_pairing_by_stamp() {
    let master = RosMaster::start();
    let dir = master.scratch().join("frames");
    std::fs::create_dir_all(&dir).unwrap();
    let camera = colour_camera();
    let renderer = Renderer::new(camera.clone());
    let frames: Vec<RgbdFrame> = (0..3)
        .map(|i| {
            renderer
                .render(&scene(11 + i), &SensorModel::azure_kinect(), 100 + i)
                .frame
        })
        .collect();
    let manifest = json!({
        "rgb": { "width": camera.width, "height": camera.height },
        "ir_size": [camera.width, camera.height],
        "rgb_info": info_json(&camera),
        // An IR stream already registered to colour: its camera info is the colour one.
        "ir_info": info_json(&camera),
        "frames": frames.iter().enumerate().map(|(i, f)| write_frame(&dir, i, f, &f.ir)).collect::<Vec<_>>(),
    });
    std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();
    let mut standin = StandIn::spawn(
        &master,
        "kinect_standin.py",
        &["--frames-dir".into(), dir.display().to_string()],
    );
    let clock = Arc::new(SystemClock::new());
    let mut kinect = RosKinect::connect(config(&master), clock.clone()).expect("the driver connects");

    // Intrinsics: K and D (OpenCV order) exactly as published.
    let intrinsics = kinect.intrinsics().unwrap();
    assert_eq!(intrinsics, camera);

    // Depth 3 ms after colour (inside the 10 ms tolerance): one frame, every pixel as rendered.
    standin.send("publish 0 3");
    standin.expect_line("PUBLISHED 0", Duration::from_secs(10));
    let got = poll_frame(&mut kinect, Duration::from_secs(10));
    assert_eq!(got.value.rgb, frames[0].rgb, "colour (bgra8 -> RGB) pixel-exact");
    assert_eq!(got.value.depth, frames[0].depth, "depth mm pixel-exact");
    assert_eq!(got.value.ir, frames[0].ir, "IR pixel-exact");
    let age_s = clock.now_s() - got.time_s;
    assert!((0.0..1.0).contains(&age_s), "frame time {age_s:.3} s before now");

    // Depth 25 ms after colour: not the same capture, never paired.
    standin.send("publish 1 25");
    standin.expect_line("PUBLISHED 1", Duration::from_secs(10));
    let until = Instant::now() + Duration::from_millis(700);
    while Instant::now() < until {
        assert!(kinect.poll().unwrap().is_none(), "images 25 ms apart were paired");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Depth 4 ms before colour: paired, and it is frame 2, not a mix with frame 1.
    standin.send("publish 2 -4");
    standin.expect_line("PUBLISHED 2", Duration::from_secs(10));
    let got = poll_frame(&mut kinect, Duration::from_secs(10));
    assert_eq!(got.value.rgb, frames[2].rgb);
    assert_eq!(got.value.depth, frames[2].depth);
    assert_eq!(got.value.ir, frames[2].ir);
    assert_eq!(kinect.dropped_frames().0, 1, "frame 1's colour was superseded");
    assert_eq!(kinect.rejected_images(), 0);

    // The camera driver crashes (SIGKILL) and is started again as a new node: the driver finds it through
    // the master by itself (roslibrust re-subscribes on the publisher update) and frames arrive again.
    // The new publisher drops what it sends before the driver is connected, so frame 0 is sent until it
    // arrives.
    standin.crash();
    let mut standin = StandIn::spawn(
        &master,
        "kinect_standin.py",
        &["--frames-dir".into(), dir.display().to_string()],
    );
    let restarted_at = Instant::now();
    let got = wait_for(
        "a frame from the restarted camera driver",
        Duration::from_secs(10),
        || {
            standin.send("publish 0 3");
            let until = Instant::now() + Duration::from_millis(300);
            while Instant::now() < until {
                if let Some(frame) = kinect.poll().unwrap() {
                    return Some(frame);
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            None
        },
    );
    eprintln!(
        "measured: frames again {:.2} s after the restarted camera driver started",
        restarted_at.elapsed().as_secs_f64()
    );
    assert_eq!(got.value.rgb, frames[0].rgb);
    assert_eq!(got.value.depth, frames[0].depth);
}

#[test]
fn ir_of_the_depth_camera_is_reprojected_into_colour() {
    let master = RosMaster::start();
    let dir = master.scratch().join("frames");
    std::fs::create_dir_all(&dir).unwrap();
    let (rgb_camera, ir_cam) = (colour_camera(), ir_camera());
    let sensor = SensorModel {
        ir_noise_relative: 0.0,
        ..SensorModel::azure_kinect()
    };
    let colour_scene = scene(29);
    // What the colour camera sees (depth registered to colour, and the IR truth in colour geometry)...
    let truth = Renderer::new(rgb_camera.clone())
        .render(&colour_scene, &sensor, 7)
        .frame;
    // ...and what the IR camera sees of the same scene, from where it sits.
    let ir_scene = Scene {
        camera_from_object: depth_from_rgb() * colour_scene.camera_from_object,
        ..colour_scene.clone()
    };
    let ir_raw = Renderer::new(ir_cam.clone())
        .render(&ir_scene, &sensor, 7)
        .frame
        .ir;
    let t = depth_from_rgb();
    let q = t.rotation.quaternion();
    let manifest = json!({
        "rgb": { "width": rgb_camera.width, "height": rgb_camera.height },
        "ir_size": [ir_cam.width, ir_cam.height],
        "rgb_info": info_json(&rgb_camera),
        "ir_info": info_json(&ir_cam),
        "depth_from_rgb": {
            "translation_m": (t.translation.vector / 1000.0).as_slice(),
            "rotation_xyzw": [q.i, q.j, q.k, q.w],
        },
        "frames": [write_frame(&dir, 0, &truth, &ir_raw)],
    });
    std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();
    let mut standin = StandIn::spawn(
        &master,
        "kinect_standin.py",
        &["--frames-dir".into(), dir.display().to_string()],
    );
    let mut kinect = RosKinect::connect(config(&master), Arc::new(SystemClock::new()))
        .expect("connects with TF and IR info");
    standin.send("publish 0 0");
    standin.expect_line("PUBLISHED 0", Duration::from_secs(10));
    let got = poll_frame(&mut kinect, Duration::from_secs(10)).value;
    assert_eq!(
        (got.ir.width(), got.ir.height()),
        (rgb_camera.width, rgb_camera.height)
    );
    assert_eq!(got.depth, truth.depth);

    // Skin IR: each colour pixel must carry the IR of the surface point it sees. The reference samples
    // the IR camera's image where that point (from noise-free depth) projects, computed here without
    // the driver's code; the driver uses the noisy, holed depth_to_rgb, as on the device.
    let ideal_depth = Renderer::new(rgb_camera.clone())
        .render(&colour_scene, &SensorModel::ideal(), 7)
        .frame
        .depth;
    let t_depth_from_rgb = depth_from_rgb();
    let mut errors = Vec::new();
    for row in 0..rgb_camera.height {
        for col in 0..rgb_camera.width {
            let (d, measured) = (
                ideal_depth.get_pixel(col, row)[0],
                truth.depth.get_pixel(col, row)[0],
            );
            if d == 0 || measured == 0 {
                continue;
            }
            let p = rgb_camera
                .deproject(
                    nalgebra::Point2::new(f64::from(col), f64::from(row)),
                    f64::from(d),
                )
                .unwrap();
            let Some(q) = ir_cam.project(&(t_depth_from_rgb * p)) else {
                continue;
            };
            let (x0, y0) = (q.x.floor(), q.y.floor());
            if x0 < 0.0
                || y0 < 0.0
                || x0 + 1.0 >= f64::from(ir_cam.width)
                || y0 + 1.0 >= f64::from(ir_cam.height)
            {
                continue;
            }
            let at = |x: f64, y: f64| f64::from(ir_raw.get_pixel(x as u32, y as u32)[0]);
            let (fx, fy) = (q.x - x0, q.y - y0);
            let expected = (at(x0, y0) * (1.0 - fx) + at(x0 + 1.0, y0) * fx) * (1.0 - fy)
                + (at(x0, y0 + 1.0) * (1.0 - fx) + at(x0 + 1.0, y0 + 1.0) * fx) * fy;
            if expected <= 0.0 || expected > 10_000.0 {
                continue;
            }
            let got_ir = f64::from(got.ir.get_pixel(col, row)[0]);
            errors.push((got_ir - expected).abs() / expected);
        }
    }
    assert!(errors.len() > 50_000, "{} comparable pixels", errors.len());
    errors.sort_by(f64::total_cmp);
    let (median, p95) = (errors[errors.len() / 2], errors[errors.len() * 95 / 100]);
    eprintln!(
        "measured: registered IR vs reference over {} px: median {median:.5}, p95 {p95:.5}",
        errors.len()
    );
    assert!(
        median < 0.01 && p95 < 0.05,
        "relative IR difference: median {median:.4}, 95th percentile {p95:.4}"
    );

    // Markers (no depth on them, so the re-projection borrows the skin's): found where the colour-
    // geometry IR puts them, in pixels and in 3D.
    let params = MarkerParams::default();
    let expected = detect_markers(&truth.ir, &truth.depth, &rgb_camera, &params).markers;
    let found = detect_markers(&got.ir, &got.depth, &rgb_camera, &params).markers;
    assert!(expected.len() >= 3, "{} markers in the truth", expected.len());
    assert_eq!(found.len(), expected.len(), "markers found after re-projection");
    for e in &expected {
        let nearest = found
            .iter()
            .min_by(|a, b| {
                (a.pixel_point() - e.pixel_point())
                    .norm()
                    .total_cmp(&(b.pixel_point() - e.pixel_point()).norm())
            })
            .unwrap();
        let pixel_error = (nearest.pixel_point() - e.pixel_point()).norm();
        let centre_error_mm = (nearest.centre() - e.centre()).norm();
        eprintln!("measured: marker off by {pixel_error:.3} px, {centre_error_mm:.3} mm");
        assert!(pixel_error < 0.7, "marker centroid off by {pixel_error:.3} px");
        assert!(
            centre_error_mm < 1.5,
            "marker centre off by {centre_error_mm:.3} mm"
        );
    }
}
