//! [`Scenario::validate`]: an impossible scene is refused with the key and the problem (negative or
//! non-finite numbers, a line or markers off the top surface, vessels outside the block, a camera that does
//! not see the line and markers, motions that carry the top surface out of the robot's workspace, a
//! `[controller]` table nested deeper than its settings go).

use std::fmt::Write as _;

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::synthetic::{MARKER_DIAMETER_MM, Phantom};
use nalgebra::{Isometry3, Point2, Point3, Vector3};

use super::{
    MAX_CONTROLLER_DEPTH, MAX_IMAGE_DEPTH_MM, MAX_LIST_LEN, SIM_MAX_FORCE_N, SIM_MAX_SPEED_MM_S, Scenario,
    ScenarioError,
};
use crate::device::WorkspaceBox;

impl Scenario {
    /// Checks that the scene is possible; the error names the key and the problem.
    pub fn validate(&self, workspace: &WorkspaceBox) -> Result<(), ScenarioError> {
        self.validate_phantom()?;
        self.validate_line()?;
        self.validate_markers()?;
        finite_all("object.position", &self.object.position_mm)?;
        finite_all("object.rpy", &self.object.rpy_deg)?;
        finite_all("camera.position", &self.camera.position_mm)?;
        finite_all("camera.rpy", &self.camera.rpy_deg)?;
        self.validate_camera()?;
        self.validate_sweep()?;
        self.validate_noise()?;
        self.validate_motions(workspace)?;
        self.validate_faults()?;
        controller_depth(&self.controller)?;
        Ok(())
    }

