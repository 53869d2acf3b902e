//! Camera folders: RGB-D + IR frames on disk with their times, the camera replaying them, and the writer
//! (and [`LoggingCamera`]) that saves the frames a run polled.
//!
//! ```text
//! camera/
//!   camera.json        the colour camera's intrinsics (`marus plan --intrinsics` format)
//!   times.txt          one line per frame: INDEX TIME_S  (`#` starts a comment)
//!   000000_rgb.png     8-bit RGB
//!   000000_depth.png   16-bit grey, mm, registered to colour, 0 = no reading
//!   000000_ir.png      16-bit grey (8-bit is read too, scaled by 257), registered to colour
//! ```
//! A frame's three files are `marus plan`'s `--rgb`, `--depth` and `--ir`.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::images::RgbdFrame;

use super::{ReplayError, ReplayTimeline, TimedQueue, io_error};
use crate::device::{Clock, DeviceError, RgbdCamera, Stamped};

/// Largest `times.txt` accepted, bytes.
const MAX_TIMES_BYTES: u64 = 64 << 20;
/// Largest frame index (six digits in the file names).
const MAX_FRAME_INDEX: u32 = 999_999;

/// The three files of frame `index` in `dir`.
pub fn frame_paths(dir: &Path, index: u32) -> (PathBuf, PathBuf, PathBuf) {
    (
        dir.join(format!("{index:06}_rgb.png")),
        dir.join(format!("{index:06}_depth.png")),
        dir.join(format!("{index:06}_ir.png")),
    )
}

/// Writes a camera folder.
#[derive(Debug)]
pub struct CameraFolderWriter {
    dir: PathBuf,
    times: BufWriter<File>,
    next_index: u32,
}

impl CameraFolderWriter {
    /// Creates `dir` (and parents), writes `camera.json` and starts `times.txt`.
    pub fn create(dir: &Path, intrinsics: &CameraIntrinsics) -> Result<Self, ReplayError> {
        std::fs::create_dir_all(dir).map_err(io_error(dir))?;
        let camera_json = dir.join("camera.json");
        let text = serde_json::to_string_pretty(intrinsics).map_err(|e| ReplayError::Io {
            path: camera_json.clone(),
            source: std::io::Error::other(e),
        })?;
        std::fs::write(&camera_json, text + "\n").map_err(io_error(&camera_json))?;
        let times_path = dir.join("times.txt");
        let mut times = BufWriter::new(
            OpenOptions::new()
                .create(true)
                .write(true)
                .truncate(true)
                .open(&times_path)
                .map_err(io_error(&times_path))?,
        );
        writeln!(times, "# INDEX TIME_S (system clock of the run, s)").map_err(io_error(&times_path))?;
        times.flush().map_err(io_error(&times_path))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            times,
            next_index: 0,
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Frames written so far.
    pub fn frames(&self) -> u32 {
        self.next_index
    }

    /// Writes one frame (its three PNGs, then its line in `times.txt`, flushed).
    pub fn write(&mut self, frame: &Stamped<RgbdFrame>) -> Result<(), ReplayError> {
        let index = self.next_index;
        if index > MAX_FRAME_INDEX {
            return Err(ReplayError::Empty {
                path: self.dir.clone(),
                what: format!("a camera folder holds at most {} frames", MAX_FRAME_INDEX + 1),
            });
        }
        let (rgb, depth, ir) = frame_paths(&self.dir, index);
        frame.value.save(&rgb, &depth, &ir)?;
        let times_path = self.dir.join("times.txt");
        writeln!(self.times, "{index:06} {}", frame.time_s).map_err(io_error(&times_path))?;
        self.times.flush().map_err(io_error(&times_path))?;
        self.next_index += 1;
        Ok(())
    }
}

/// Reads `times.txt`: `(index, recorded time)` per frame.
fn read_times(path: &Path) -> Result<Vec<(u32, f64)>, ReplayError> {
    let file = File::open(path).map_err(io_error(path))?;
    let mut text = String::new();
    file.take(MAX_TIMES_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(io_error(path))?;
    if text.len() as u64 > MAX_TIMES_BYTES {
        return Err(ReplayError::Line {
            path: path.to_path_buf(),
            line: 0,
            problem: format!("the file is over {MAX_TIMES_BYTES} bytes"),
        });
    }
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let content = line.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let bad = |problem: String| ReplayError::Line {
            path: path.to_path_buf(),
            line: i + 1,
            problem,
        };
        let mut tokens = content.split_ascii_whitespace();
        let (Some(index), Some(time), None) = (tokens.next(), tokens.next(), tokens.next()) else {
            return Err(bad(format!("expected `INDEX TIME_S`, got {content:?}")));
        };
        let index = index
            .parse::<u32>()
            .ok()
            .filter(|i| *i <= MAX_FRAME_INDEX)
            .ok_or_else(|| bad(format!("{index:?} is not a frame index 0..={MAX_FRAME_INDEX}")))?;
        let time = time
            .parse::<f64>()
            .ok()
            .filter(|t| t.is_finite())
            .ok_or_else(|| bad(format!("{time:?} is not a time in seconds")))?;
        out.push((index, time));
    }
    Ok(out)
}

/// An [`RgbdCamera`] replaying a camera folder: a poll hands out the newest frame whose time the clock
/// has reached (older unpolled ones are skipped, as a live camera's would be), loaded then.
pub struct ReplayCamera {
    name: String,
    dir: PathBuf,
    intrinsics: CameraIntrinsics,
    queue: TimedQueue<u32>,
    clock: Arc<dyn Clock>,
}

impl ReplayCamera {
    /// Opens `dir` (checks `camera.json`, `times.txt` and that every frame's three files exist).
    pub fn open(dir: &Path, timeline: ReplayTimeline, clock: Arc<dyn Clock>) -> Result<Self, ReplayError> {
        let intrinsics = CameraIntrinsics::from_json_file(&dir.join("camera.json"))?;
        let times = read_times(&dir.join("times.txt"))?;
        for (index, _) in &times {
            let (rgb, depth, ir) = frame_paths(dir, *index);
            for path in [rgb, depth, ir] {
                if !path.is_file() {
                    return Err(ReplayError::Io {
                        path,
                        source: std::io::Error::new(
                            std::io::ErrorKind::NotFound,
                            "frame listed in times.txt but missing",
                        ),
                    });
                }
            }
        }
        let items = times
            .into_iter()
            .map(|(index, t)| (timeline.to_clock_s(t), index))
            .collect();
        Ok(Self {
            name: format!("replay camera {}", dir.display()),
            dir: dir.to_path_buf(),
            intrinsics,
            queue: TimedQueue::new(items),
            clock,
        })
    }

