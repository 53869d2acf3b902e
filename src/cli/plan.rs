//! `marus plan`: one RGB-D + IR frame -> sweep plan (trajectory, markers, key points, probe poses).
//!
//! ```text
//!   CAMERA.json + RGB.png + DEPTH.png (16-bit mm) + IR.png, all registered to colour
//!     --marus_pipeline::vision::extract_sweep_path--> markers, end markers, 2D line, 3D trajectory, normals
//!     --marus_pipeline::planning::plan_sweep--> key points, camera_from_probe poses every --step mm
//!     --> PLAN.json (+ --overlay OUT.png)
//! ```
//!
//! PLAN.json (camera frame, mm): `trajectory_camera_mm` (ordered start -> end marker, the visible line
//! every 1 mm), `normals_camera` (outward unit normals at those points; the probe Z is their
//! opposite), `markers_camera_mm`, `marker_pixels`, `end_markers` (`{"start", "end"}` indices into the
//! markers), `key_points_camera_mm`, `key_point_indices` (into the trajectory), `poses`
//! (`{"position_mm": [x,y,z], "rotation": [9, row-major; columns = probe X, Y, Z in the camera
//! frame]}`), `pose_in_gap`, `visible_fraction`, `line_pixels` (the visible 2D pieces), `seeds`,
//! `step_mm`, and `diagnostics` (stage timings, rejected blobs, depth failures, stroke width).

use std::path::PathBuf;

use anyhow::Context;
use marus::inputs::{parse_camera_json, planning_params};
use marus_pipeline::images::RgbdFrame;
use marus_pipeline::line::Seed;
use marus_pipeline::markers::RejectedBlob;
use marus_pipeline::overlay::draw_overlay;
use marus_pipeline::planning::plan_sweep;
use marus_pipeline::vision::{DetectedPath, StageTimings, VisionError, VisionParams, extract_sweep_path};
use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

/// `marus plan --rgb RGB.png --depth DEPTH.png --ir IR.png --intrinsics CAMERA.json --output PLAN.json [--step MM]`
#[derive(clap::Args, Debug)]
pub struct PlanArgs {
    /// Colour image (8-bit RGB PNG).
    #[arg(long)]
    pub rgb: PathBuf,
    /// Depth registered to colour (16-bit PNG, millimetres, 0 = no reading).
    #[arg(long)]
    pub depth: PathBuf,
    /// Infrared image registered to colour (8- or 16-bit PNG).
    #[arg(long)]
    pub ir: PathBuf,
    /// Camera intrinsics JSON.
    #[arg(long)]
    pub intrinsics: PathBuf,
    /// Output plan JSON.
    #[arg(long)]
    pub output: PathBuf,
    /// Step between probe poses along the path, mm.
    #[arg(long)]
    pub step: Option<f64>,
    /// Draw the detected line, seed points, key points and markers on the colour image.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
}

/// One probe pose of PLAN.json.
#[derive(Debug, Serialize)]
struct PoseJson {
    position_mm: [f64; 3],
    /// Row-major 3x3; its columns are the probe's X, Y, Z axes in the camera frame.
    rotation: [f64; 9],
}

#[derive(Debug, Serialize)]
struct EndMarkers {
    start: usize,
    end: usize,
}

#[derive(Debug, Serialize)]
struct Diagnostics {
    timings_ms: StageTimings,
    planning_ms: f64,
    rejected_blobs: Vec<RejectedBlob>,
    background_ir: f64,
    ir_threshold: f64,
    depth_failures_on_line: usize,
    normals_filled: usize,
    normals_replaced: usize,
    stroke_width_px: f64,
    accepted_seeds: usize,
    end_gaps_px: [f64; 2],
    visible_pieces: usize,
    path_length_mm: f64,
}

#[derive(Debug, Serialize)]
struct PlanJson {
    trajectory_camera_mm: Vec<[f64; 3]>,
    normals_camera: Vec<[f64; 3]>,
    markers_camera_mm: Vec<[f64; 3]>,
    marker_pixels: Vec<[f64; 2]>,
    end_markers: EndMarkers,
    key_points_camera_mm: Vec<[f64; 3]>,
    key_point_indices: Vec<usize>,
    poses: Vec<PoseJson>,
    pose_in_gap: Vec<bool>,
    visible_fraction: f64,
    line_pixels: Vec<Vec<[f64; 2]>>,
    seeds: Vec<Seed>,
    step_mm: f64,
    diagnostics: Diagnostics,
}

