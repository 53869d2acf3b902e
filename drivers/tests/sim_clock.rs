//! The simulated clock: whole steps of 1/600 s, short advances add up, time never runs backwards.
#![allow(clippy::unwrap_used, missing_docs)]

mod sim_support;

use marus_drivers::Clock;
use marus_drivers::sim::Scenario;

#[test]
fn short_advances_add_up_to_the_requested_time() {
    let devices = sim_support::twin(Scenario::default());
    for _ in 0..1000 {
        devices.clock.advance(0.001);
    }
    // 1000 x 1 ms = 1 s = step 600 exactly (each 1 ms is only 0.6 of a step).
    assert!(
        (devices.clock.now_s() - 1.0).abs() < 1e-9,
        "{}",
        devices.clock.now_s()
    );
    devices.clock.advance_to(0.5);
    assert!(
        (devices.clock.now_s() - 1.0).abs() < 1e-9,
        "time never runs backwards"
    );
    devices.clock.advance_to(1.0 + 0.5 / 600.0);
    assert!(
        (devices.clock.now_s() - 1.0).abs() < 1e-9,
        "half a step is not a step"
    );
    devices.clock.advance(0.5 / 600.0);
    assert!((devices.clock.now_s() - 601.0 / 600.0).abs() < 1e-9);
}
