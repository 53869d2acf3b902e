//! Renders one random sweep scene (the synthetic Azure Kinect) to `RGB.png`, `DEPTH.png`, `IR.png` and
//! `CAMERA.json` in a folder, ready for `marus plan`:
//!
//! ```text
//! cargo run -p marus-pipeline --release --example render_scene -- OUT_DIR [SEED] [--occluded]
//! ```

use std::path::PathBuf;

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::synthetic::random::{SceneRanges, random_sweep_scene};
use marus_pipeline::synthetic::{Renderer, SensorModel, depth_preview};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(
        args.first()
            .ok_or("usage: render_scene OUT_DIR [SEED] [--occluded]")?,
    );
    let seed: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let occluded = args.iter().any(|a| a == "--occluded");
    std::fs::create_dir_all(&out)?;
    let camera = CameraIntrinsics::azure_kinect_720p();
    let ranges = SceneRanges {
        occluder_probability: if occluded { 1.0 } else { 0.0 },
        ..SceneRanges::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sweep = random_sweep_scene(&mut rng, &ranges, &camera);
    let renderer = Renderer::new(camera.clone());
    let started = std::time::Instant::now();
    let rendered = renderer.render(&sweep.scene, &SensorModel::azure_kinect(), seed);
    eprintln!(
        "rendered in {:.0} ms; visible fraction {:.3}",
        started.elapsed().as_secs_f64() * 1e3,
        rendered.truth.visible_fraction
    );
    rendered
        .frame
        .save(&out.join("RGB.png"), &out.join("DEPTH.png"), &out.join("IR.png"))?;
    depth_preview(&rendered.frame.depth, 400.0, 1000.0).save(out.join("depth_preview.png"))?;
    std::fs::write(out.join("CAMERA.json"), serde_json::to_string_pretty(&camera)?)?;
    Ok(())
}