fn pose_json(pose: &Isometry3<f64>) -> PoseJson {
    let m = pose.rotation.to_rotation_matrix().into_inner();
    let t = pose.translation.vector;
    PoseJson {
        position_mm: [t.x, t.y, t.z],
        rotation: [
            m[(0, 0)],
            m[(0, 1)],
            m[(0, 2)],
            m[(1, 0)],
            m[(1, 1)],
            m[(1, 2)],
            m[(2, 0)],
            m[(2, 1)],
            m[(2, 2)],
        ],
    }
}

fn explain(error: VisionError, args: &PlanArgs) -> anyhow::Error {
    match error {
        VisionError::TooFewMarkers { .. } => {
            anyhow::anyhow!("{}: {error}", args.ir.display())
        }
        VisionError::NoDepthOnLine => anyhow::anyhow!("{}: {error}", args.depth.display()),
        other => anyhow::anyhow!("{}: {other}", args.rgb.display()),
    }
}

pub fn run(args: &PlanArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.intrinsics)
        .with_context(|| format!("cannot read camera intrinsics {}", args.intrinsics.display()))?;
    let camera = parse_camera_json(&text, &args.intrinsics)?;
    let planning = planning_params(args.step)?;
    let frame = RgbdFrame::load(&args.rgb, &args.depth, &args.ir, (camera.width, camera.height))?;
    let params = VisionParams::default();
    let path: DetectedPath = extract_sweep_path(&frame, &camera, &params).map_err(|e| explain(e, args))?;
    let started = std::time::Instant::now();
    let normals: Vec<Vector3<f64>> = path.normals_camera.iter().map(|n| n.into_inner()).collect();
    let plan = plan_sweep(&path.trajectory_camera_mm, &normals, &planning).with_context(|| {
        format!(
            "no sweep can be planned along the line found in {}",
            args.rgb.display()
        )
    })?;
    let planning_ms = started.elapsed().as_secs_f64() * 1e3;

    let point = |p: &nalgebra::Point3<f64>| [p.x, p.y, p.z];
    let json = PlanJson {
        trajectory_camera_mm: path.trajectory_camera_mm.iter().map(point).collect(),
        normals_camera: path.normals_camera.iter().map(|n| [n.x, n.y, n.z]).collect(),
        markers_camera_mm: path.markers.markers.iter().map(|m| m.centre_camera_mm).collect(),
        marker_pixels: path.markers.markers.iter().map(|m| m.pixel).collect(),
        end_markers: EndMarkers {
            start: path.end_markers[0],
            end: path.end_markers[1],
        },
        key_points_camera_mm: plan.key_points_mm.iter().map(point).collect(),
        key_point_indices: plan.key_point_indices.clone(),
        poses: plan.poses.iter().map(pose_json).collect(),
        pose_in_gap: plan.pose_in_gap.clone(),
        visible_fraction: path.line.visible_fraction,
        line_pixels: path.line.pieces.clone(),
        seeds: path.line.seeds.clone(),
        step_mm: planning.step_mm,
        diagnostics: Diagnostics {
            timings_ms: path.timings,
            planning_ms,
            rejected_blobs: path.markers.rejected.clone(),
            background_ir: path.markers.background_ir,
            ir_threshold: path.markers.threshold_ir,
            depth_failures_on_line: path.lift_failures,
            normals_filled: path.normals_filled,
            normals_replaced: path.normals_replaced,
            stroke_width_px: path.line.stroke_width_px,
            accepted_seeds: path.line.accepted_seeds(),
            end_gaps_px: path.line.end_gaps_px,
            visible_pieces: path.line.pieces.len(),
            path_length_mm: plan.length_mm,
        },
    };
    let text = serde_json::to_string_pretty(&json).context("cannot serialise the plan")?;
    std::fs::write(&args.output, text).with_context(|| format!("cannot write {}", args.output.display()))?;
    if let Some(overlay) = &args.overlay {
        draw_overlay(&frame.rgb, &camera, &path, &plan.key_points_mm)
            .save(overlay)
            .with_context(|| format!("cannot write the overlay {}", overlay.display()))?;
    }
    Ok(())
}
