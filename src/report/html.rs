//! `report.html`: one self-contained page (images inlined) with the pictures of the paper's figures: the
//! camera image with the detected line, key points and markers; the path errors (Fig. 5); the
//! re-registration errors (Fig. 6); orthogonal slices and maximum-intensity projections of the compensated
//! and uncompensated volumes side by side (Fig. 7).

use std::fmt::Write as _;
use std::path::Path;

use base64::Engine as _;
use image::{GrayImage, Luma};
use marus_engine::Volume;
use marus_engine::surface::Mesh;
use marus_pipeline::overlay::draw_overlay;
use nalgebra::Point3;

use super::metrics::tangential_distance_to_polyline;
use super::{SweepReport, Truth, surface_view};
use crate::controller::SweepController;

fn png_data_uri(
    encode: impl FnOnce(&mut std::io::Cursor<Vec<u8>>) -> image::ImageResult<()>,
) -> Result<String, String> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    encode(&mut bytes).map_err(|e| e.to_string())?;
    Ok(format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes.into_inner())
    ))
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// One line of a plot: label, colour, points.
type Series<'a> = (&'a str, &'a str, Vec<(f64, f64)>);

/// A polyline plot as inline SVG.
fn svg_plot(title: &str, x_label: &str, y_label: &str, series: &[Series<'_>], equal_axes: bool) -> String {
    let (w, h, margin) = (640.0, 360.0, 50.0);
    let points = series.iter().flat_map(|s| s.2.iter());
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return format!("<p>{}: no data</p>", escape(title));
    }
    if x1 - x0 < 1e-9 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-9 {
        y1 = y0 + 1.0;
    }
    let (mut sx, mut sy) = ((w - 2.0 * margin) / (x1 - x0), (h - 2.0 * margin) / (y1 - y0));
    if equal_axes {
        let s = sx.min(sy);
        sx = s;
        sy = s;
    }
    let px = |x: f64| margin + (x - x0) * sx;
    let py = |y: f64| h - margin - (y - y0) * sy;
    let mut svg = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" style="background:#fff;border:1px solid #ccc"><text x="{}" y="18" text-anchor="middle" font-size="14">{}</text>"#,
        w / 2.0,
        escape(title)
    );
    let _ = write!(
        svg,
        r##"<line x1="{m}" y1="{b}" x2="{r}" y2="{b}" stroke="#000"/><line x1="{m}" y1="{b}" x2="{m}" y2="{t}" stroke="#000"/>"##,
        m = margin,
        b = h - margin,
        r = w - margin,
        t = margin
    );
    let _ = write!(
        svg,
        r#"<text x="{}" y="{}" text-anchor="middle" font-size="12">{}</text><text x="14" y="{}" font-size="12" transform="rotate(-90 14 {})" text-anchor="middle">{}</text>"#,
        w / 2.0,
        h - 12.0,
        escape(x_label),
        h / 2.0,
        h / 2.0,
        escape(y_label)
    );
    for (value, anchor) in [(x0, "start"), (x1, "end")] {
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" font-size="11" text-anchor="{anchor}">{value:.0}</text>"#,
            px(value),
            h - margin + 14.0
        );
    }
    for value in [y0, y1] {
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" font-size="11" text-anchor="end">{value:.1}</text>"#,
            margin - 4.0,
            py(value) + 4.0
        );
    }
    for (i, (label, colour, points)) in series.iter().enumerate() {
        let path: Vec<String> = points
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y)))
            .collect();
        let _ = write!(
            svg,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="{}"/>"#,
            path.join(" ")
        );
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" font-size="12" fill="{colour}">{}</text>"#,
            w - margin - 150.0,
            margin + 16.0 * i as f64,
            escape(label)
        );
    }
    svg.push_str("</svg>");
    svg
}

