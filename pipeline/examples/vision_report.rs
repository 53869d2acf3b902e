//! Runs the vision stages on random synthetic scenes and prints the errors against the ground truth,
//! for both line-extraction methods and the three depth lifts:
//!
//! ```text
//! cargo run -p marus-pipeline --release --example vision_report -- [SCENES] [--occluded] [--noise MM]
//! ```

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::depth::LiftMethod;
use marus_pipeline::line::{ExtractionMethod, polyline};
use marus_pipeline::normals::NormalMethod;
use marus_pipeline::synthetic::random::{SceneRanges, random_sweep_scene};
use marus_pipeline::synthetic::{Renderer, SensorModel};
use marus_pipeline::vision::{VisionParams, extract_sweep_path};
use nalgebra::Point2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scenes: u64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(5);
    let occluded = args.iter().any(|a| a == "--occluded");
    let noise = args
        .iter()
        .position(|a| a == "--noise")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.5);
    let camera = CameraIntrinsics::azure_kinect_720p();
    let renderer = Renderer::new(camera.clone());
    let sensor = SensorModel {
        depth_noise_sd_mm: noise,
        ..SensorModel::azure_kinect()
    };
    let ranges = SceneRanges {
        occluder_probability: if occluded { 1.0 } else { 0.0 },
        ..SceneRanges::default()
    };
    for seed in 0..scenes {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let sweep = random_sweep_scene(&mut rng, &ranges, &camera);
        let rendered = renderer.render(&sweep.scene, &sensor, seed);
        let truth = &rendered.truth;
        let visible_px: Vec<Point2<f64>> = truth.line_pixels.clone();
        for (method, lift, normals) in [
            (
                ExtractionMethod::Paper,
                LiftMethod::RawPixel,
                NormalMethod::PaperLeastSquares,
            ),
            (
                ExtractionMethod::Tracking,
                LiftMethod::LocalPlane,
                NormalMethod::Robust,
            ),
        ] {
            let mut params = VisionParams::default();
            params.line.method = method;
            params.lift.method = lift;
            params.normals.method = normals;
            if method == ExtractionMethod::Paper {
                params.trajectory.smoothing_mm = 0.0;
            }
            let started = std::time::Instant::now();
            match extract_sweep_path(&rendered.frame, &camera, &params) {
                Ok(path) => {
                    let ms = started.elapsed().as_secs_f64() * 1e3;
                    let e2d = polyline::distance_stats(&path.line.polyline(), &visible_px);
                    let e3d = polyline::distance_stats(&path.trajectory_camera_mm, &truth.line_camera_mm);
                    if std::env::var_os("VISION_DEBUG").is_some() {
                        for (i, p) in path.trajectory_camera_mm.iter().enumerate() {
                            let d = polyline::distance_to(p, &truth.line_camera_mm);
                            if d > 2.0 {
                                println!("  point {i} {p:?} error {d:.2} mm pixel {:?}", camera.project(p));
                            }
                        }
                        println!(
                            "  pieces {:?}",
                            path.line
                                .pieces
                                .iter()
                                .map(|p| (p.len(), p[0], p[p.len() - 1]))
                                .collect::<Vec<_>>()
                        );
                        for m in &path.markers.markers {
                            let err = truth
                                .markers_camera_mm
                                .iter()
                                .map(|t| (t - m.centre()).norm())
                                .fold(f64::INFINITY, f64::min);
                            println!(
                                "  marker {:?} r {:.2}/{:.2} ratio {:.2} {:?} err {err:.2}",
                                m.pixel, m.radius_px, m.expected_radius_px, m.axis_ratio, m.centre_source
                            );
                        }
                        let mut runs = Vec::new();
                        let mut start = 0;
                        for i in 1..=truth.line_visible.len() {
                            if i == truth.line_visible.len()
                                || truth.line_visible[i] != truth.line_visible[start]
                            {
                                runs.push((
                                    truth.line_visible[start],
                                    truth.line_pixels[start],
                                    truth.line_pixels[i - 1],
                                ));
                                start = i;
                            }
                        }
                        println!("  truth runs {runs:?}");
                        if let Some(last) = path.line.pieces.last().and_then(|p| p.last()) {
                            let (c, r) = (last[0].round() as u32, last[1].round() as u32);
                            for row in r - 6..=r + 6 {
                                let line: Vec<String> = (c - 6..=c + 6)
                                    .map(|col| format!("{:4}", rendered.frame.depth.get_pixel(col, row).0[0]))
                                    .collect();
                                println!("  {}", line.join(" "));
                            }
                        }
                    }
                    let normal_err = marus_pipeline::line::polyline::ErrorStats::of(
                        path.trajectory_camera_mm
                            .iter()
                            .zip(&path.normals_camera)
                            .map(|(p, n)| {
                                let c = polyline::closest(p, &truth.line_camera_mm).expect("truth");
                                let t = truth.line_normals_camera[c.segment];
                                n.angle(&t).to_degrees()
                            }),
                    );
                    let markers = marus_pipeline::line::polyline::ErrorStats::of(
                        path.markers.markers.iter().map(|m| {
                            truth
                                .markers_camera_mm
                                .iter()
                                .map(|t| (t - m.centre()).norm())
                                .fold(f64::INFINITY, f64::min)
                        }),
                    );
                    println!(
                        "scene {seed} {method:?}: {ms:.0} ms {:?}, markers {} ({} rejected) err {markers}, ends {:?}, seeds {}/{}, vis {:.3} (truth {:.3}), 2D px {e2d}, 3D mm {e3d}, normals deg {normal_err}",
                        path.timings,
                        path.markers.markers.len(),
                        path.markers.rejected.len(),
                        path.end_markers,
                        path.line.accepted_seeds(),
                        path.line.seeds.len(),
                        path.line.visible_fraction,
                        truth.visible_fraction,
                    );
                }
                Err(e) => println!("scene {seed} {method:?}: error {e}"),
            }
        }
    }
}
