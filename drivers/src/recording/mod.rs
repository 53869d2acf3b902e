//! The sweep recording, `recording.igs.mha`, in one place: its field names ([`names`]), its frame
//! ([`RecordedFrame`], [`SkipReason`]), the writer with its crash journal ([`RecordingWriter`]), the
//! reader ([`Recording`]) and the recovery of a journal a dead run left ([`recover`]).
//!
//! ```text
//!   controller --RecordedFrame--> RecordingWriter::record --> DIR/recording.partial/ (pixels.u8, frames.jsonl,
//!                                       |                     flushed per frame)
//!                                       finish (or drop) --> DIR/recording.igs.mha (PLUS sequence metafile)
//!   DIR/recording.partial/ --recover--> DIR/recording.igs.mha
//!   DIR/recording.igs.mha --Recording::read--> Vec<RecordedFrame> --> replay, marus compound, PLUS
//! ```
//!
//! The format knows nothing of the controller: the controller hands over a [`RecordedFrame`], and a
//! frame's [`SkipReason`] is written and read back by its name.

mod frame;
mod journal;
pub mod names;
mod reader;
mod recovery;
#[cfg(test)]
mod tests;
mod writer;

use std::path::PathBuf;

pub use frame::{RecordedFrame, SkipReason};
pub use journal::partial_dir_for;
pub use reader::{Recording, rigid_from_matrix};
pub use recovery::recover;
pub use writer::RecordingWriter;

/// Why a recording could not be written, recovered or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A file could not be written or read.
    #[error("recording {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The engine's sequence writer or reader refused the recording.
    #[error(transparent)]
    Sequence(Box<marus_engine::io::IoError>),
    /// Frames of different sizes cannot go in one sequence.
    #[error("frame {index} is {width}x{height} but the recording is {expected_width}x{expected_height}")]
    SizeChanged {
        /// The frame.
        index: usize,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The recording's width.
        expected_width: u32,
        /// The recording's height.
        expected_height: u32,
    },
    /// The journal of a partial recording is damaged.
    #[error("partial recording {path}, line {line}: {problem}")]
    Journal {
        /// The journal file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        problem: String,
    },
    /// A frame of a recording read back lacks a field, or holds a bad value.
    #[error("{path}, frame {frame}: `{field}` {problem}")]
    Frame {
        /// The recording.
        path: PathBuf,
        /// 0-based frame index.
        frame: usize,
        /// The per-frame field (PLUS name).
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// There is no frame to write, recover or read.
    #[error("{path}: the recording has no frames")]
    Empty {
        /// The recording, or the journal folder.
        path: PathBuf,
    },
}

impl From<marus_engine::io::IoError> for RecordingError {
    fn from(e: marus_engine::io::IoError) -> Self {
        Self::Sequence(Box::new(e))
    }
}

fn io_error(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> RecordingError + '_ {
    move |source| RecordingError::Io {
        path: path.to_path_buf(),
        source,
    }
}