/// A bar chart of values per motion as inline SVG.
fn svg_bars(title: &str, labels: &[String], series: &[(&str, &str, Vec<Option<f64>>)]) -> String {
    let (w, h, margin) = (640.0, 300.0, 50.0);
    let max = series
        .iter()
        .flat_map(|s| s.2.iter().flatten())
        .copied()
        .fold(1.0, f64::max)
        * 1.15;
    let groups = labels.len().max(1) as f64;
    let group_w = (w - 2.0 * margin) / groups;
    let bar_w = group_w / (series.len() as f64 + 1.0);
    let mut svg = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" style="background:#fff;border:1px solid #ccc"><text x="{}" y="18" text-anchor="middle" font-size="14">{}</text>"#,
        w / 2.0,
        escape(title)
    );
    for (g, label) in labels.iter().enumerate() {
        let gx = margin + group_w * g as f64;
        for (k, (_, colour, values)) in series.iter().enumerate() {
            if let Some(Some(v)) = values.get(g) {
                let bh = (h - 2.0 * margin) * v / max;
                let _ = write!(
                    svg,
                    r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{colour}"/><text x="{:.1}" y="{:.1}" font-size="11" text-anchor="middle">{v:.2}</text>"#,
                    gx + bar_w * (k as f64 + 0.5),
                    h - margin - bh,
                    bar_w * 0.9,
                    bh,
                    gx + bar_w * (k as f64 + 0.95),
                    h - margin - bh - 4.0
                );
            }
        }
        let _ = write!(
            svg,
            r#"<text x="{:.1}" y="{}" font-size="12" text-anchor="middle">{}</text>"#,
            gx + group_w / 2.0,
            h - margin + 16.0,
            escape(label)
        );
    }
    for (k, (name, colour, _)) in series.iter().enumerate() {
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" font-size="12" fill="{colour}">{}</text>"#,
            w - margin - 200.0,
            margin + 16.0 * k as f64,
            escape(name)
        );
    }
    let _ = write!(
        svg,
        r##"<line x1="{m}" y1="{b}" x2="{r}" y2="{b}" stroke="#000"/><text x="{m}" y="{t}" font-size="11">mm (max {max:.1})</text>"##,
        m = margin,
        b = h - margin,
        r = w - margin,
        t = margin - 8.0
    );
    svg.push_str("</svg>");
    svg
}

/// Which view of a volume.
#[derive(Clone, Copy)]
enum View {
    /// Maximum-intensity projection along z (looking down on the object).
    MipTop,
    /// The x-y plane at height `z`.
    SliceZ(f64),
    /// The x-z plane at `y`.
    SliceY(f64),
}

/// Renders a view of a volume (object frame, axis-aligned) as a grey PNG, scaled to about `width` pixels.
fn volume_view(volume: &Volume, view: View, width: u32) -> Result<String, String> {
    let [nx, ny, nz] = volume.geometry.dims;
    let to_index = |p: f64, axis: usize| {
        ((p - volume.geometry.origin_mm[axis]) / volume.geometry.spacing_mm[axis]).round()
    };
    let (cols, rows) = match view {
        View::MipTop | View::SliceZ(_) => (nx, ny),
        View::SliceY(_) => (nx, nz),
    };
    let mut image = GrayImage::new(cols, rows);
    for r in 0..rows {
        for c in 0..cols {
            let value = match view {
                View::MipTop => (0..nz)
                    .filter_map(|k| volume.get(c, rows - 1 - r, k))
                    .max()
                    .unwrap_or(0),
                View::SliceZ(z) => {
                    let k = to_index(z, 2);
                    if k < 0.0 || k >= f64::from(nz) {
                        0
                    } else {
                        volume.get(c, rows - 1 - r, k as u32).unwrap_or(0)
                    }
                }
                View::SliceY(y) => {
                    let j = to_index(y, 1);
                    if j < 0.0 || j >= f64::from(ny) {
                        0
                    } else {
                        volume.get(c, j as u32, rows - 1 - r).unwrap_or(0)
                    }
                }
            };
            image.put_pixel(c, r, Luma([value]));
        }
    }
    let scale = (f64::from(width) / f64::from(cols.max(1))).clamp(0.25, 4.0);
    let resized = image::imageops::resize(
        &image,
        ((f64::from(cols) * scale) as u32).max(1),
        ((f64::from(rows) * scale) as u32).max(1),
        image::imageops::FilterType::Triangle,
    );
    png_data_uri(|out| resized.write_to(out, image::ImageFormat::Png))
}

/// One cell of the vessel table, from a label volume's figures.
type FigureCell = dyn Fn(&super::VesselModelFigures) -> String;

