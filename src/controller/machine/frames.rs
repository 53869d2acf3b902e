//! Ultrasound frames: held back, placed at their acquisition time with the pose history, and handed on to be compounded and recorded with the segment correction.

use marus_drivers::recording::{RecordedFrame, SkipReason};
use marus_drivers::{Stamped, UltrasoundFrame};
use marus_engine::{SegmentId, TrackedFrame};
use marus_pipeline::registration::Decision;
use nalgebra::Isometry3;

use super::{ApproachStage, Command, HaltCause, PendingFrame, Phase, SweepController};

impl SweepController {
    pub(super) fn on_ultrasound(
        &mut self,
        frame: Stamped<UltrasoundFrame>,
        now_s: f64,
        out: &mut Vec<Command>,
    ) {
        self.log.frames_received += 1;
        self.last_frame_s = Some(now_s);
        if self.phase == Phase::Halted(HaltCause::UltrasoundSilent) {
            self.resume_after_silence(now_s, out);
        }
        self.probe_from_image = Some(frame.value.probe_from_image);
        let imaging = self.phase == Phase::Sweep;
        self.pending.push_back(PendingFrame {
            frame,
            imaging,
            segment: self.segment,
        });
    }

    /// Frames are back after a silence: re-approach the path before the last imaged place (where the
    /// halt put the breakpoint), in the same segment (the object did not move: the monitor would have
    /// said so, and then its re-registration resumes instead).
    fn resume_after_silence(&mut self, now_s: f64, out: &mut Vec<Command>) {
        let monitor_quiet = self
            .monitor
            .as_ref()
            .is_none_or(|m| matches!(m.state(), marus_pipeline::monitor::MonitorState::Tracking));
        if !monitor_quiet {
            return;
        }
        let Some(path) = &self.path else { return };
        let breakpoint = self
            .log
            .motions
            .last()
            .map_or(self.s_measured_mm, |m| m.breakpoint_mm);
        let s_resume = (breakpoint - self.config.resume_overlap_mm).max(path.start_mm());
        self.log.timeline.push((
            now_s,
            format!("ultrasound frames again: resuming at {s_resume:.1} mm"),
        ));
        self.s_measured_mm = s_resume;
        self.s_command_mm = s_resume;
        self.progress_history.clear();
        self.lift_target = None;
        self.phase = Phase::Approach {
            s_mm: s_resume,
            stage: ApproachStage::Lift,
        };
        self.drive(now_s, out);
    }

    pub(super) fn release_frames(&mut self, now_s: f64, out: &mut Vec<Command>) {
        while self
            .pending
            .front()
            .is_some_and(|p| now_s - p.frame.time_s >= self.config.holdback_s)
        {
            if let Some(pending) = self.pending.pop_front() {
                self.place_frame(pending, out);
            }
        }
    }

    pub(super) fn flush_frames(&mut self, out: &mut Vec<Command>) {
        while let Some(pending) = self.pending.pop_front() {
            self.place_frame(pending, out);
        }
    }

    pub(super) fn force_at(&self, time_s: f64) -> Option<f64> {
        self.forces
            .iter()
            .min_by(|a, b| (a.0 - time_s).abs().total_cmp(&(b.0 - time_s).abs()))
            .filter(|(t, _)| (t - time_s).abs() <= self.config.max_pose_extrapolation_s.max(0.05))
            .map(|(_, f)| *f)
    }

    pub(super) fn place_frame(&mut self, pending: PendingFrame, out: &mut Vec<Command>) {
        let PendingFrame {
            frame,
            imaging,
            segment,
        } = pending;
        let t = frame.time_s;
        let base_from_probe = self.poses.at(t, self.config.max_pose_extrapolation_s);
        let contact_force_n = self.force_at(t);
        let withheld = self.withheld_from_s.is_some_and(|w| t >= w);
        let skipped_because = if !imaging {
            Some(SkipReason::NotSweeping)
        } else if withheld {
            Some(SkipReason::ObjectMoving)
        } else if base_from_probe.is_none() {
            Some(SkipReason::NoPose)
        } else if contact_force_n
            .is_none_or(|f| (f - self.config.contact_force_n).abs() > self.config.contact_band_n)
        {
            Some(SkipReason::NoContact)
        } else {
            None
        };
        let base_from_image = base_from_probe.map(|p| p.to_homogeneous() * frame.value.probe_from_image);
        let correction = self.segment_correction_of(segment);
        let reference_from_image = base_from_image.map(|m| correction.to_homogeneous() * m);
        let compounded = skipped_because.is_none();
        if let (true, Some(base_from_image)) = (compounded, base_from_image) {
            self.log.frames_compounded += 1;
            out.push(Command::Compound(TrackedFrame {
                image: frame.value.image.clone(),
                reference_from_image: base_from_image,
                timestamp_s: t,
                valid: true,
                segment,
            }));
        }
        if let Some(reason) = skipped_because {
            match self.log.frames_skipped.iter_mut().find(|(r, _)| *r == reason) {
                Some(entry) => entry.1 += 1,
                None => self.log.frames_skipped.push((reason, 1)),
            }
        }
        out.push(Command::Record(Box::new(RecordedFrame {
            time_s: t,
            image: frame.value.image,
            probe_from_image: frame.value.probe_from_image,
            base_from_probe,
            reference_from_image,
            segment,
            compounded,
            skip_reason: skipped_because,
            contact_force_n,
        })));
    }

    /// The correction of an earlier or the current segment (corrections never change once set).
    pub fn segment_correction_of(&self, segment: SegmentId) -> Isometry3<f64> {
        let mut motion = Isometry3::identity();
        for record in self
            .log
            .motions
            .iter()
            .filter(|m| m.decision == Some(Decision::Resume))
            .take(segment as usize)
        {
            if let Some(m) = record.after_from_before_base {
                motion = m * motion;
            }
        }
        self.object_from_base * motion.inverse()
    }
}
