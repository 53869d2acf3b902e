//! The marker log, `markers.jsonl`, and the marker source replaying it.
//!
//! One marker set per line, camera frame, mm; `ids` only when the source tracks identities (`null` for a
//! marker without one):
//! ```text
//! {"time_s":1.2,"markers":[[12.5,-40.1,812.0],[...]]}
//! {"time_s":1.233,"markers":[[...],[...]],"ids":[0,3]}
//! ```
//! [`LoggingMarkers`] writes every set the wrapped source hands out; [`ReplayMarkers`] hands each set out
//! again once the clock reaches its time.

use std::path::Path;
use std::sync::Arc;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use super::jsonl::{LineWriter, read_lines};
use super::{ReplayError, ReplayTimeline, TimedQueue};
use crate::device::{Clock, DeviceError, MarkerObservation, MarkerSource, Stamped};

/// Most markers accepted in one set of a log.
pub const MAX_MARKERS_PER_SET: usize = 4096;

/// One line of `markers.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerSetRecord {
    /// Acquisition time, s.
    pub time_s: f64,
    /// Sphere centres, camera frame, mm.
    pub markers: Vec<[f64; 3]>,
    /// Per-marker ids, when the source gives any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ids: Option<Vec<Option<u32>>>,
}

impl MarkerSetRecord {
    /// The line of a set.
    pub fn of(set: &Stamped<Vec<MarkerObservation>>) -> Self {
        let any_id = set.value.iter().any(|m| m.id.is_some());
        Self {
            time_s: set.time_s,
            markers: set
                .value
                .iter()
                .map(|m| {
                    let p = m.position_camera_mm;
                    [p.x, p.y, p.z]
                })
                .collect(),
            ids: any_id.then(|| set.value.iter().map(|m| m.id).collect()),
        }
    }

    fn set(&self) -> Result<Stamped<Vec<MarkerObservation>>, String> {
        if !self.time_s.is_finite() {
            return Err("`time_s` is not a finite number".into());
        }
        if self.markers.len() > MAX_MARKERS_PER_SET {
            return Err(format!(
                "{} markers in one set (at most {MAX_MARKERS_PER_SET})",
                self.markers.len()
            ));
        }
        if let Some(ids) = &self.ids
            && ids.len() != self.markers.len()
        {
            return Err(format!(
                "`ids` has {} entries for {} markers",
                ids.len(),
                self.markers.len()
            ));
        }
        if self.markers.iter().flatten().any(|v| !v.is_finite()) {
            return Err("a marker position is not finite".into());
        }
        let observations = self
            .markers
            .iter()
            .enumerate()
            .map(|(i, p)| MarkerObservation {
                id: self.ids.as_ref().and_then(|ids| ids[i]),
                position_camera_mm: Point3::new(p[0], p[1], p[2]),
            })
            .collect();
        Ok(Stamped::new(self.time_s, observations))
    }
}

/// Reads `markers.jsonl` (recorded times, not shifted).
pub fn read_marker_log(path: &Path) -> Result<Vec<Stamped<Vec<MarkerObservation>>>, ReplayError> {
    let records: Vec<MarkerSetRecord> = read_lines(path)?;
    records
        .iter()
        .enumerate()
        .map(|(i, r)| {
            r.set().map_err(|problem| ReplayError::Line {
                path: path.to_path_buf(),
                line: i + 1,
                problem,
            })
        })
        .collect()
}

/// Writes `markers.jsonl` (flushed per set).
#[derive(Debug)]
pub struct MarkerLogWriter {
    out: LineWriter,
}

impl MarkerLogWriter {
    /// Creates (truncates) the log.
    pub fn create(path: &Path) -> Result<Self, ReplayError> {
        Ok(Self {
            out: LineWriter::create(path)?,
        })
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        self.out.path()
    }

    /// Writes one set.
    pub fn write(&mut self, set: &Stamped<Vec<MarkerObservation>>) -> Result<(), ReplayError> {
        self.out.write(&MarkerSetRecord::of(set))
    }
}

/// A [`MarkerSource`] that passes the wrapped source's sets on and writes each to the marker log. A log
/// that cannot be written is a device error.
pub struct LoggingMarkers<'a> {
    inner: &'a mut dyn MarkerSource,
    log: MarkerLogWriter,
}

impl<'a> LoggingMarkers<'a> {
    /// Wraps `inner`, writing to `log`.
    pub fn new(inner: &'a mut dyn MarkerSource, log: MarkerLogWriter) -> Self {
        Self { inner, log }
    }
}

