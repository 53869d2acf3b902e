//! JSON-lines files: one JSON value per line, written flushed per record (a run that dies keeps every
//! complete line), read with a cap on the line length so a damaged file cannot make the reader allocate
//! without bound.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{ReplayError, io_error};

/// Longest line accepted, bytes (a marker set of 4096 markers is about 300 kB).
pub(crate) const MAX_LINE_BYTES: u64 = 1 << 20;

/// Reads every line of `path` as a `T`; blank lines are skipped, and a last line cut short (a run killed
/// while writing it) is dropped. Any other bad line is an error naming the file and the line.
pub(crate) fn read_lines<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>, ReplayError> {
    let file = File::open(path).map_err(io_error(path))?;
    let mut reader = BufReader::new(file);
    let mut out = Vec::new();
    let mut buffer = Vec::new();
    for line_number in 1.. {
        buffer.clear();
        let read = (&mut reader)
            .take(MAX_LINE_BYTES + 1)
            .read_until(b'\n', &mut buffer)
            .map_err(io_error(path))?;
        if read == 0 {
            break;
        }
        let line_error = |problem: String| ReplayError::Line {
            path: path.to_path_buf(),
            line: line_number,
            problem,
        };
        let complete = buffer.last() == Some(&b'\n');
        if !complete && buffer.len() as u64 > MAX_LINE_BYTES {
            return Err(line_error(format!("longer than {MAX_LINE_BYTES} bytes")));
        }
        let text = std::str::from_utf8(&buffer).map_err(|e| line_error(e.to_string()))?;
        if text.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<T>(text) {
            Ok(value) => out.push(value),
            Err(_) if !complete => break,
            Err(e) => return Err(line_error(e.to_string())),
        }
    }
    Ok(out)
}

/// Appends JSON lines to a file, flushed after each.
#[derive(Debug)]
pub(crate) struct LineWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl LineWriter {
    /// Creates (truncates) `path`.
    pub(crate) fn create(path: &Path) -> Result<Self, ReplayError> {
        let file = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(true)
            .open(path)
            .map_err(io_error(path))?;
        Ok(Self {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
        })
    }

    /// The file written.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one record and flushes it.
    pub(crate) fn write<T: Serialize>(&mut self, record: &T) -> Result<(), ReplayError> {
        let text = serde_json::to_string(record).map_err(|e| ReplayError::Io {
            path: self.path.clone(),
            source: std::io::Error::other(e),
        })?;
        writeln!(self.out, "{text}").map_err(io_error(&self.path))?;
        self.out.flush().map_err(io_error(&self.path))
    }
}