    fn validate_phantom(&self) -> Result<(), ScenarioError> {
        let p = &self.phantom;
        finite_all("phantom.size", &p.size_mm)?;
        for (axis, s) in ["length", "width", "height"].iter().zip(p.size_mm) {
            if s <= 0.0 {
                return Err(ScenarioError::invalid(
                    "phantom.size",
                    format!("the {axis} must be positive, got {s} mm"),
                ));
            }
        }
        finite("phantom.top_radius", p.top_radius_mm)?;
        let half_width = 0.5 * p.size_mm[1];
        if p.top_radius_mm < 0.0 {
            return Err(ScenarioError::invalid(
                "phantom.top_radius",
                format!("must be 0 (flat) or positive, got {}", p.top_radius_mm),
            ));
        }
        if p.top_radius_mm > 0.0 && p.top_radius_mm < half_width {
            return Err(ScenarioError::invalid(
                "phantom.top_radius",
                format!(
                    "a cylindrical top needs a radius of at least half the width ({half_width} mm), got {} mm",
                    p.top_radius_mm
                ),
            ));
        }
        capped("phantom.vessels", p.vessels.len())?;
        let phantom = self.phantom_shape();
        for (i, vessel) in p.vessels.iter().enumerate() {
            let field = format!("phantom.vessels[{i}]");
            capped(&format!("{field}.centerline"), vessel.centerline_mm.len())?;
            finite(&format!("{field}.radius"), vessel.radius_mm)?;
            if vessel.radius_mm <= 0.0 {
                return Err(ScenarioError::invalid(
                    format!("{field}.radius"),
                    format!("must be positive, got {} mm", vessel.radius_mm),
                ));
            }
            if vessel.centerline_mm.len() < 2 {
                return Err(ScenarioError::invalid(
                    format!("{field}.centerline"),
                    format!("needs at least 2 points, got {}", vessel.centerline_mm.len()),
                ));
            }
            for (j, point) in vessel.centerline_mm.iter().enumerate() {
                let field = format!("{field}.centerline[{j}]");
                finite_all(&field, point)?;
                // The block is convex, so a tube whose end balls are inside it is inside it.
                if let Some(problem) = ball_outside_block(&phantom, &Point3::from(*point), vessel.radius_mm) {
                    return Err(ScenarioError::invalid(
                        field,
                        format!(
                            "the vessel (radius {} mm) leaves the block: {problem}",
                            vessel.radius_mm
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    fn validate_line(&self) -> Result<(), ScenarioError> {
        let line = &self.line;
        capped("line.points_xy", line.points_xy_mm.len())?;
        finite_all("line.width", &line.width_mm)?;
        let [w_min, w_max] = line.width_mm;
        if w_min <= 0.0 || w_max < w_min {
            return Err(ScenarioError::invalid(
                "line.width",
                format!("needs 0 < min <= max, got [{w_min}, {w_max}] mm"),
            ));
        }
        if line.points_xy_mm.len() < 2 {
            return Err(ScenarioError::invalid(
                "line.points_xy",
                format!("needs at least 2 points, got {}", line.points_xy_mm.len()),
            ));
        }
        let phantom = self.phantom_shape();
        for (j, point) in line.points_xy_mm.iter().enumerate() {
            let field = format!("line.points_xy[{j}]");
            finite_all(&field, point)?;
            if !on_top(&phantom, Point2::new(point[0], point[1]), 0.5 * w_max) {
                return Err(ScenarioError::invalid(
                    field,
                    format!(
                        "({}, {}) mm is off the top surface (x within ±{} mm, y within ±{} mm, less half the \
                         widest stroke)",
                        point[0],
                        point[1],
                        0.5 * phantom.size_mm[0],
                        0.5 * phantom.size_mm[1]
                    ),
                ));
            }
        }
        let length: f64 = self
            .line_points_xy()
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .sum();
        if length < 1.0 {
            return Err(ScenarioError::invalid(
                "line.points_xy",
                format!("the line is only {length:.2} mm long"),
            ));
        }
        Ok(())
    }

    fn validate_markers(&self) -> Result<(), ScenarioError> {
        let points = &self.markers.points_xy_mm;
        capped("markers.points_xy", points.len())?;
        if points.len() < 2 {
            return Err(ScenarioError::invalid(
                "markers.points_xy",
                format!("needs at least the 2 end markers, got {}", points.len()),
            ));
        }
        let phantom = self.phantom_shape();
        for (j, point) in points.iter().enumerate() {
            let field = format!("markers.points_xy[{j}]");
            finite_all(&field, point)?;
            if !on_top(&phantom, Point2::new(point[0], point[1]), 0.0) {
                return Err(ScenarioError::invalid(
                    field,
                    format!("({}, {}) mm is off the top surface", point[0], point[1]),
                ));
            }
        }
        let centres = self.marker_centres_object();
        for (a, pa) in centres.iter().enumerate() {
            for (b, pb) in centres.iter().enumerate().skip(a + 1) {
                let distance = (pa - pb).norm();
                if distance < MARKER_DIAMETER_MM {
                    return Err(ScenarioError::invalid(
                        format!("markers.points_xy[{b}]"),
                        format!(
                            "overlaps marker {a}: centres {distance:.1} mm apart, spheres are {MARKER_DIAMETER_MM} mm"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    fn validate_camera(&self) -> Result<(), ScenarioError> {
        let i = &self.camera.intrinsics;
        for (name, value) in [("fx", i.fx), ("fy", i.fy), ("cx", i.cx), ("cy", i.cy)] {
            finite(&format!("camera.intrinsics.{name}"), value)?;
        }
        let camera = self.intrinsics();
        camera
            .validate()
            .map_err(|e| ScenarioError::invalid("camera.intrinsics", e.to_string()))?;
        let camera_from_object = self.base_from_camera().inverse() * self.base_from_object_initial();
        self.check_seen(&camera, &camera_from_object, "camera", "")
    }

    /// Whether every line point and every marker is in front of the camera, inside the image and on
    /// the side of the top that faces the camera.
    fn check_seen(
        &self,
        camera: &CameraIntrinsics,
        camera_from_object: &Isometry3<f64>,
        field: &str,
        when: &str,
    ) -> Result<(), ScenarioError> {
        let phantom = self.phantom_shape();
        let eye_in_object = camera_from_object.inverse() * Point3::origin();
        let mut unseen = String::new();
        let mut check = |what: String, p: Point3<f64>, normal: Vector3<f64>| {
            let in_camera = camera_from_object * p;
            let facing = normal.dot(&(eye_in_object - p)) > 0.0;
            match camera.project(&in_camera) {
                Some(px) if camera.contains(px) && facing => {}
                Some(px) if camera.contains(px) => {
                    let _ = write!(unseen, "{what} faces away from the camera; ");
                }
                Some(px) => {
                    let _ = write!(
                        unseen,
                        "{what} projects to pixel ({:.0}, {:.0}), outside the {}x{} image; ",
                        px.x, px.y, camera.width, camera.height
                    );
                }
                None => {
                    let _ = write!(unseen, "{what} is behind the camera; ");
                }
            }
        };
        for (j, xy) in self.line_points_xy().into_iter().enumerate() {
            check(
                format!("line point {j}"),
                phantom.top_point(xy),
                phantom.top_normal(xy).into_inner(),
            );
        }
        for (j, (xy, centre)) in self
            .marker_points_xy()
            .into_iter()
            .zip(self.marker_centres_object())
            .enumerate()
        {
            check(format!("marker {j}"), centre, phantom.top_normal(xy).into_inner());
        }
        if unseen.is_empty() {
            Ok(())
        } else {
            Err(ScenarioError::invalid(
                field,
                format!(
                    "the camera does not see the phantom{when}: {}",
                    unseen.trim_end_matches("; ")
                ),
            ))
        }
    }

    fn validate_sweep(&self) -> Result<(), ScenarioError> {
        let s = &self.sweep;
        let ranged = |field: &str, value: f64, max: f64, unit: &str| -> Result<(), ScenarioError> {
            finite(field, value)?;
            if value <= 0.0 || value > max {
                return Err(ScenarioError::invalid(
                    field,
                    format!("must be in (0, {max}] {unit}, got {value}"),
                ));
            }
            Ok(())
        };
        ranged("sweep.speed", s.speed_mm_s, SIM_MAX_SPEED_MM_S, "mm/s")?;
        ranged("sweep.force", s.force_n, SIM_MAX_FORCE_N, "N")?;
        ranged("sweep.image_depth", s.image_depth_mm, MAX_IMAGE_DEPTH_MM, "mm")?;
        Ok(())
    }

    fn validate_noise(&self) -> Result<(), ScenarioError> {
        let n = &self.noise;
        finite("noise.depth_sd", n.depth_sd_mm)?;
        if !(0.0..=50.0).contains(&n.depth_sd_mm) {
            return Err(ScenarioError::invalid(
                "noise.depth_sd",
                format!("must be in [0, 50] mm, got {}", n.depth_sd_mm),
            ));
        }
        finite_all("noise.marker_sd", &n.marker_sd_mm)?;
        if n.marker_sd_mm.iter().any(|s| !(0.0..=50.0).contains(s)) {
            return Err(ScenarioError::invalid(
                "noise.marker_sd",
                format!("both must be in [0, 50] mm, got {:?}", n.marker_sd_mm),
            ));
        }
        Ok(())
    }

    fn validate_motions(&self, workspace: &WorkspaceBox) -> Result<(), ScenarioError> {
        capped("motion", self.motions.len())?;
        let mut previous_progress = 0.0;
        for (i, m) in self.motions.iter().enumerate() {
            let field = |key: &str| format!("motion[{i}].{key}");
            finite(&field("at_progress"), m.at_progress)?;
            finite_all(&field("translate"), &m.translate_mm)?;
            finite_all(&field("rotate_axis"), &m.rotate_axis)?;
            finite(&field("rotate_deg"), m.rotate_deg)?;
            finite_all(&field("about"), &m.about_mm)?;
            finite(&field("duration_s"), m.duration_s)?;
            if !(0.0..=1.0).contains(&m.at_progress) {
                return Err(ScenarioError::invalid(
                    field("at_progress"),
                    format!("must be a fraction of the path in [0, 1], got {}", m.at_progress),
                ));
            }
            if m.at_progress < previous_progress {
                return Err(ScenarioError::invalid(
                    field("at_progress"),
                    format!(
                        "motions happen one after another: {} comes before the previous motion's {}",
                        m.at_progress, previous_progress
                    ),
                ));
            }
            previous_progress = m.at_progress;
            if m.duration_s <= 0.0 || m.duration_s > 600.0 {
                return Err(ScenarioError::invalid(
                    field("duration_s"),
                    format!("must be in (0, 600] s, got {}", m.duration_s),
                ));
            }
            if m.rotate_deg.abs() > 180.0 {
                return Err(ScenarioError::invalid(
                    field("rotate_deg"),
                    format!("must be within ±180 degrees, got {}", m.rotate_deg),
                ));
            }
            if m.rotate_deg != 0.0 && Vector3::from(m.rotate_axis).norm() < 1e-9 {
                return Err(ScenarioError::invalid(
                    field("rotate_axis"),
                    "a rotation needs a non-zero axis",
                ));
            }
        }
        // The top surface (line and markers) must stay where the robot can reach it.
        let phantom = self.phantom_shape();
        let mut surface: Vec<(String, Point3<f64>)> = self
            .line_points_xy()
            .into_iter()
            .enumerate()
            .map(|(j, xy)| (format!("line point {j}"), phantom.top_point(xy)))
            .collect();
        surface.extend(
            self.marker_centres_object()
                .into_iter()
                .enumerate()
                .map(|(j, c)| (format!("marker {j}"), c)),
        );
        let initial = std::iter::once(("object".to_string(), self.base_from_object_initial()));
        let after = self
            .poses_after_motions()
            .into_iter()
            .enumerate()
            .map(|(i, pose)| (format!("motion[{i}]"), pose));
        for (field, pose) in initial.chain(after) {
            for (what, p) in &surface {
                let in_base = pose * p;
                if !workspace.contains(&in_base) {
                    let problem = format!(
                        "moves the object out of the robot workspace: {what} ends at ({:.1}, {:.1}, {:.1}) mm \
                         in the base frame, outside [{:.0}, {:.0}] x [{:.0}, {:.0}] x [{:.0}, {:.0}]",
                        in_base.x,
                        in_base.y,
                        in_base.z,
                        workspace.min_mm.x,
                        workspace.max_mm.x,
                        workspace.min_mm.y,
                        workspace.max_mm.y,
                        workspace.min_mm.z,
                        workspace.max_mm.z
                    );
                    let problem = if field == "object" {
                        problem.replace("moves the object out of", "the object starts outside")
                    } else {
                        problem
                    };
                    return Err(ScenarioError::invalid(field, problem));
                }
            }
        }
        Ok(())
    }
}

fn finite(field: &str, value: f64) -> Result<(), ScenarioError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ScenarioError::invalid(
            field,
            format!("must be a finite number, got {value}"),
        ))
    }
}

fn finite_all(field: &str, values: &[f64]) -> Result<(), ScenarioError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(k) => Err(ScenarioError::invalid(
            field,
            format!("must be finite numbers, element {k} is {}", values[k]),
        )),
    }
}

/// `[controller]` is kept as written (the twin session checks its keys), but its nesting is capped here:
/// SYSTEM.toml's `[controller]` settings are one or two levels deep, and a table nested past the TOML
/// parser's recursion limit (reachable with dotted keys under a dotted header) would be accepted but
/// could not be read back once written (`to_toml_string`). Iterative, so no input deepens the stack.
fn controller_depth(controller: &toml::Table) -> Result<(), ScenarioError> {
    let mut pending: Vec<(&toml::Value, usize)> = controller.values().map(|v| (v, 1)).collect();
    while let Some((value, depth)) = pending.pop() {
        let children: Vec<&toml::Value> = match value {
            toml::Value::Table(table) => table.values().collect(),
            toml::Value::Array(array) => array.iter().collect(),
            _ => continue,
        };
        if depth >= MAX_CONTROLLER_DEPTH {
            return Err(ScenarioError::invalid(
                "controller",
                format!(
                    "nests tables or arrays more than {MAX_CONTROLLER_DEPTH} levels deep; its keys are \
                     SYSTEM.toml's [controller] settings"
                ),
            ));
        }
        pending.extend(children.into_iter().map(|v| (v, depth + 1)));
    }
    Ok(())
}

fn capped(field: &str, len: usize) -> Result<(), ScenarioError> {
    if len > MAX_LIST_LEN {
        Err(ScenarioError::invalid(
            field,
            format!("has {len} entries, more than the {MAX_LIST_LEN} allowed"),
        ))
    } else {
        Ok(())
    }
}

/// Whether `xy` is on the top's footprint with `margin_mm` to spare on every side.
fn on_top(phantom: &Phantom, xy: Point2<f64>, margin_mm: f64) -> bool {
    xy.x.abs() + margin_mm <= 0.5 * phantom.size_mm[0] && xy.y.abs() + margin_mm <= 0.5 * phantom.size_mm[1]
}

/// Why a ball of `radius` at `centre` (object frame) is not inside the block, if it is not.
fn ball_outside_block(phantom: &Phantom, centre: &Point3<f64>, radius: f64) -> Option<String> {
    let [length, width, height] = phantom.size_mm;
    if centre.x.abs() > 0.5 * length {
        return Some(format!(
            "x = {} is beyond the block's ends (±{} mm)",
            centre.x,
            0.5 * length
        ));
    }
    if centre.y.abs() + radius > 0.5 * width {
        return Some(format!(
            "y = {} is too close to the sides (±{} mm)",
            centre.y,
            0.5 * width
        ));
    }
    if centre.z - radius < -height {
        return Some(format!(
            "z = {} is too close to the bottom (z = -{height} mm)",
            centre.z
        ));
    }
    let below_top = match phantom.top_radius_mm {
        Some(r) => r - (centre.y * centre.y + (centre.z + r) * (centre.z + r)).sqrt(),
        None => -centre.z,
    };
    if below_top < radius {
        return Some(format!(
            "({}, {}, {}) is {below_top:.1} mm below the top surface, less than the radius",
            centre.x, centre.y, centre.z
        ));
    }
    None
}