/// The vessel segmented and compounded (`vessel*.mha`, `.vtk`, `.json`): its figures, the centre lines
/// seen from above and the radius along them, compensated and not.
fn vessel_section(
    html: &mut String,
    model: &super::VesselModelReport,
    surfaces: [Option<&Mesh>; 2],
) -> Result<(), String> {
    let s = &model.segmentation;
    let _ = write!(
        html,
        "<h2>The vessel (paper Fig. 7)</h2><p>Lumen segmented in {} of {} compounded frames (mean confidence {:.2}, {:.2} ms a frame), compounded into <code>vessel.mha</code> and <code>vessel_uncompensated.mha</code>; surfaces <code>vessel.vtk</code> / <code>.stl</code>, centre lines <code>vessel.json</code>.</p>",
        s.frames_with_lumen, s.frames, s.mean_confidence, s.ms_per_frame
    );
    html.push_str("<table><tr><th></th><th>compensated</th><th>uncompensated</th></tr>");
    let both = [model.compensated.as_ref(), model.uncompensated.as_ref()];
    let rows: [(&str, &FigureCell); 7] = [
        ("length", &|f| format!("{:.0} mm", f.length_mm)),
        ("mean radius", &|f| format!("{:.2} mm", f.mean_radius_mm)),
        ("largest step between sections", &|f| {
            format!("{:.2} mm", f.max_jump_mm)
        }),
        ("stretches without lumen", &|f| f.gaps.to_string()),
        ("Dice vs the true lumen", &|f| {
            f.truth.map_or("-".into(), |t| format!("{:.3}", t.dice))
        }),
        ("centre-line error (max)", &|f| {
            f.truth.map_or("-".into(), |t| {
                format!(
                    "{:.2} mm ({:.2})",
                    t.centerline_error_mm, t.max_centerline_error_mm
                )
            })
        }),
        ("radius error", &|f| {
            f.truth
                .map_or("-".into(), |t| format!("{:+.2} mm", t.radius_error_mm))
        }),
    ];
    for (name, value) in rows {
        let _ = write!(html, "<tr><th>{name}</th>");
        for figures in both {
            let _ = write!(html, "<td>{}</td>", figures.map_or("-".into(), value));
        }
        html.push_str("</tr>");
    }
    html.push_str("</table><div class=\"row\">");
    let series = |pick: &dyn Fn(&crate::vessel::CenterlinePoint) -> (f64, f64)| -> Vec<Series<'static>> {
        [
            ("compensated", "#1f77b4", both[0]),
            ("uncompensated", "#d62728", both[1]),
        ]
        .into_iter()
        .filter_map(|(label, colour, f)| f.map(|f| (label, colour, f.centerline.iter().map(pick).collect())))
        .collect()
    };
    html.push_str(&svg_plot(
        "Vessel centre lines seen from above (object frame)",
        "x (mm)",
        "y (mm)",
        &series(&|p| (p.point_mm[0], p.point_mm[1])),
        true,
    ));
    html.push_str(&svg_plot(
        "Radius along the vessel",
        "arc length (mm)",
        "radius (mm)",
        &series(&|p| (p.s_mm, p.radius_mm)),
        false,
    ));
    html.push_str("</div>");
    surface_pictures(html, surfaces)
}

/// Colours of the compensated and uncompensated surfaces (those of their plots).
const SURFACE_COLOURS: [[u8; 3]; 2] = [[31, 119, 180], [214, 39, 40]];

/// The two vessel surfaces rendered from two viewpoints, one camera per viewpoint for both.
fn surface_pictures(html: &mut String, surfaces: [Option<&Mesh>; 2]) -> Result<(), String> {
    let present: Vec<&Mesh> = surfaces
        .iter()
        .flatten()
        .copied()
        .filter(|m| !m.triangles.is_empty())
        .collect();
    // Both surfaces framed together: the broken uncompensated pieces are seen whole, where they lie
    // against the compensated vessel. The axes are the compensated vessel's when there is one.
    let axes: Vec<&Mesh> = match surfaces[0] {
        Some(m) if !m.triangles.is_empty() => vec![m],
        _ => present.clone(),
    };
    let Some(cameras) = surface_view::vessel_cameras(&axes, &present, 640, 260) else {
        return Ok(());
    };
    let _ = write!(
        html,
        "<h3>Vessel surfaces</h3><p>The isosurfaces of <code>vessel.vtk</code> (blue) and <code>vessel_uncompensated.vtk</code> (red), each view one camera for both; the bar is {:.0} mm.</p><table><tr><th></th><th>compensated</th><th>uncompensated</th></tr>",
        surface_view::SCALE_BAR_MM
    );
    for camera in &cameras {
        let _ = write!(
            html,
            "<tr><th>{}<br><small>{:.2} px/mm</small></th>",
            camera.name,
            camera.px_per_mm()
        );
        for (surface, colour) in surfaces.iter().zip(SURFACE_COLOURS) {
            match surface {
                Some(mesh) => {
                    let picture = surface_view::render(mesh, camera, colour);
                    let uri = png_data_uri(|out| picture.write_to(out, image::ImageFormat::Png))?;
                    let _ = write!(html, "<td><img src=\"{uri}\"></td>");
                }
                None => html.push_str("<td>-</td>"),
            }
        }
        html.push_str("</tr>");
    }
    html.push_str("</table>");
    Ok(())
}

