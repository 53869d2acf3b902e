//! Header stamps (UNIX seconds on the device's wall clock) to the system clock.
//!
//! ```text
//!   age_s  = wall_now_unix_s - stamp_unix_s              (how old the message is, on the wall clock)
//!   time_s = receipt_system_s - age_s                    (the same instant on the system clock)
//! ```
//! Only the age crosses clocks, so wall-clock steps (NTP) before the message do not matter. A stamp of 0
//! (unset), more than [`StampMapper::max_future_s`] ahead, or older than [`StampMapper::max_age_s`]
//! (device clock not synchronised) is not trusted: the receipt time is used and the fallback counted.

use std::sync::atomic::{AtomicU64, Ordering};

use super::config::TimeSource;

/// Seconds since the UNIX epoch on this host's wall clock.
pub fn wall_clock_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Maps header stamps to the system clock (see the module doc).
#[derive(Debug)]
pub struct StampMapper {
    source: TimeSource,
    /// A stamp further ahead of the wall clock than this is not trusted, s.
    pub max_future_s: f64,
    /// A stamp older than this at receipt is not trusted, s.
    pub max_age_s: f64,
    fallbacks: AtomicU64,
}

impl StampMapper {
    /// A mapper with the default plausibility window: 50 ms ahead, 2 s old.
    pub fn new(source: TimeSource) -> Self {
        Self {
            source,
            max_future_s: 0.05,
            max_age_s: 2.0,
            fallbacks: AtomicU64::new(0),
        }
    }

    /// The system-clock time of a message stamped `stamp_unix_s`, received at `receipt_system_s` (system
    /// clock) = `receipt_wall_unix_s` (wall clock).
    pub fn to_system_s(&self, stamp_unix_s: f64, receipt_system_s: f64, receipt_wall_unix_s: f64) -> f64 {
        if self.source == TimeSource::Receipt {
            return receipt_system_s;
        }
        let age_s = receipt_wall_unix_s - stamp_unix_s;
        let plausible = stamp_unix_s > 0.0 && age_s >= -self.max_future_s && age_s <= self.max_age_s;
        if !plausible {
            self.fallbacks.fetch_add(1, Ordering::Relaxed);
            return receipt_system_s;
        }
        // A stamp slightly ahead (clock jitter within the window) is taken as "now", never the future.
        receipt_system_s - age_s.max(0.0)
    }

    /// How many stamps were replaced by the receipt time so far.
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks.load(Ordering::Relaxed)
    }
}

/// A ROS `time` (seconds + nanoseconds) as UNIX seconds.
pub fn ros_time_s(secs: i32, nsecs: i32) -> f64 {
    f64::from(secs) + f64::from(nsecs) * 1e-9
}

/// A ROS `time` as integer nanoseconds (exact, for pairing by stamp).
pub fn ros_time_ns(secs: i32, nsecs: i32) -> i64 {
    i64::from(secs) * 1_000_000_000 + i64::from(nsecs)
}

/// UNIX seconds as a ROS `time` `(secs, nsecs)`; negative or out-of-range times saturate.
pub fn to_ros_time(unix_s: f64) -> (i32, i32) {
    if !unix_s.is_finite() || unix_s <= 0.0 {
        return (0, 0);
    }
    let secs = unix_s.floor();
    if secs >= f64::from(i32::MAX) {
        return (i32::MAX, 0);
    }
    let nsecs = ((unix_s - secs) * 1e9).round().min(999_999_999.0);
    (secs as i32, nsecs as i32)
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // values pass through unchanged: exact equality is the claim
mod tests {
    use super::*;

    #[test]
    fn a_fresh_stamp_keeps_its_age_on_the_system_clock() {
        let mapper = StampMapper::new(TimeSource::Header);
        // Received at system 10.0 s = wall 1_700_000_000.5; stamped 30 ms earlier.
        let t = mapper.to_system_s(1_700_000_000.47, 10.0, 1_700_000_000.5);
        assert!((t - 9.97).abs() < 1e-6, "{t}");
        assert_eq!(mapper.fallbacks(), 0);
        // 20 ms in the future (jitter within the window) counts as received now.
        let t = mapper.to_system_s(1_700_000_000.52, 10.0, 1_700_000_000.5);
        assert!((t - 10.0).abs() < 1e-9);
    }

    #[test]
    fn implausible_stamps_fall_back_to_receipt_and_are_counted() {
        let mapper = StampMapper::new(TimeSource::Header);
        assert_eq!(mapper.to_system_s(0.0, 5.0, 1_700_000_000.0), 5.0);
        assert_eq!(mapper.to_system_s(1_700_000_010.0, 5.0, 1_700_000_000.0), 5.0);
        assert_eq!(mapper.to_system_s(1_699_999_990.0, 5.0, 1_700_000_000.0), 5.0);
        assert_eq!(mapper.fallbacks(), 3);
        let receipt = StampMapper::new(TimeSource::Receipt);
        assert_eq!(receipt.to_system_s(1_700_000_000.0, 7.0, 1_700_000_000.1), 7.0);
        assert_eq!(receipt.fallbacks(), 0);
    }

    #[test]
    fn ros_time_round_trips_to_the_nanosecond() {
        let (s, ns) = to_ros_time(1_700_000_123.456_789);
        assert_eq!(s, 1_700_000_123);
        assert!((ns - 456_789_000).abs() <= 300, "{ns}"); // f64 resolution at 1.7e9 s is ~240 ns
        assert_eq!(ros_time_ns(s, ns), i64::from(s) * 1_000_000_000 + i64::from(ns));
        assert!((ros_time_s(s, ns) - 1_700_000_123.456_789).abs() < 1e-6);
        assert_eq!(to_ros_time(-1.0), (0, 0));
    }
}