impl MarkerSource for LoggingMarkers<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn poll(&mut self) -> Result<Vec<Stamped<Vec<MarkerObservation>>>, DeviceError> {
        let sets = self.inner.poll()?;
        for set in &sets {
            self.log.write(set).map_err(|e| DeviceError::Io {
                device: self.inner.name().to_string(),
                source: std::io::Error::other(e.to_string()),
            })?;
        }
        Ok(sets)
    }
}

/// A [`MarkerSource`] replaying a marker log on a clock.
pub struct ReplayMarkers {
    name: String,
    queue: TimedQueue<Vec<MarkerObservation>>,
    clock: Arc<dyn Clock>,
}

impl ReplayMarkers {
    /// Replays `path` on `clock`, placed by `timeline`.
    pub fn open(path: &Path, timeline: ReplayTimeline, clock: Arc<dyn Clock>) -> Result<Self, ReplayError> {
        let sets = read_marker_log(path)?;
        Ok(Self::from_sets(
            format!("replay markers {}", path.display()),
            sets,
            timeline,
            clock,
        ))
    }

    /// Replays sets taken at recorded times.
    pub fn from_sets(
        name: String,
        sets: Vec<Stamped<Vec<MarkerObservation>>>,
        timeline: ReplayTimeline,
        clock: Arc<dyn Clock>,
    ) -> Self {
        let items = sets
            .into_iter()
            .map(|s| (timeline.to_clock_s(s.time_s), s.value))
            .collect();
        Self {
            name,
            queue: TimedQueue::new(items),
            clock,
        }
    }

    /// Sets not handed out yet.
    pub fn remaining(&self) -> usize {
        self.queue.remaining()
    }
}

impl MarkerSource for ReplayMarkers {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll(&mut self) -> Result<Vec<Stamped<Vec<MarkerObservation>>>, DeviceError> {
        let now_s = self.clock.now_s();
        Ok(self
            .queue
            .take_due(now_s)
            .into_iter()
            .map(|(t, set)| Stamped::new(t, set))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ReplayClock;

    #[test]
    fn sets_round_trip_bit_for_bit_and_come_when_due() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("markers.jsonl");
        let sets = vec![
            Stamped::new(
                0.1,
                vec![MarkerObservation {
                    id: None,
                    position_camera_mm: Point3::new(0.1 + 0.2, -40.123_456_789_012_3, 812.000_000_000_1),
                }],
            ),
            Stamped::new(
                1.0 / 3.0,
                vec![
                    MarkerObservation {
                        id: Some(4),
                        position_camera_mm: Point3::new(1.0, 2.0, 3.0),
                    },
                    MarkerObservation {
                        id: None,
                        position_camera_mm: Point3::new(f64::MIN_POSITIVE, 1e300, -0.0),
                    },
                ],
            ),
        ];
        let mut writer = MarkerLogWriter::create(&path).expect("create");
        for s in &sets {
            writer.write(s).expect("write");
        }
        assert_eq!(read_marker_log(&path).expect("read"), sets);

        let clock = ReplayClock::new();
        let mut replay =
            ReplayMarkers::open(&path, ReplayTimeline::with_offset(1.0), Arc::new(clock.clone()))
                .expect("open");
        clock.advance(1.05);
        assert!(replay.poll().expect("poll").is_empty());
        clock.advance(0.1);
        let first = replay.poll().expect("poll");
        assert_eq!(first.len(), 1);
        assert!((first[0].time_s - 1.1).abs() < 1e-12);
        clock.advance(1.0);
        assert_eq!(replay.poll().expect("poll").len(), 1);
        assert_eq!(replay.remaining(), 0);
    }

    #[test]
    fn bad_lines_name_the_file_and_line() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("markers.jsonl");
        std::fs::write(
            &path,
            "{\"time_s\":0.0,\"markers\":[[1,2,3]]}\n{\"time_s\":0.1,\"markers\":[[1,2,3]],\"ids\":[1,2]}\n",
        )
        .expect("write");
        let message = read_marker_log(&path).expect_err("ids mismatch").to_string();
        assert!(
            message.contains("markers.jsonl, line 2") && message.contains("`ids`"),
            "{message}"
        );
        std::fs::write(&path, "{\"time_s\":0.0,\"markers\":[[1,2,3]],\"colour\":1}\n").expect("write");
        let message = read_marker_log(&path).expect_err("unknown key").to_string();
        assert!(
            message.contains("line 1") && message.contains("colour"),
            "{message}"
        );
        // A last line cut short (a run killed while writing) is dropped, the rest kept.
        std::fs::write(
            &path,
            "{\"time_s\":0.0,\"markers\":[[1,2,3]]}\n{\"time_s\":0.1,\"mar",
        )
        .expect("write");
        assert_eq!(read_marker_log(&path).expect("read").len(), 1);
    }
}
