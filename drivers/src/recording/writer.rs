//! Writing a recording: every frame goes to the journal (flushed) as it comes, the sequence is written
//! once at the end, by [`RecordingWriter::finish`] or, when a run fails midway, on drop.

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use marus_engine::io::{Sequence, write_sequence};

use super::journal::{FRAMES_FILE, JournalEntry, PIXELS_FILE, partial_dir_for};
use super::{RecordedFrame, RecordingError, io_error};

/// Writes a recording; see the [module documentation](super).
#[derive(Debug)]
pub struct RecordingWriter {
    partial_dir: PathBuf,
    output: PathBuf,
    pixels: BufWriter<File>,
    journal: BufWriter<File>,
    sequence: Option<Sequence>,
    finished: bool,
}

impl RecordingWriter {
    /// Starts a recording that will be finished as `output` (e.g. `DIR/recording.igs.mha`); the journal goes
    /// to [`partial_dir_for(output)`](partial_dir_for).
    pub fn create(output: &Path) -> Result<Self, RecordingError> {
        let partial_dir = partial_dir_for(output);
        fs::create_dir_all(&partial_dir).map_err(io_error(&partial_dir))?;
        let open = |name: &str| {
            let path = partial_dir.join(name);
            OpenOptions::new()
                .create(true)
                .write(true)
                .truncate(true)
                .open(&path)
                .map_err(io_error(&path))
        };
        Ok(Self {
            pixels: BufWriter::new(open(PIXELS_FILE)?),
            journal: BufWriter::new(open(FRAMES_FILE)?),
            partial_dir,
            output: output.to_path_buf(),
            sequence: None,
            finished: false,
        })
    }

    /// Frames recorded so far.
    pub fn frames(&self) -> usize {
        self.sequence.as_ref().map_or(0, |s| s.frames.len())
    }

    /// Appends one frame to the journal (flushed) and to the in-memory sequence.
    pub fn record(&mut self, frame: &RecordedFrame) -> Result<(), RecordingError> {
        let image = &frame.image;
        let index = self.frames();
        let sequence = self
            .sequence
            .get_or_insert_with(|| Sequence::new([image.width(), image.height()]));
        if [image.width(), image.height()] != sequence.image_size {
            return Err(RecordingError::SizeChanged {
                index,
                width: image.width(),
                height: image.height(),
                expected_width: sequence.image_size[0],
                expected_height: sequence.image_size[1],
            });
        }
        let entry = JournalEntry::of(frame);
        let pixels_path = self.partial_dir.join(PIXELS_FILE);
        self.pixels
            .write_all(image.pixels())
            .map_err(io_error(&pixels_path))?;
        self.pixels.flush().map_err(io_error(&pixels_path))?;
        let journal_path = self.partial_dir.join(FRAMES_FILE);
        let line = serde_json::to_string(&entry).map_err(|e| RecordingError::Journal {
            path: journal_path.clone(),
            line: index + 1,
            problem: e.to_string(),
        })?;
        writeln!(self.journal, "{line}").map_err(io_error(&journal_path))?;
        self.journal.flush().map_err(io_error(&journal_path))?;
        sequence.frames.push(entry.sequence_frame(image.clone()));
        Ok(())
    }

    /// Writes the sequence and removes the journal. Returns the number of frames written.
    pub fn finish(mut self) -> Result<usize, RecordingError> {
        self.finish_in_place()
    }

    fn finish_in_place(&mut self) -> Result<usize, RecordingError> {
        self.finished = true;
        let sequence = self.sequence.take().ok_or_else(|| RecordingError::Empty {
            path: self.output.clone(),
        })?;
        write_sequence(&self.output, &sequence, true)?;
        fs::remove_dir_all(&self.partial_dir).map_err(io_error(&self.partial_dir))?;
        Ok(sequence.frames.len())
    }
}

impl Drop for RecordingWriter {
    /// A run that fails midway still leaves a finished recording (the journal stays if even that fails).
    fn drop(&mut self) {
        if !self.finished && self.sequence.is_some() {
            let _ = self.finish_in_place();
        }
    }
}
