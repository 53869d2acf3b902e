//! Rebuilding a recording from the journal a dead run left: every frame whose journal line and pixels
//! were both written completely is kept.

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use marus_engine::GrayImage;
use marus_engine::io::{Sequence, write_sequence};

use super::journal::{FRAMES_FILE, JournalEntry, PIXELS_FILE};
use super::{RecordingError, io_error};

/// Rebuilds the recording `output` from the journal in `partial_dir` (see
/// [`partial_dir_for`](super::partial_dir_for)); returns the frames written. The journal is left in place.
pub fn recover(partial_dir: &Path, output: &Path) -> Result<usize, RecordingError> {
    let journal_path = partial_dir.join(FRAMES_FILE);
    let pixels_path = partial_dir.join(PIXELS_FILE);
    let mut journal = BufReader::new(File::open(&journal_path).map_err(io_error(&journal_path))?);
    let mut pixels = BufReader::new(File::open(&pixels_path).map_err(io_error(&pixels_path))?);
    let mut sequence: Option<Sequence> = None;
    let mut line = String::new();
    for number in 1.. {
        line.clear();
        if journal.read_line(&mut line).map_err(io_error(&journal_path))? == 0 {
            break;
        }
        let journal_error = |problem: String| RecordingError::Journal {
            path: journal_path.clone(),
            line: number,
            problem,
        };
        // Only the last line of a killed run can lack its newline: a cut-short entry there is dropped,
        // anywhere else a bad entry means a damaged journal.
        let complete = line.ends_with('\n');
        let entry: JournalEntry = match serde_json::from_str(&line) {
            Ok(entry) => entry,
            Err(_) if !complete || line.trim().is_empty() => break,
            Err(e) => return Err(journal_error(e.to_string())),
        };
        if let Some(problem) = entry.problem() {
            return Err(journal_error(problem));
        }
        let mut buffer = vec![0u8; entry.width as usize * entry.height as usize];
        match pixels.read_exact(&mut buffer) {
            Ok(()) => {}
            // The pixels of the last frame were not all written.
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(io_error(&pixels_path)(e)),
        }
        let image =
            GrayImage::new(entry.width, entry.height, buffer).map_err(|e| journal_error(e.to_string()))?;
        let sequence = sequence.get_or_insert_with(|| Sequence::new([entry.width, entry.height]));
        if [entry.width, entry.height] != sequence.image_size {
            return Err(journal_error(
                "frame size changed within the recording".to_string(),
            ));
        }
        sequence.frames.push(entry.sequence_frame(image));
    }
    let sequence = sequence.ok_or_else(|| RecordingError::Empty {
        path: partial_dir.to_path_buf(),
    })?;
    write_sequence(output, &sequence, true)?;
    Ok(sequence.frames.len())
}
