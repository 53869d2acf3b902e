//! The compounding side of `marus live`: frames go into the engine's growing volume as they arrive, and,
//! when serving, the current slice goes to every viewer at most every [`SLICE_INTERVAL`] and the growing
//! volume every [`SERVE_INTERVAL`]. One type for the command and its benchmark, so that the serving cost measured is the
//! one the command pays.
//!
//! Viewers never slow compounding down by more than the encoding of what is sent: the server encodes each
//! image once, writes to every client from that client's own thread, and a slow viewer gets the newest
//! volume instead of a queue (see [`marus_drivers::igtl::SlicerServer`]).

use std::time::{Duration, Instant};

use marus_drivers::igtl::{IgtlError, IgtlTimestamp, SlicerServer};
use marus_engine::TrackedFrame;
use marus_engine::compound::{CompoundError, CompoundResult, GrowingVolume};

/// How often the served volume is refreshed.
pub const SERVE_INTERVAL: Duration = Duration::from_millis(500);

/// Shortest time between two served slices: a viewer redraws at most about 30 times a second, and every
/// slice sent costs a copy per viewer on the machine that compounds (a probe delivers up to 50 frames/s).
pub const SLICE_INTERVAL: Duration = Duration::from_millis(33);

/// Why live compounding stopped.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The engine failed.
    #[error(transparent)]
    Compound(#[from] CompoundError),
    /// An image could not be encoded for the viewers.
    #[error("serving to 3D Slicer: {0}")]
    Serve(#[from] IgtlError),
}

/// A growing volume, optionally served (see the module docs).
pub struct LiveCompounding {
    volume: GrowingVolume,
    slicer: Option<SlicerServer>,
    serve_interval: Duration,
    last_served: Instant,
    last_slice: Option<Instant>,
}

impl LiveCompounding {
    /// Compounds into `volume`, serving to `slicer`'s viewers if given.
    pub fn new(volume: GrowingVolume, slicer: Option<SlicerServer>) -> Self {
        Self {
            volume,
            slicer,
            serve_interval: SERVE_INTERVAL,
            last_served: Instant::now(),
            last_slice: None,
        }
    }

    /// The Slicer server, when serving.
    pub fn slicer(&self) -> Option<&SlicerServer> {
        self.slicer.as_ref()
    }

    /// Publishes `frame` as the current slice (unless the last one went out less than [`SLICE_INTERVAL`]
    /// ago) and compounds it.
    pub fn add(&mut self, frame: TrackedFrame) -> Result<(), LiveError> {
        if let Some(s) = self.slicer.as_mut()
            && self.last_slice.is_none_or(|t| t.elapsed() >= SLICE_INTERVAL)
        {
            let stamp = IgtlTimestamp::from_secs_f64(frame.timestamp_s);
            s.publish_slice(&frame.image, &frame.reference_from_image, stamp)?;
            self.last_slice = Some(Instant::now());
        }
        self.volume.add(frame)?;
        Ok(())
    }

    /// When serving and the interval has passed: publishes the volume as it is now (stamped `now_s`) and
    /// answers the viewers' queries. Call it between batches of frames.
    pub fn serve(&mut self, now_s: f64) -> Result<(), LiveError> {
        let Some(s) = self.slicer.as_mut() else {
            return Ok(());
        };
        if self.last_served.elapsed() >= self.serve_interval {
            if let Some(volume) = self.volume.snapshot()? {
                s.publish_volume(&volume, IgtlTimestamp::from_secs_f64(now_s))?;
            }
            self.last_served = Instant::now();
        }
        s.service();
        Ok(())
    }

    /// Working-volume rebuilds so far (the automatic extent grew).
    pub fn rebuilds(&self) -> u64 {
        self.volume.rebuilds()
    }

    /// The final volume (see [`GrowingVolume::finish`]), also published to the viewers; returns it and the
    /// server, which the caller keeps open as long as the viewers should see it.
    pub fn finish(self, now_s: f64) -> Result<(CompoundResult, Option<SlicerServer>), LiveError> {
        let result = self.volume.finish()?;
        let mut slicer = self.slicer;
        if let Some(s) = slicer.as_mut() {
            s.publish_volume(&result.volume, IgtlTimestamp::from_secs_f64(now_s))?;
        }
        Ok((result, slicer))
    }
}
