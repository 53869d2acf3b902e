//! Marker identities over time: the same sphere keeps the same id from frame to frame.
//!
//! Each frame, every track predicts where its marker is now (constant velocity since it was last
//! seen), detections are assigned to tracks by the Hungarian method on the distances, and pairs
//! farther apart than the gate are refused. When the object jumped beyond the gate (the patient moved
//! between two frames), the unmatched markers are re-identified by their rigid configuration: the
//! distances between markers on one rigid body do not change, so the permutation whose distance
//! matrix agrees with the remembered one is the identity, provided it is unambiguous. When most
//! markers found no track within the gate, the few gated pairs are coincidences and are dropped, so
//! all markers are re-identified together. A marker out of view (hidden by the probe, say) is carried
//! along with the others: each frame, the rigid motion of the markers that were seen moves the unseen
//! tracks too, so a marker that comes back after the object moved is found where the object now holds
//! it and keeps its id. Tracks not seen for `max_missed_frames` frames are dropped; detections left
//! over start new tracks.

use nalgebra::{Point3, Vector3};

use super::assign_min_cost;

/// Tracker parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrackerParams {
    /// Largest distance between a prediction and a detection to match them, mm.
    pub gate_mm: f64,
    /// Frames a track may go unseen before it is dropped.
    pub max_missed_frames: u32,
    /// Weight of the previous velocity in the smoothed velocity, 0..1.
    pub velocity_smoothing: f64,
    /// Largest RMS disagreement of inter-marker distances for a rigid re-identification, mm.
    pub rigid_tolerance_mm: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            gate_mm: 20.0,
            max_missed_frames: 30,
            velocity_smoothing: 0.6,
            rigid_tolerance_mm: 2.5,
        }
    }
}

/// One marker followed over time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    /// Stable id.
    pub id: u32,
    /// Last measured centre, camera frame, mm.
    pub position_mm: Point3<f64>,
    /// Smoothed velocity, mm/s.
    pub velocity_mm_s: Vector3<f64>,
    /// Acquisition time of the last detection, s.
    pub last_seen_s: f64,
    /// Consecutive frames without a detection.
    pub missed_frames: u32,
    /// Frames with a detection.
    pub hits: u32,
}

impl Track {
    fn predicted(&self, time_s: f64) -> Point3<f64> {
        let dt = (time_s - self.last_seen_s).clamp(0.0, 0.5);
        self.position_mm + self.velocity_mm_s * dt
    }
}

/// Keeps marker ids over a sequence of frames.
#[derive(Debug, Clone, Default)]
pub struct MarkerTracker {
    params: TrackerParams,
    tracks: Vec<Track>,
    next_id: u32,
}

impl MarkerTracker {
    /// An empty tracker.
    pub fn new(params: TrackerParams) -> Self {
        Self {
            params,
            tracks: Vec::new(),
            next_id: 0,
        }
    }

    /// The live tracks.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// The track with `id`, if alive.
    pub fn track(&self, id: u32) -> Option<&Track> {
        self.tracks.iter().find(|t| t.id == id)
    }

    /// Feeds the detections of a frame taken at `time_s`; returns the id of each detection.
    pub fn update(&mut self, detections: &[Point3<f64>], time_s: f64) -> Vec<u32> {
        let previous: Vec<Point3<f64>> = self.tracks.iter().map(|t| t.position_mm).collect();
        let predicted: Vec<Point3<f64>> = self.tracks.iter().map(|t| t.predicted(time_s)).collect();
        let cost: Vec<Vec<f64>> = predicted
            .iter()
            .map(|p| detections.iter().map(|d| (d - p).norm()).collect())
            .collect();
        let by_track = assign_min_cost(&cost, self.params.gate_mm);
        let mut detection_track: Vec<Option<usize>> = vec![None; detections.len()];
        for (track, detection) in by_track.iter().enumerate() {
            if let Some(d) = detection {
                detection_track[*d] = Some(track);
            }
        }
        // When most markers found no track within the gate, the object jumped: the few gated pairs
        // are coincidences (another marker's old place), so every marker is re-identified rigidly.
        let matched = detection_track.iter().filter(|t| t.is_some()).count();
        let comparable = self.tracks.len().min(detections.len());
        if comparable >= 3 && 2 * matched < comparable {
            detection_track.fill(None);
        }
        let mut jumped = vec![false; self.tracks.len()];
        self.reidentify_rigidly(detections, &mut detection_track, &mut jumped);

        let mut seen = vec![false; self.tracks.len()];
        let mut ids = Vec::with_capacity(detections.len());
        for (d, detection) in detections.iter().enumerate() {
            if let Some(t) = detection_track[d] {
                let smoothing = self.params.velocity_smoothing;
                let track = &mut self.tracks[t];
                let dt = time_s - track.last_seen_s;
                if jumped[t] {
                    track.velocity_mm_s = Vector3::zeros();
                } else if dt > 1e-6 {
                    let measured = (detection - track.position_mm) / dt;
                    track.velocity_mm_s = track.velocity_mm_s * smoothing + measured * (1.0 - smoothing);
                }
                track.position_mm = *detection;
                track.last_seen_s = time_s;
                track.missed_frames = 0;
                track.hits += 1;
                seen[t] = true;
                ids.push(track.id);
            } else {
                let id = self.next_id;
                self.next_id += 1;
                self.tracks.push(Track {
                    id,
                    position_mm: *detection,
                    velocity_mm_s: Vector3::zeros(),
                    last_seen_s: time_s,
                    missed_frames: 0,
                    hits: 1,
                });
                seen.push(true);
                ids.push(id);
            }
        }
        self.carry_unseen(&previous, &seen, &jumped);
        for (track, was_seen) in self.tracks.iter_mut().zip(&seen) {
            if !was_seen {
                track.missed_frames += 1;
            }
        }
        let max_missed = self.params.max_missed_frames;
        self.tracks.retain(|t| t.missed_frames <= max_missed);
        ids
    }

