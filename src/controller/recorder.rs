//! The sweep recording: every B-mode frame with its poses, written so that nothing is lost when a run
//! fails midway, and finished as a PLUS sequence (`recording.igs.mha`) that `marus compound` and PLUS read.
//!
//! While recording, each frame's pixels are appended to `recording.partial/pixels.u8` and its fields to
//! `recording.partial/frames.jsonl`, both flushed per frame. [`Recorder::finish`] writes the `.igs.mha`
//! and removes the partial folder; if the process dies first, [`recover`] rebuilds the sequence from it.
//!
//! Per-frame fields (PLUS names; PLUS `AToB` = marus `b_from_a`):
//! - `ImageToReferenceTransform`: `reference_from_image` with the segment correction applied (object frame
//!   at the start of the sweep); status OK only for frames that were compounded;
//! - `ProbeToBaseTransform`: the raw robot pose `base_from_probe` at the frame's time;
//! - `ImageToProbeTransform`: the probe calibration `probe_from_image`;
//! - `Timestamp`, `ImageStatus`, and custom `SegmentId`, `Compounded`, `SkipReason`, `ContactForceN`.

use std::fs::{self, File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use marus_drivers::replay::recording::names::{
    COMPOUNDED, CONTACT_FORCE_N, IMAGE_TO_PROBE, IMAGE_TO_REFERENCE, PROBE_TO_BASE, SEGMENT_ID, SKIP_REASON,
};
use marus_engine::GrayImage;
use marus_engine::io::{IoError, NamedTransform, Sequence, SequenceFrame, ToolStatus, write_sequence};
use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

use super::machine::{FrameRecord, SkipReason};

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A file could not be written or read.
    #[error("recording {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The sequence writer refused the recording.
    #[error(transparent)]
    Sequence(Box<IoError>),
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
    /// There is nothing to write.
    #[error("the recording has no frames")]
    Empty,
}