/// Writes `report.html`.
pub fn write(
    path: &Path,
    report: &SweepReport,
    controller: &SweepController,
    volume: Option<&Volume>,
    uncompensated: Option<&Volume>,
    vessel_surfaces: [Option<&Mesh>; 2],
    truth: Option<&dyn Truth>,
) -> Result<(), String> {
    let log = controller.log();
    let mut html = String::from(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>marus sweep report</title><style>body{font-family:sans-serif;max-width:1400px;margin:auto;padding:1em} table{border-collapse:collapse} td,th{border:1px solid #bbb;padding:3px 8px} .row{display:flex;gap:1em;flex-wrap:wrap} figure{margin:0}</style></head><body>",
    );
    let _ = write!(
        html,
        "<h1>marus sweep report</h1><p>Outcome: <b>{}</b>{} &middot; {} segment(s) &middot; {} frames recorded, {} compounded &middot; {:.1} s</p>",
        escape(&report.outcome),
        report
            .abort_reason
            .as_ref()
            .map(|r| format!(" ({})", escape(r)))
            .unwrap_or_default(),
        report.segments,
        report.frames,
        report.frames_compounded,
        report.duration_s
    );

    // The camera image with what the planner saw.
    html.push_str("<h2>What the camera saw</h2>");
    if let (Some(frame), Some(vision), Some(plan)) = (&log.planning_frame, &log.vision, &log.plan) {
        let overlay = draw_overlay(&frame.rgb, controller.camera(), vision, &plan.key_points_mm);
        let uri = png_data_uri(|out| overlay.write_to(out, image::ImageFormat::Png))?;
        let _ = write!(
            html,
            "<figure><img src=\"{uri}\" style=\"max-width:100%\"><figcaption>Detected line (green), seeds (yellow/magenta), key points (blue), markers (white; start red, end orange). Visible fraction {:.2}.</figcaption></figure>",
            report.plan.visible_fraction
        );
    } else {
        html.push_str("<p>No plan was made.</p>");
    }

    // Fig. 5: the path and its errors, in the object frame at the start (x along the block).
    html.push_str("<h2>Trajectory (paper Fig. 5)</h2>");
    let t = &report.trajectory_error_mm;
    let _ = write!(
        html,
        "<p>Computed error {:.2} &plusmn; {:.2} mm (max {:.2}); executed error {:.2} &plusmn; {:.2} mm (max {:.2}). Paper: 2.5 &plusmn; 1.8 mm computed, 2.0 &plusmn; 1.9 mm real.</p>",
        t.computed.mean, t.computed.sd, t.computed.max, t.executed.mean, t.executed.sd, t.executed.max
    );
    if let (Some(truth), Some(path)) = (truth, &log.initial_path) {
        let object_from_base = truth.base_from_object(0.0).inverse();
        let line = truth.line_object_mm();
        let computed: Vec<Point3<f64>> = path
            .poses()
            .iter()
            .map(|p| object_from_base * Point3::from(p.translation.vector))
            .collect();
        let executed: Vec<Point3<f64>> = log
            .executed
            .iter()
            .step_by(10)
            .map(|s| truth.base_from_object(s.time_s).inverse() * s.position_base_mm)
            .collect();
        let xy = |points: &[Point3<f64>]| points.iter().map(|p| (p.x, p.y)).collect::<Vec<_>>();
        html.push_str("<div class=\"row\">");
        html.push_str(&svg_plot(
            "Paths on the object (top view)",
            "x, mm",
            "y, mm",
            &[
                ("drawn line (truth)", "#000", xy(&line)),
                ("computed", "#1f77b4", xy(&computed)),
                ("executed", "#d62728", xy(&executed)),
            ],
            true,
        ));
        let errors = |points: &[Point3<f64>]| {
            points
                .iter()
                .map(|p| {
                    (
                        p.x,
                        tangential_distance_to_polyline(p, &line, &nalgebra::Vector3::z()),
                    )
                })
                .collect::<Vec<_>>()
        };
        html.push_str(&svg_plot(
            "Position error along the path",
            "x, mm",
            "error, mm",
            &[
                ("computed", "#1f77b4", errors(&computed)),
                ("executed", "#d62728", errors(&executed)),
            ],
            false,
        ));
        html.push_str("</div>");
    }

    // Fig. 6: the re-registrations.
    html.push_str("<h2>Motion compensation (paper Fig. 6)</h2>");
    if report.motions.is_empty() {
        html.push_str("<p>No motion during this sweep.</p>");
    } else {
        html.push_str("<table><tr><th>#</th><th>cause</th><th>detected, s</th><th>stop latency, ms</th><th>e_mc, mm</th><th>e_mc (paper Eq. 6), mm</th><th>path error, mm</th><th>excluded</th><th>decision</th></tr>");
        let fmt = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.2}"));
        for (i, m) in report.motions.iter().enumerate() {
            let _ = write!(
                html,
                "<tr><td>{}</td><td>{}</td><td>{:.2}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:?}</td><td>{}</td></tr>",
                i + 1,
                m.cause,
                m.detected_s,
                fmt(m.stop_latency_ms),
                fmt(m.e_mc_mm),
                fmt(m.e_mc_paper_mm),
                fmt(m.path_error_mm),
                m.excluded_markers,
                m.decision.unwrap_or("-")
            );
        }
        html.push_str("</table>");
        let labels: Vec<String> = (1..=report.motions.len())
            .map(|i| format!("motion {i}"))
            .collect();
        html.push_str(&svg_bars(
            "Re-registration errors",
            &labels,
            &[
                (
                    "e_mc (leave-one-out RMS)",
                    "#1f77b4",
                    report.motions.iter().map(|m| m.e_mc_mm).collect(),
                ),
                (
                    "e_mc (paper Eq. 6)",
                    "#ff7f0e",
                    report.motions.iter().map(|m| m.e_mc_paper_mm).collect(),
                ),
                (
                    "path error (truth)",
                    "#2ca02c",
                    report.motions.iter().map(|m| m.path_error_mm).collect(),
                ),
            ],
        ));
    }

    // Fig. 7: the volumes.
    html.push_str("<h2>Volumes (paper Fig. 7)</h2>");
    let v = &report.vessel_centerline_error_mm;
    let fmt = |x: Option<f64>| x.map_or_else(|| "-".to_string(), |x| format!("{x:.2}"));
    let _ = write!(
        html,
        "<p>Vessel centre-line error: compensated {} mm, uncompensated {} mm (fraction of sections within 1.5 mm: {} vs {}).</p>",
        fmt(v.compensated),
        fmt(v.uncompensated),
        fmt(v.compensated_fraction_within_1_5_mm),
        fmt(v.uncompensated_fraction_within_1_5_mm)
    );
    let (vessel_y, vessel_z) = truth
        .and_then(|t| {
            t.vessels_object().first().map(|(c, _)| {
                let n = c.len().max(1) as f64;
                (
                    c.iter().map(|p| p.y).sum::<f64>() / n,
                    c.iter().map(|p| p.z).sum::<f64>() / n,
                )
            })
        })
        .unwrap_or((0.0, -25.0));
    html.push_str("<table><tr><th></th><th>compensated (volume.mha)</th><th>uncompensated (volume_uncompensated.mha)</th></tr>");
    for (name, view) in [
        ("maximum-intensity projection (top)", View::MipTop),
        ("slice at the vessel depth (x-y)", View::SliceZ(vessel_z)),
        ("slice along the vessel (x-z)", View::SliceY(vessel_y)),
    ] {
        let _ = write!(html, "<tr><th>{name}</th>");
        for volume in [volume, uncompensated] {
            match volume {
                Some(volume) => {
                    let uri = volume_view(volume, view, 640)?;
                    let _ = write!(html, "<td><img src=\"{uri}\"></td>");
                }
                None => html.push_str("<td>-</td>"),
            }
        }
        html.push_str("</tr>");
    }
    html.push_str("</table>");
    if let Some(model) = &report.vessel_model {
        vessel_section(&mut html, model, vessel_surfaces)?;
    }
    let _ = write!(
        html,
        "<h2>Compounding</h2><p>{} on {} &middot; {:.0} frames/s &middot; {} at {} mm</p>",
        escape(&report.compounding.backend),
        escape(&report.compounding.adapter),
        report.compounding.frames_per_s,
        escape(&report.compounding.method),
        report.compounding.spacing_mm
    );
    html.push_str("</body></html>");
    std::fs::write(path, html).map_err(|e| e.to_string())
}
