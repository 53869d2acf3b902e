//! Replay: the four device roles played back from what a sweep left, so any sweep can be re-run offline
//! through the controller, and the loggers that write those files while a sweep runs.
//!
//! ```text
//!   a sweep's output folder                         replay device (role trait)
//!   recording.igs.mha  (RecordingWriter: frames, ProbeToBase, ...)     -> ReplayUltrasound (UltrasoundSource)
//!   robot.jsonl        (LoggingRobot: every state seen, every command) -> ReplayRobot (RobotArm)
//!        or the recording's ProbeToBase + ContactForceN at the frame times -> ReplayRobot::from_recording
//!   markers.jsonl      (LoggingMarkers: every marker set)               -> ReplayMarkers (MarkerSource)
//!   camera/            (LoggingCamera: every frame polled)              -> ReplayCamera (RgbdCamera)
//! ```
//!
//! # Files
//! - `recording.igs.mha`: the sweep recording; its format, writer, reader and recovery are [`crate::recording`].
//! - `robot.jsonl`, `markers.jsonl`: JSON lines, one record per line; see [`robot`] and [`markers`].
//! - `camera/`: `camera.json` (the intrinsics, as `marus plan --intrinsics` reads them), `times.txt` (one
//!   line `INDEX TIME_S` per frame) and per frame `NNNNNN_rgb.png` (8-bit RGB), `NNNNNN_depth.png`
//!   (16-bit, mm, registered to colour), `NNNNNN_ir.png` (16-bit); see [`camera`].
//!
//! # Time
//! Every recorded time is a system-clock time of the run that wrote it. A replay device hands out a
//! record once the clock it is given has reached `recorded time + offset_s` ([`ReplayTimeline`]), stamped
//! with that clock time. Offset 0 replays at the recorded times (a run that starts its clock at 0, as
//! `marus sweep` does, sees every message when the original run did); [`ReplayTimeline::starting_at`]
//! moves the first record to a given clock time. On a [`ReplayClock`] the replay runs as fast as the
//! CPU allows; on the [`SystemClock`](crate::SystemClock) in real time.

pub mod camera;
mod clock;
mod jsonl;
pub mod markers;
pub mod robot;
mod ultrasound;

use std::path::PathBuf;

pub use camera::{CameraFolderWriter, LoggingCamera, ReplayCamera};
pub use clock::{ReplayClock, ReplayTimeline};
pub use markers::{LoggingMarkers, MarkerLogWriter, ReplayMarkers, read_marker_log};
pub use robot::{LoggingRobot, ReplayRobot, RobotLogEntry, RobotLogWriter, read_robot_log};
pub use ultrasound::ReplayUltrasound;

/// What [`ReplayUltrasound`] and [`ReplayRobot::from_recording`] replay.
pub use crate::recording::Recording;

/// Why a log, a camera folder or a recording's poses cannot be replayed (or a log written).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// A line of a JSON-lines log (or of `times.txt`) is malformed.
    #[error("{path}, line {line}: {problem}")]
    Line {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        problem: String,
    },
    /// A camera image is missing, unreadable or of the wrong size or kind.
    #[error(transparent)]
    Image(#[from] marus_pipeline::images::ImageLoadError),
    /// `camera.json` is unusable.
    #[error(transparent)]
    Intrinsics(#[from] marus_pipeline::camera::CameraError),
    /// Nothing to replay.
    #[error("{path}: {what}")]
    Empty {
        /// The file or folder.
        path: PathBuf,
        /// What is missing.
        what: String,
    },
}

pub(crate) fn io_error(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Records with their clock times, handed out once the clock reaches them (the replay sources' queue).
#[derive(Debug, Clone)]
pub(crate) struct TimedQueue<T> {
    items: std::collections::VecDeque<(f64, T)>,
}

impl<T> TimedQueue<T> {
    /// `items` in any order; they are sorted by time (stable, so equal times keep their order).
    pub(crate) fn new(mut items: Vec<(f64, T)>) -> Self {
        items.sort_by(|a, b| a.0.total_cmp(&b.0));
        Self { items: items.into() }
    }

    /// Every item due at `now_s` not handed out yet, oldest first.
    pub(crate) fn take_due(&mut self, now_s: f64) -> Vec<(f64, T)> {
        let due = self.items.partition_point(|(t, _)| *t <= now_s);
        self.items.drain(..due).collect()
    }

    /// Items not handed out yet.
    pub(crate) fn remaining(&self) -> usize {
        self.items.len()
    }
}