impl From<IoError> for RecordError {
    fn from(e: IoError) -> Self {
        Self::Sequence(Box::new(e))
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// One journal line: everything of a frame except its pixels.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct JournalEntry {
    width: u32,
    height: u32,
    timestamp_s: f64,
    segment: u32,
    compounded: bool,
    skip_reason: Option<String>,
    contact_force_n: Option<f64>,
    reference_from_image: Option<[f64; 16]>,
    base_from_probe: Option<[f64; 16]>,
    probe_from_image: [f64; 16],
}

fn row_major(m: &Matrix4<f64>) -> [f64; 16] {
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

fn from_row_major(v: &[f64; 16]) -> Matrix4<f64> {
    Matrix4::from_row_slice(v)
}

fn skip_reason_name(reason: SkipReason) -> &'static str {
    match reason {
        SkipReason::NotSweeping => "NotSweeping",
        SkipReason::ObjectMoving => "ObjectMoving",
        SkipReason::NoPose => "NoPose",
        SkipReason::NoContact => "NoContact",
    }
}

/// Records a sweep; see the module documentation.
#[derive(Debug)]
pub struct Recorder {
    partial_dir: PathBuf,
    output: PathBuf,
    pixels: BufWriter<File>,
    journal: BufWriter<File>,
    sequence: Option<Sequence>,
    finished: bool,
}

impl Recorder {
    /// Starts a recording that will be finished as `output` (e.g. `DIR/recording.igs.mha`); the journal goes
    /// to `DIR/recording.partial/`.
    pub fn create(output: &Path) -> Result<Self, RecordError> {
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
            pixels: BufWriter::new(open("pixels.u8")?),
            journal: BufWriter::new(open("frames.jsonl")?),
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
    pub fn record(&mut self, recorded: &FrameRecord) -> Result<(), RecordError> {
        let image = &recorded.frame.value.image;
        let index = self.frames();
        let sequence = self
            .sequence
            .get_or_insert_with(|| Sequence::new([image.width(), image.height()]));
        if [image.width(), image.height()] != sequence.image_size {
            return Err(RecordError::SizeChanged {
                index,
                width: image.width(),
                height: image.height(),
                expected_width: sequence.image_size[0],
                expected_height: sequence.image_size[1],
            });
        }
        let entry = JournalEntry {
            width: image.width(),
            height: image.height(),
            timestamp_s: recorded.frame.time_s,
            segment: recorded.segment,
            compounded: recorded.compounded,
            skip_reason: recorded.skipped_because.map(|r| skip_reason_name(r).to_string()),
            contact_force_n: recorded.contact_force_n,
            reference_from_image: recorded.reference_from_image.as_ref().map(row_major),
            base_from_probe: recorded
                .base_from_probe
                .as_ref()
                .map(|p| row_major(&p.to_homogeneous())),
            probe_from_image: row_major(&recorded.frame.value.probe_from_image),
        };
        let pixels_path = self.partial_dir.join("pixels.u8");
        self.pixels
            .write_all(image.pixels())
            .map_err(io_error(&pixels_path))?;
        self.pixels.flush().map_err(io_error(&pixels_path))?;
        let journal_path = self.partial_dir.join("frames.jsonl");
        let line = serde_json::to_string(&entry).map_err(|e| RecordError::Journal {
            path: journal_path.clone(),
            line: index + 1,
            problem: e.to_string(),
        })?;
        writeln!(self.journal, "{line}").map_err(io_error(&journal_path))?;
        self.journal.flush().map_err(io_error(&journal_path))?;
        sequence.frames.push(sequence_frame(&entry, image.clone()));
        Ok(())
    }

    /// Writes the `.igs.mha` and removes the journal. Returns the number of frames written.
    pub fn finish(mut self) -> Result<usize, RecordError> {
        self.finish_in_place()
    }

    fn finish_in_place(&mut self) -> Result<usize, RecordError> {
        self.finished = true;
        let sequence = self.sequence.take().ok_or(RecordError::Empty)?;
        write_sequence(&self.output, &sequence, true)?;
        fs::remove_dir_all(&self.partial_dir).map_err(io_error(&self.partial_dir))?;
        Ok(sequence.frames.len())
    }
}

impl Drop for Recorder {
    /// A run that fails midway still leaves a finished recording (the journal stays if even that fails).
    fn drop(&mut self) {
        if !self.finished && self.sequence.is_some() {
            let _ = self.finish_in_place();
        }
    }
}

fn partial_dir_for(output: &Path) -> PathBuf {
    let name = output.file_name().and_then(|n| n.to_str()).unwrap_or("recording");
    let stem = name.split('.').next().unwrap_or(name);
    output.with_file_name(format!("{stem}.partial"))
}

fn sequence_frame(entry: &JournalEntry, image: GrayImage) -> SequenceFrame {
    let transform = |name: &str, m: Matrix4<f64>, ok: bool| {
        NamedTransform::new(name, m, if ok { ToolStatus::Ok } else { ToolStatus::Invalid })
            .expect("the recorder's transform names are valid PLUS names")
    };
    let reference = entry.reference_from_image.as_ref().map(from_row_major);
    let probe = entry.base_from_probe.as_ref().map(from_row_major);
    let mut frame = SequenceFrame::new(Some(image), Some(entry.timestamp_s))
        .with_transform(transform(
            IMAGE_TO_REFERENCE,
            reference.unwrap_or_else(Matrix4::identity),
            entry.compounded && reference.is_some(),
        ))
        .with_transform(transform(
            PROBE_TO_BASE,
            probe.unwrap_or_else(Matrix4::identity),
            probe.is_some(),
        ))
        .with_transform(transform(
            IMAGE_TO_PROBE,
            from_row_major(&entry.probe_from_image),
            true,
        ))
        .with_field(SEGMENT_ID, &entry.segment.to_string())
        .with_field(COMPOUNDED, if entry.compounded { "1" } else { "0" });
    if let Some(reason) = &entry.skip_reason {
        frame = frame.with_field(SKIP_REASON, reason);
    }
    if let Some(force) = entry.contact_force_n {
        frame = frame.with_field(CONTACT_FORCE_N, &format!("{force:.3}"));
    }
    frame
}

/// Rebuilds `recording.igs.mha` from the journal a failed run left in `partial_dir`; returns the frames written.
pub fn recover(partial_dir: &Path, output: &Path) -> Result<usize, RecordError> {
    let journal_path = partial_dir.join("frames.jsonl");
    let pixels_path = partial_dir.join("pixels.u8");
    let journal = BufReader::new(File::open(&journal_path).map_err(io_error(&journal_path))?);
    let mut pixels = BufReader::new(File::open(&pixels_path).map_err(io_error(&pixels_path))?);
    let mut sequence: Option<Sequence> = None;
    for (i, line) in journal.lines().enumerate() {
        let line = line.map_err(io_error(&journal_path))?;
        let journal_error = |problem: String| RecordError::Journal {
            path: journal_path.clone(),
            line: i + 1,
            problem,
        };
        let entry: JournalEntry = match serde_json::from_str(&line) {
            Ok(entry) => entry,
            // The last line of a killed run may be cut short: everything before it is kept.
            Err(_) if line.trim().is_empty() => break,
            Err(e) => return Err(journal_error(e.to_string())),
        };
        let size = entry.width as usize * entry.height as usize;
        if size == 0 || size > (64 << 20) {
            return Err(journal_error(format!(
                "implausible frame size {}x{}",
                entry.width, entry.height
            )));
        }
        let mut buffer = vec![0u8; size];
        if pixels.read_exact(&mut buffer).is_err() {
            break; // pixels of the last frame were not all written
        }
        let image =
            GrayImage::new(entry.width, entry.height, buffer).map_err(|e| journal_error(e.to_string()))?;
        let sequence = sequence.get_or_insert_with(|| Sequence::new([entry.width, entry.height]));
        if [entry.width, entry.height] != sequence.image_size {
            return Err(journal_error(
                "frame size changed within the recording".to_string(),
            ));
        }
        sequence.frames.push(sequence_frame(&entry, image));
    }
    let sequence = sequence.ok_or(RecordError::Empty)?;
    write_sequence(output, &sequence, true)?;
    Ok(sequence.frames.len())
}
