//! Planning the sweep from a camera frame, and starting the motion monitor on the first full marker set.

use marus_drivers::{MarkerObservation, RgbdFrame, Stamped};
use marus_pipeline::planning::plan_sweep;
use marus_pipeline::vision::{self};
use nalgebra::{Isometry3, Point3};

use super::monitoring::sweep_monitor;
use super::{Command, Phase, SweepController};
use crate::controller::path::SweepPath;

impl SweepController {
    pub(super) fn on_camera(&mut self, frame: Stamped<RgbdFrame>, now_s: f64, out: &mut Vec<Command>) {
        if self.phase != Phase::Planning || self.path.is_some() {
            return;
        }
        match self.plan_from(&frame.value) {
            Ok(()) => self.log.planning_frame = Some(frame.value),
            Err(message) => {
                self.planning_failures += 1;
                if self.planning_failures >= self.config.planning_attempts {
                    self.abort(
                        format!("planning failed {} times: {message}", self.planning_failures),
                        now_s,
                        out,
                    );
                }
            }
        }
    }

    pub(super) fn plan_from(&mut self, frame: &RgbdFrame) -> Result<(), String> {
        let seen = vision::extract_sweep_path(frame, &self.camera, &self.config.vision)
            .map_err(|e| e.to_string())?;
        let normals: Vec<_> = seen.normals_camera.iter().map(|n| n.into_inner()).collect();
        let plan = plan_sweep(&seen.trajectory_camera_mm, &normals, &self.config.planning)
            .map_err(|e| e.to_string())?;
        let poses: Vec<Isometry3<f64>> = plan.poses.iter().map(|p| self.base_from_camera * p).collect();
        let path = SweepPath::new(poses, plan.pose_arc_mm.clone()).map_err(|e| e.to_string())?;
        self.s_measured_mm = path.start_mm();
        self.s_command_mm = path.start_mm();
        self.log.initial_path = Some(path.clone());
        self.path = Some(path);
        self.log.vision = Some(seen);
        self.log.plan = Some(plan);
        Ok(())
    }

    /// Associates the planned markers with the marker source's observations and starts the monitor. Ids
    /// are the source's, or, from a source without identities, the observations' order in this set.
    pub(super) fn start_monitor(&mut self, markers: &[MarkerObservation]) -> Result<(), String> {
        let Some(seen) = &self.log.vision else {
            return Ok(());
        };
        let labelled: Vec<(u32, Point3<f64>)> = if markers.iter().all(|m| m.id.is_some()) {
            markers
                .iter()
                .filter_map(|m| m.id.map(|id| (id, m.position_camera_mm)))
                .collect()
        } else {
            (0u32..)
                .zip(markers.iter().map(|m| m.position_camera_mm))
                .collect()
        };
        let nearest_id = |p: &Point3<f64>| {
            labelled
                .iter()
                .map(|(id, q)| (*id, (q - p).norm()))
                .filter(|(_, d)| *d <= self.config.marker_association_mm)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(id, _)| id)
        };
        let mut ids: Vec<u32> = labelled.iter().map(|(id, _)| *id).collect();
        ids.sort_unstable();
        ids.dedup();
        let mut end_ids = Vec::new();
        for &k in &seen.end_markers {
            let centre = seen.markers.markers[k].centre();
            let id = nearest_id(&centre).ok_or_else(|| {
                format!("end marker {k} of the plan matches no marker of the marker source")
            })?;
            end_ids.push(id);
        }
        let camera_from_base = self.base_from_camera.inverse();
        let path_camera_mm = self.path.as_ref().map(|path| {
            path.poses()
                .iter()
                .map(|p| camera_from_base * Point3::from(p.translation.vector))
                .collect()
        });
        let monitor = sweep_monitor(ids.clone(), end_ids.clone(), path_camera_mm);
        self.log.marker_ids = ids;
        self.log.end_marker_ids = end_ids;
        self.monitor = Some(monitor);
        Ok(())
    }
}
