//! The ultrasound source of a replay: a recording's frames (read with [`Recording`]), handed out when the
//! clock reaches their times.

use std::sync::Arc;

use super::{ReplayTimeline, TimedQueue};
use crate::device::{Clock, DeviceError, Stamped, UltrasoundFrame, UltrasoundSource};
use crate::recording::Recording;

/// An [`UltrasoundSource`] handing out a recording's frames when the clock reaches their times.
pub struct ReplayUltrasound {
    name: String,
    queue: TimedQueue<UltrasoundFrame>,
    clock: Arc<dyn Clock>,
}

impl ReplayUltrasound {
    /// Plays `recording`'s frames on `clock`, placed by `timeline`. Frames carry `probe_from_image` and no
    /// `reference_from_image` (the pose comes from the robot, as with SUPRA).
    pub fn new(recording: &Recording, timeline: ReplayTimeline, clock: Arc<dyn Clock>) -> Self {
        let items = recording
            .frames
            .iter()
            .map(|f| {
                (
                    timeline.to_clock_s(f.time_s),
                    UltrasoundFrame {
                        image: f.image.clone(),
                        probe_from_image: f.probe_from_image,
                        reference_from_image: None,
                    },
                )
            })
            .collect();
        Self {
            name: format!("replay ultrasound {}", recording.path.display()),
            queue: TimedQueue::new(items),
            clock,
        }
    }

    /// Frames not handed out yet.
    pub fn remaining(&self) -> usize {
        self.queue.remaining()
    }
}

impl UltrasoundSource for ReplayUltrasound {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll(&mut self) -> Result<Vec<Stamped<UltrasoundFrame>>, DeviceError> {
        let now_s = self.clock.now_s();
        Ok(self
            .queue
            .take_due(now_s)
            .into_iter()
            .map(|(t, frame)| Stamped::new(t, frame))
            .collect())
    }
}
