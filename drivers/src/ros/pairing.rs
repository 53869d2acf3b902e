//! Pairs the three image streams of the Azure Kinect by header stamp into frames.
//!
//! The Kinect driver stamps colour with the colour exposure and depth and IR with the depth exposure of
//! the same capture (depth and IR stamps are equal). A frame is a colour image with a depth and an IR
//! image each within `tolerance` of it (and of each other). Each stream keeps a few images while their
//! partners are in flight; [`FramePairer::take_newest`] returns the newest complete frame and drops
//! everything older (counted as superseded: a camera source reports the newest frame, not a backlog).

use std::collections::VecDeque;

/// One colour image with its depth and IR partners.
#[derive(Debug, Clone, PartialEq)]
pub struct PairedFrame<C, D, I> {
    /// The colour image's stamp, ns since the epoch.
    pub stamp_ns: i64,
    /// Colour.
    pub colour: C,
    /// Depth.
    pub depth: D,
    /// Infrared.
    pub ir: I,
    /// The depth image's stamp, ns.
    pub depth_stamp_ns: i64,
}

/// Bounded per-stream queues and the pairing rule (see the module doc).
#[derive(Debug)]
pub struct FramePairer<C, D, I> {
    colour: VecDeque<(i64, C)>,
    depth: VecDeque<(i64, D)>,
    ir: VecDeque<(i64, I)>,
    capacity: usize,
    tolerance_ns: i64,
    superseded: u64,
    overflowed: u64,
}

fn push_sorted<T>(queue: &mut VecDeque<(i64, T)>, stamp_ns: i64, item: T, capacity: usize) -> bool {
    // Streams arrive in stamp order; a stray older one is inserted where it belongs.
    let at = queue
        .iter()
        .rposition(|(s, _)| *s <= stamp_ns)
        .map_or(0, |i| i + 1);
    queue.insert(at, (stamp_ns, item));
    if queue.len() > capacity {
        queue.pop_front();
        return true;
    }
    false
}

fn nearest<T>(queue: &VecDeque<(i64, T)>, stamp_ns: i64, tolerance_ns: i64) -> Option<usize> {
    queue
        .iter()
        .enumerate()
        .map(|(i, (s, _))| (i, (s - stamp_ns).abs()))
        .filter(|(_, d)| *d <= tolerance_ns)
        .min_by_key(|(_, d)| *d)
        .map(|(i, _)| i)
}

impl<C, D, I> FramePairer<C, D, I> {
    /// Queues of `capacity` images each; partners within `tolerance_ns`.
    pub fn new(capacity: usize, tolerance_ns: i64) -> Self {
        Self {
            colour: VecDeque::new(),
            depth: VecDeque::new(),
            ir: VecDeque::new(),
            capacity: capacity.max(1),
            tolerance_ns,
            superseded: 0,
            overflowed: 0,
        }
    }

    /// Adds a colour image.
    pub fn push_colour(&mut self, stamp_ns: i64, image: C) {
        self.overflowed += u64::from(push_sorted(&mut self.colour, stamp_ns, image, self.capacity));
    }

    /// Adds a depth image.
    pub fn push_depth(&mut self, stamp_ns: i64, image: D) {
        self.overflowed += u64::from(push_sorted(&mut self.depth, stamp_ns, image, self.capacity));
    }

    /// Adds an IR image.
    pub fn push_ir(&mut self, stamp_ns: i64, image: I) {
        self.overflowed += u64::from(push_sorted(&mut self.ir, stamp_ns, image, self.capacity));
    }

    /// The newest complete frame, removing it and everything older from the queues.
    pub fn take_newest(&mut self) -> Option<PairedFrame<C, D, I>> {
        let tolerance_ns = self.tolerance_ns;
        let (ci, di, ii) = (0..self.colour.len()).rev().find_map(|ci| {
            let stamp = self.colour[ci].0;
            let di = nearest(&self.depth, stamp, tolerance_ns)?;
            let ii = nearest(&self.ir, stamp, tolerance_ns)?;
            ((self.depth[di].0 - self.ir[ii].0).abs() <= tolerance_ns).then_some((ci, di, ii))
        })?;
        self.superseded += ci as u64;
        let (stamp_ns, colour) = self.colour.drain(..=ci).last().expect("index ci exists");
        let (depth_stamp_ns, depth) = self.depth.drain(..=di).last().expect("index di exists");
        let (_, ir) = self.ir.drain(..=ii).last().expect("index ii exists");
        Some(PairedFrame {
            stamp_ns,
            colour,
            depth,
            ir,
            depth_stamp_ns,
        })
    }

    /// Complete or partial colour frames dropped because a newer complete frame was taken.
    pub fn superseded(&self) -> u64 {
        self.superseded
    }

    /// Images dropped because their partners never came within `capacity` images.
    pub fn overflowed(&self) -> u64 {
        self.overflowed
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // values pass through unchanged: exact equality is the claim
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn pairs_within_tolerance_and_takes_the_newest() {
        let mut p: FramePairer<&str, &str, &str> = FramePairer::new(4, 10 * MS);
        p.push_colour(1000 * MS, "c0");
        p.push_depth(1003 * MS, "d0");
        assert_eq!(p.take_newest(), None, "no IR yet");
        p.push_ir(1003 * MS, "i0");
        p.push_colour(1033 * MS, "c1");
        p.push_depth(1036 * MS, "d1");
        p.push_ir(1036 * MS, "i1");
        let f = p.take_newest().expect("two complete frames");
        assert_eq!(
            (f.colour, f.depth, f.ir, f.stamp_ns),
            ("c1", "d1", "i1", 1033 * MS)
        );
        assert_eq!(p.superseded(), 1);
        assert_eq!(p.take_newest(), None, "older frames were dropped with it");
    }

    #[test]
    fn partners_outside_the_tolerance_never_pair() {
        let mut p: FramePairer<u8, u8, u8> = FramePairer::new(4, 10 * MS);
        p.push_colour(0, 1);
        p.push_depth(11 * MS, 2);
        p.push_ir(11 * MS, 3);
        assert_eq!(p.take_newest(), None);
        // The nearest partner wins over an earlier acceptable one.
        p.push_colour(40 * MS, 4);
        p.push_depth(32 * MS, 5);
        p.push_depth(41 * MS, 6);
        p.push_ir(41 * MS, 7);
        let f = p.take_newest().expect("complete");
        assert_eq!((f.colour, f.depth, f.ir), (4, 6, 7));
    }

    #[test]
    fn queues_are_bounded() {
        let mut p: FramePairer<i64, u8, u8> = FramePairer::new(2, MS);
        for i in 0..5 {
            p.push_colour(i * 100 * MS, i);
        }
        assert_eq!(p.overflowed(), 3);
        p.push_depth(400 * MS, 0);
        p.push_ir(400 * MS, 0);
        assert_eq!(p.take_newest().map(|f| f.colour), Some(4));
    }
}