    /// Moves the unseen tracks with the rigid motion of the tracks seen in this frame (from their
    /// `previous` positions), when at least three were seen, smoothly (not re-identified after a
    /// jump), and they agree with one rigid motion within the re-identification tolerance.
    fn carry_unseen(&mut self, previous: &[Point3<f64>], seen: &[bool], jumped: &[bool]) {
        let moved: Vec<usize> = (0..previous.len())
            .filter(|&t| seen[t] && !jumped[t] && self.tracks[t].hits > 1)
            .collect();
        if moved.len() < 3 || moved.len() == previous.len() {
            return;
        }
        let from: Vec<Point3<f64>> = moved.iter().map(|&t| previous[t]).collect();
        let to: Vec<Point3<f64>> = moved.iter().map(|&t| self.tracks[t].position_mm).collect();
        let motion = crate::calibration::rigid::fit_rigid_unchecked(&from, &to);
        let worst = from
            .iter()
            .zip(&to)
            .map(|(a, b)| (motion * a - b).norm())
            .fold(0.0, f64::max);
        if !worst.is_finite() || worst > self.params.rigid_tolerance_mm {
            return;
        }
        for t in 0..previous.len() {
            if !seen[t] {
                let track = &mut self.tracks[t];
                track.position_mm = motion * previous[t];
                track.velocity_mm_s = Vector3::zeros();
            }
        }
    }

    /// Matches unassigned detections to unassigned tracks by the rigid configuration, when at least
    /// three of each are left and exactly one permutation fits.
    fn reidentify_rigidly(
        &self,
        detections: &[Point3<f64>],
        detection_track: &mut [Option<usize>],
        jumped: &mut [bool],
    ) {
        const MAX_MARKERS: usize = 8;
        let free_detections: Vec<usize> = (0..detections.len())
            .filter(|d| detection_track[*d].is_none())
            .collect();
        let free_tracks: Vec<usize> = (0..self.tracks.len())
            .filter(|t| !detection_track.contains(&Some(*t)))
            .collect();
        if free_detections.len() < 3
            || free_tracks.len() < free_detections.len()
            || free_tracks.len() > MAX_MARKERS
        {
            return;
        }
        let mut best: Option<(f64, Vec<usize>)> = None;
        let mut second = f64::INFINITY;
        let mut chosen = Vec::with_capacity(free_detections.len());
        let mut used = vec![false; free_tracks.len()];
        let mut visit = |mapping: &[usize]| {
            let mut sum = 0.0;
            let mut pairs = 0.0;
            for i in 0..mapping.len() {
                for j in i + 1..mapping.len() {
                    let measured = (detections[free_detections[i]] - detections[free_detections[j]]).norm();
                    let remembered = (self.tracks[free_tracks[mapping[i]]].position_mm
                        - self.tracks[free_tracks[mapping[j]]].position_mm)
                        .norm();
                    sum += (measured - remembered).powi(2);
                    pairs += 1.0;
                }
            }
            let rms = (sum / pairs).sqrt();
            match &best {
                Some((b, _)) if rms >= *b => second = second.min(rms),
                _ => {
                    if let Some((b, _)) = &best {
                        second = second.min(*b);
                    }
                    best = Some((rms, mapping.to_vec()));
                }
            }
        };
        permutations(free_detections.len(), &mut used, &mut chosen, &mut visit);
        let tolerance = self.params.rigid_tolerance_mm;
        if let Some((rms, mapping)) = best
            && rms <= tolerance
            && second > 2.0 * tolerance
        {
            for (i, m) in mapping.iter().enumerate() {
                detection_track[free_detections[i]] = Some(free_tracks[*m]);
                jumped[free_tracks[*m]] = true;
            }
        }
    }
}

