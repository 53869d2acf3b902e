//! Replay timing: where recorded times land on the replay's clock, and a clock that moves only when told.

use std::sync::{Arc, Mutex, PoisonError};

use crate::device::Clock;

/// Maps recorded times onto the replay's clock: `clock time = recorded time + offset_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayTimeline {
    /// Added to every recorded time, s.
    pub offset_s: f64,
}

impl Default for ReplayTimeline {
    fn default() -> Self {
        Self::as_recorded()
    }
}

impl ReplayTimeline {
    /// Replays at the recorded times (offset 0).
    pub fn as_recorded() -> Self {
        Self { offset_s: 0.0 }
    }

    /// Replays shifted by `offset_s`.
    pub fn with_offset(offset_s: f64) -> Self {
        Self { offset_s }
    }

    /// Replays so that the record taken at `first_recorded_s` comes at clock time `clock_s`.
    pub fn starting_at(first_recorded_s: f64, clock_s: f64) -> Self {
        Self {
            offset_s: clock_s - first_recorded_s,
        }
    }

    /// The clock time of a record taken at `recorded_s`.
    pub fn to_clock_s(&self, recorded_s: f64) -> f64 {
        recorded_s + self.offset_s
    }
}

#[derive(Debug)]
struct ClockState {
    requested_s: f64,
    now_s: f64,
}

/// A simulated clock for replaying faster than real time: it moves only by [`ReplayClock::advance`].
///
/// It moves in whole steps of `1 / step_rate_hz` s (the requested time accumulates, a hair of tolerance
/// lets `n / rate` land on step `n`), exactly as the digital twin's world steps (`sim::STEP_RATE_HZ`), so a
/// twin run replayed with the same loop period sees every record at the clock time the original saw it.
/// Clones share the time.
#[derive(Debug, Clone)]
pub struct ReplayClock {
    state: Arc<Mutex<ClockState>>,
    step_rate_hz: f64,
}

impl Default for ReplayClock {
    fn default() -> Self {
        Self::new()
    }
}

impl ReplayClock {
    /// A clock at 0 s that steps like the digital twin's world ([`crate::sim::STEP_RATE_HZ`]).
    pub fn new() -> Self {
        Self::stepped(f64::from(crate::sim::STEP_RATE_HZ))
    }

    /// A clock at 0 s moving in steps of `1 / step_rate_hz` s (a non-positive or non-finite rate is taken
    /// as the twin's).
    pub fn stepped(step_rate_hz: f64) -> Self {
        let step_rate_hz = if step_rate_hz.is_finite() && step_rate_hz > 0.0 {
            step_rate_hz
        } else {
            f64::from(crate::sim::STEP_RATE_HZ)
        };
        Self {
            state: Arc::new(Mutex::new(ClockState {
                requested_s: 0.0,
                now_s: 0.0,
            })),
            step_rate_hz,
        }
    }

    /// Lets `dt_s` pass (non-positive or non-finite values are ignored).
    pub fn advance(&self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let mut state = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        state.requested_s += dt_s;
        let steps = (state.requested_s * self.step_rate_hz + 1e-6).floor();
        state.now_s = state.now_s.max(steps / self.step_rate_hz);
    }
}

impl Clock for ReplayClock {
    fn now_s(&self) -> f64 {
        self.state.lock().unwrap_or_else(PoisonError::into_inner).now_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::float_cmp)] // the claim is that the times are the twin's exact step times
    fn steps_land_on_the_twins_step_times() {
        let clock = ReplayClock::new();
        let mut expected_step = 0u64;
        for _ in 0..10_000 {
            clock.advance(0.005);
            expected_step += 3;
            assert_eq!(clock.now_s(), expected_step as f64 / 600.0);
        }
        let timeline = ReplayTimeline::starting_at(12.5, 2.0);
        assert!((timeline.to_clock_s(13.0) - 2.5).abs() < 1e-12);
    }
}