    /// Frames not handed out (or skipped) yet.
    pub fn remaining(&self) -> usize {
        self.queue.remaining()
    }
}

impl RgbdCamera for ReplayCamera {
    fn name(&self) -> &str {
        &self.name
    }

    fn intrinsics(&mut self) -> Result<CameraIntrinsics, DeviceError> {
        Ok(self.intrinsics.clone())
    }

    fn poll(&mut self) -> Result<Option<Stamped<RgbdFrame>>, DeviceError> {
        let now_s = self.clock.now_s();
        let Some((time_s, index)) = self.queue.take_due(now_s).pop() else {
            return Ok(None);
        };
        let (rgb, depth, ir) = frame_paths(&self.dir, index);
        let size = (self.intrinsics.width, self.intrinsics.height);
        let frame = RgbdFrame::load(&rgb, &depth, &ir, size).map_err(|e| DeviceError::Protocol {
            device: self.name.clone(),
            message: e.to_string(),
        })?;
        Ok(Some(Stamped::new(time_s, frame)))
    }
}

/// An [`RgbdCamera`] that passes the wrapped camera's frames on and saves each into a camera folder
/// (created with the first frame). A frame that cannot be saved is a device error.
pub struct LoggingCamera<'a> {
    inner: &'a mut dyn RgbdCamera,
    dir: PathBuf,
    writer: Option<CameraFolderWriter>,
}

impl<'a> LoggingCamera<'a> {
    /// Wraps `inner`, saving into `dir`.
    pub fn new(inner: &'a mut dyn RgbdCamera, dir: &Path) -> Self {
        Self {
            inner,
            dir: dir.to_path_buf(),
            writer: None,
        }
    }