/// Calls `visit` with every injective map of `length` items into `used.len()` slots.
fn permutations(length: usize, used: &mut [bool], chosen: &mut Vec<usize>, visit: &mut impl FnMut(&[usize])) {
    if chosen.len() == length {
        visit(chosen);
        return;
    }
    for slot in 0..used.len() {
        if !used[slot] {
            used[slot] = true;
            chosen.push(slot);
            permutations(length, used, chosen, visit);
            chosen.pop();
            used[slot] = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn markers() -> Vec<Point3<f64>> {
        vec![
            Point3::new(0.0, 0.0, 700.0),
            Point3::new(180.0, 10.0, 705.0),
            Point3::new(40.0, 60.0, 690.0),
            Point3::new(120.0, -50.0, 710.0),
            Point3::new(90.0, 35.0, 698.0),
        ]
    }

    #[test]
    fn ids_survive_smooth_motion_dropouts_and_a_large_jump() {
        let mut tracker = MarkerTracker::new(TrackerParams::default());
        let base = markers();
        let first = tracker.update(&base, 0.0);
        assert_eq!(first, vec![0, 1, 2, 3, 4]);
        for frame in 1..30 {
            let t = f64::from(frame) / 30.0;
            // 60 mm/s drift, a marker missing every fifth frame, detections shuffled.
            let shift = Vector3::new(60.0 * t, 0.0, 0.0);
            let mut order: Vec<usize> = (0..5).filter(|i| frame % 5 != 0 || *i != 2).collect();
            let length = order.len();
            order.rotate_left(frame as usize % length);
            let detections: Vec<Point3<f64>> = order.iter().map(|i| base[*i] + shift).collect();
            let ids = tracker.update(&detections, t);
            for (k, i) in order.iter().enumerate() {
                assert_eq!(ids[k], *i as u32, "frame {frame}");
            }
        }
        // The patient moves 80 mm and turns 25° between two frames: far beyond the gate.
        let motion = Isometry3::from_parts(
            Translation3::new(80.0, -30.0, 10.0),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.35),
        );
        let moved: Vec<Point3<f64>> = [3, 0, 4, 1, 2]
            .iter()
            .map(|i| motion * (base[*i] + Vector3::new(58.0, 0.0, 0.0)))
            .collect();
        let ids = tracker.update(&moved, 1.0);
        assert_eq!(ids, vec![3, 0, 4, 1, 2]);
        assert_eq!(tracker.tracks().len(), 5, "no spurious tracks");
    }

    #[test]
    fn a_hidden_marker_is_carried_along_and_keeps_its_id() {
        let params = TrackerParams {
            max_missed_frames: u32::MAX,
            ..TrackerParams::default()
        };
        let mut tracker = MarkerTracker::new(params);
        let base = markers();
        assert_eq!(tracker.update(&base, 0.0), vec![0, 1, 2, 3, 4]);
        // Marker 1 is hidden while the object translates 80 mm and turns 20 degrees over 3 s.
        let pose = |u: f64| {
            Isometry3::from_parts(
                Translation3::new(80.0 * u, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.35 * u),
            )
        };
        for frame in 1..=90 {
            let t = f64::from(frame) / 30.0;
            let visible: Vec<Point3<f64>> = [0, 2, 3, 4].iter().map(|i| pose(t / 3.0) * base[*i]).collect();
            assert_eq!(tracker.update(&visible, t), vec![0, 2, 3, 4], "frame {frame}");
        }
        let carried = tracker.track(1).expect("kept").position_mm;
        assert!(
            (carried - pose(1.0) * base[1]).norm() < 0.5,
            "carried {}",
            (carried - pose(1.0) * base[1]).norm()
        );
        // It comes back where the object now holds it: same id, no new track.
        let all: Vec<Point3<f64>> = (0..5).map(|i| pose(1.0) * base[i]).collect();
        assert_eq!(tracker.update(&all, 3.1), vec![0, 1, 2, 3, 4]);
        assert_eq!(tracker.tracks().len(), 5);
    }

    #[test]
    fn ambiguous_configurations_are_not_reidentified() {
        // Four markers on a square: rotations of the square fit equally well.
        let square = [
            Point3::new(0.0, 0.0, 700.0),
            Point3::new(100.0, 0.0, 700.0),
            Point3::new(100.0, 100.0, 700.0),
            Point3::new(0.0, 100.0, 700.0),
        ];
        let mut tracker = MarkerTracker::new(TrackerParams::default());
        tracker.update(&square, 0.0);
        let far: Vec<Point3<f64>> = square.iter().map(|p| p + Vector3::new(300.0, 0.0, 0.0)).collect();
        let ids = tracker.update(&far, 0.1);
        assert!(
            ids.iter().all(|id| *id >= 4),
            "new ids, not a guessed permutation: {ids:?}"
        );
    }
}
