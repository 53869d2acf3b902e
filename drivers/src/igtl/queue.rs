//! A bounded queue between a socket thread and its consumer: messages beyond the capacity are counted
//! as dropped (never silently), connection events always get through.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// A queue of `E` with a cap on the data events in it.
pub(crate) struct EventQueue<E> {
    state: Mutex<QueueState<E>>,
    ready: Condvar,
    capacity: usize,
}

struct QueueState<E> {
    events: VecDeque<(E, bool)>,
    data_events: usize,
    dropped: u64,
}

impl<E> EventQueue<E> {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            state: Mutex::new(QueueState {
                events: VecDeque::new(),
                data_events: 0,
                dropped: 0,
            }),
            ready: Condvar::new(),
            capacity: capacity.max(1),
        }
    }

    fn lock(&self) -> MutexGuard<'_, QueueState<E>> {
        // A panicking producer leaves a consistent queue (every mutation is a single push/pop).
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Queues a data event; returns false (and counts it) when the queue is full.
    pub(crate) fn push_data(&self, event: E) -> bool {
        let mut s = self.lock();
        if s.data_events >= self.capacity {
            s.dropped += 1;
            return false;
        }
        s.data_events += 1;
        s.events.push_back((event, true));
        drop(s);
        self.ready.notify_all();
        true
    }

    /// Queues a control event (connect/disconnect), whatever the fill level.
    pub(crate) fn push_control(&self, event: E) {
        self.lock().events.push_back((event, false));
        self.ready.notify_all();
    }

    fn pop_locked(s: &mut QueueState<E>) -> Option<E> {
        let (event, is_data) = s.events.pop_front()?;
        if is_data {
            s.data_events -= 1;
        }
        Some(event)
    }

    /// The next event, waiting up to `timeout`.
    pub(crate) fn pop_timeout(&self, timeout: Duration) -> Option<E> {
        let deadline = Instant::now() + timeout;
        let mut s = self.lock();
        loop {
            if let Some(e) = Self::pop_locked(&mut s) {
                return Some(e);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            s = self
                .ready
                .wait_timeout(s, deadline - now)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }

    /// Every queued event.
    pub(crate) fn drain(&self) -> Vec<E> {
        let mut s = self.lock();
        let mut out = Vec::with_capacity(s.events.len());
        while let Some(e) = Self::pop_locked(&mut s) {
            out.push(e);
        }
        out
    }

    /// Data events refused because the queue was full, since creation.
    pub(crate) fn dropped(&self) -> u64 {
        self.lock().dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overflow_is_counted_and_control_events_always_pass() {
        let q = EventQueue::new(2);
        assert!(q.push_data(1));
        assert!(q.push_data(2));
        assert!(!q.push_data(3));
        q.push_control(100);
        assert_eq!(q.dropped(), 1);
        assert_eq!(q.drain(), vec![1, 2, 100]);
        assert!(q.push_data(4));
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), Some(4));
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), None);
    }
}