    /// Frames saved so far.
    pub fn frames_saved(&self) -> u32 {
        self.writer.as_ref().map_or(0, CameraFolderWriter::frames)
    }
}

impl RgbdCamera for LoggingCamera<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn intrinsics(&mut self) -> Result<CameraIntrinsics, DeviceError> {
        self.inner.intrinsics()
    }

    fn poll(&mut self) -> Result<Option<Stamped<RgbdFrame>>, DeviceError> {
        let frame = self.inner.poll()?;
        if let Some(frame) = &frame {
            let failed = |e: ReplayError| DeviceError::Io {
                device: format!("camera folder {}", self.dir.display()),
                source: std::io::Error::other(e.to_string()),
            };
            if self.writer.is_none() {
                let intrinsics = self.inner.intrinsics()?;
                self.writer = Some(CameraFolderWriter::create(&self.dir, &intrinsics).map_err(failed)?);
            }
            if let Some(writer) = self.writer.as_mut() {
                writer.write(frame).map_err(failed)?;
            }
        }
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ReplayClock;
    use image::{Luma, Rgb};
    use marus_pipeline::images::{DepthImage, IrImage};

    fn frame(shade: u8) -> RgbdFrame {
        let mut rgb = image::RgbImage::from_pixel(8, 6, Rgb([shade, 20, 30]));
        rgb.put_pixel(3, 2, Rgb([1, 2, 3]));
        RgbdFrame {
            rgb,
            depth: DepthImage::from_pixel(8, 6, Luma([812 + u16::from(shade)])),
            ir: IrImage::from_pixel(8, 6, Luma([40_000])),
        }
    }

    #[test]
    fn folder_round_trips_and_replays_the_newest_due_frame() {
        let dir = tempfile::tempdir().expect("tempdir");
        let intrinsics = CameraIntrinsics::pinhole(8, 6, 5.0, 5.0, 3.5, 2.5);
        let mut writer = CameraFolderWriter::create(dir.path(), &intrinsics).expect("create");
        for (i, t) in [0.0, 1.0 / 30.0, 0.5].into_iter().enumerate() {
            writer
                .write(&Stamped::new(t, frame(i as u8 * 40)))
                .expect("write");
        }
        let clock = ReplayClock::new();
        let mut camera =
            ReplayCamera::open(dir.path(), ReplayTimeline::as_recorded(), Arc::new(clock.clone()))
                .expect("open");
        assert_eq!(camera.intrinsics().expect("intrinsics"), intrinsics);
        let first = camera.poll().expect("poll").expect("frame at t = 0");
        assert_eq!(first.value.rgb, frame(0).rgb);
        assert_eq!(first.value.depth, frame(0).depth);
        assert_eq!(first.value.ir, frame(0).ir);
        assert!(camera.poll().expect("poll").is_none());
        clock.advance(0.6);
        // Two frames are due: the newest is handed out, the older one skipped.
        let newest = camera.poll().expect("poll").expect("frame");
        assert!((newest.time_s - 0.5).abs() < 1e-12);
        assert_eq!(newest.value.depth, frame(80).depth);
        assert_eq!(camera.remaining(), 0);
    }

    #[test]
    fn missing_frames_and_bad_time_lines_name_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let intrinsics = CameraIntrinsics::pinhole(8, 6, 5.0, 5.0, 3.5, 2.5);
        let mut writer = CameraFolderWriter::create(dir.path(), &intrinsics).expect("create");
        writer.write(&Stamped::new(0.0, frame(0))).expect("write");
        let clock: Arc<dyn Clock> = Arc::new(ReplayClock::new());
        std::fs::remove_file(dir.path().join("000000_ir.png")).expect("remove");
        let message = ReplayCamera::open(dir.path(), ReplayTimeline::as_recorded(), clock.clone())
            .err()
            .expect("missing IR")
            .to_string();
        assert!(message.contains("000000_ir.png"), "{message}");
        std::fs::write(dir.path().join("times.txt"), "000000 soon\n").expect("write");
        let message = ReplayCamera::open(dir.path(), ReplayTimeline::as_recorded(), clock)
            .err()
            .expect("bad time")
            .to_string();
        assert!(
            message.contains("times.txt, line 1") && message.contains("soon"),
            "{message}"
        );
    }
}
