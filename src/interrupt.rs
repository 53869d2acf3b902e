//! The operator's stop: SIGINT (Ctrl-C) or SIGTERM during a sweep. The first signal asks the sweep loop
//! to stop: it hands the controller an [`Event::Interrupt`](crate::controller::Event::Interrupt), which
//! stops the robot at once and retracts the probe, and the run then finishes its recording and report
//! as `interrupted`. A second signal ends the process at once, but only after the robot's stop command
//! has gone out (or [`STOP_COMMAND_WAIT`] passed without one, when the loop itself is stuck).
//!
//! ```text
//!   signal --watcher thread--> StopRequest::request("SIGINT") --run_sweep polls--> Event::Interrupt
//!   2nd signal --watcher--> wait for StopRequest::note_stop_sent (<= 2 s) --> exit(128 + signal)
//! ```

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// How long a second signal waits for the first one's stop command before the process exits anyway.
pub const STOP_COMMAND_WAIT: Duration = Duration::from_secs(2);

#[derive(Debug, Default)]
struct Shared {
    requested_by: Mutex<Option<String>>,
    stop_sent: AtomicBool,
}

/// A request to stop the run, shared between whoever asks (a signal, a test) and the sweep loop. The
/// default is never asked.
#[derive(Debug, Clone, Default)]
pub struct StopRequest {
    shared: Arc<Shared>,
}

impl StopRequest {
    /// A request nobody has made yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks the run to stop; `by` says who (`SIGINT`). Only the first request counts.
    pub fn request(&self, by: &str) {
        let mut requested = self
            .shared
            .requested_by
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        requested.get_or_insert_with(|| by.to_string());
    }

    /// Who asked the run to stop, if anyone did.
    pub fn requested_by(&self) -> Option<String> {
        self.shared
            .requested_by
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// The status a process stopped by this request exits with: 128 + the signal's number, as a shell
    /// reports a process a signal ended (130 for SIGINT, 143 for SIGTERM); `None` while not requested.
    pub fn exit_code(&self) -> Option<i32> {
        self.requested_by().map(|by| {
            128 + if by == "SIGTERM" {
                signal_hook::consts::SIGTERM
            } else {
                signal_hook::consts::SIGINT
            }
        })
    }

    /// The loop has sent the robot its stop command after the request.
    pub fn note_stop_sent(&self) {
        self.shared.stop_sent.store(true, Ordering::SeqCst);
    }

    /// Whether the stop command went out after the request.
    pub fn stop_sent(&self) -> bool {
        self.shared.stop_sent.load(Ordering::SeqCst)
    }

    /// Waits until the stop command went out or `timeout` passed; returns whether it went out.
    pub fn wait_for_stop_sent(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while !self.stop_sent() {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        true
    }
}

/// Routes SIGINT and SIGTERM to a new [`StopRequest`] for the rest of the process's life: the first
/// signal requests the stop, a second one exits with status 128 + the signal's number once the stop
/// command is out (see the module doc). Call it once, before the sweep starts.
pub fn stop_on_signals() -> std::io::Result<StopRequest> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let stop = StopRequest::new();
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
    let watched = stop.clone();
    std::thread::Builder::new()
        .name("marus-signals".into())
        .spawn(move || {
            let mut seen = 0;
            for signal in signals.forever() {
                seen += 1;
                let name = if signal == SIGINT { "SIGINT" } else { "SIGTERM" };
                if seen == 1 {
                    eprintln!(
                        "\n{name}: stopping the robot and finishing the recording (again to quit at once)"
                    );
                    watched.request(name);
                } else {
                    let sent = watched.wait_for_stop_sent(STOP_COMMAND_WAIT);
                    eprintln!(
                        "{name} again: quitting now{}",
                        if sent {
                            " (the robot was sent its stop)"
                        } else {
                            "; the sweep loop did not send the robot its stop: check the robot"
                        }
                    );
                    std::process::exit(128 + signal);
                }
            }
        })?;
    Ok(stop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_request_is_the_one_reported_and_the_stop_is_awaited_with_a_bound() {
        let stop = StopRequest::new();
        assert_eq!(stop.requested_by(), None);
        assert_eq!(stop.exit_code(), None);
        stop.request("SIGTERM");
        stop.request("SIGINT");
        assert_eq!(stop.requested_by().as_deref(), Some("SIGTERM"));
        assert_eq!(stop.exit_code(), Some(143));
        let started = Instant::now();
        assert!(!stop.wait_for_stop_sent(Duration::from_millis(50)));
        let waited = started.elapsed();
        assert!(
            waited >= Duration::from_millis(50) && waited < Duration::from_secs(1),
            "{waited:?}"
        );
        let other = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            other.note_stop_sent();
        });
        assert!(stop.wait_for_stop_sent(Duration::from_secs(5)));
    }
}
