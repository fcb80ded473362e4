//! The in-memory lockstep link: real MAVLink 2 bytes between two endpoints, with
//! configurable latency, frame loss (seeded) and bandwidth, and outages driven by the
//! scenario's timed events.

use msgs::{SimDuration, SimTime};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

/// Longest queueing delay before a frame is dropped (tail drop).
pub const MAX_BACKLOG: SimDuration = SimDuration::from_millis(1000);

/// One direction of a link.
#[derive(Debug)]
pub struct Pipe {
    queue: VecDeque<(SimTime, Vec<u8>)>,
    latency: SimDuration,
    loss: f64,
    bandwidth_bytes_s: f64,
    next_free: SimTime,
    rng: ChaCha8Rng,
    /// Frames dropped by loss or outage.
    pub dropped: u64,
    /// Frames delivered.
    pub delivered: u64,
}

impl Pipe {
    /// A pipe with its own RNG stream.
    pub fn new(latency: SimDuration, loss: f64, bandwidth_bytes_s: f64, seed: u64) -> Pipe {
        Pipe {
            queue: VecDeque::new(),
            latency,
            loss,
            bandwidth_bytes_s,
            next_free: SimTime::ZERO,
            rng: ChaCha8Rng::seed_from_u64(seed),
            dropped: 0,
            delivered: 0,
        }
    }
    /// Sends one frame at `now`; `down` drops it (an outage).
    pub fn send(&mut self, now: SimTime, frame: Vec<u8>, down: bool) {
        let lost = self.loss > 0.0 && self.rng.random::<f64>() < self.loss;
        if down || lost {
            self.dropped += 1;
            return;
        }
        let start = now.max(self.next_free);
        // A radio's buffer holds about a second of backlog; beyond that frames are dropped.
        if start.since(now) > MAX_BACKLOG {
            self.dropped += 1;
            return;
        }
        let tx = if self.bandwidth_bytes_s > 0.0 {
            SimDuration::from_secs_f64(frame.len() as f64 / self.bandwidth_bytes_s)
        } else {
            SimDuration::ZERO
        };
        self.next_free = start + tx;
        self.queue.push_back((start + tx + self.latency, frame));
    }
    /// Frames that have arrived by `now`.
    pub fn receive(&mut self, now: SimTime) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        while let Some((t, _)) = self.queue.front() {
            if *t > now {
                break;
            }
            if let Some((_, f)) = self.queue.pop_front() {
                out.push(f);
                self.delivered += 1;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_and_bandwidth_delay_frames_in_order() {
        let mut p = Pipe::new(SimDuration::from_millis(10), 0.0, 1000.0, 1);
        p.send(SimTime::ZERO, vec![1; 100], false); // 100 ms on the wire
        p.send(SimTime::ZERO, vec![2; 100], false);
        assert!(p.receive(SimTime(109_000_000)).is_empty());
        assert_eq!(p.receive(SimTime(110_000_000)), vec![vec![1; 100]]);
        assert!(p.receive(SimTime(209_000_000)).is_empty());
        assert_eq!(p.receive(SimTime(210_000_000)), vec![vec![2; 100]]);
    }

    #[test]
    fn a_full_buffer_drops_and_loss_is_about_the_configured_rate() {
        let mut p = Pipe::new(SimDuration::ZERO, 0.0, 100.0, 1);
        for _ in 0..20 {
            p.send(SimTime::ZERO, vec![0; 50], false); // 0.5 s each: only 3 fit in 1 s of backlog
        }
        assert_eq!(p.dropped, 17);
        let mut q = Pipe::new(SimDuration::ZERO, 0.1, 0.0, 7);
        for i in 0..10_000u64 {
            q.send(SimTime(i), vec![0], false);
        }
        assert!((900..1100).contains(&q.dropped), "dropped {}", q.dropped);
        let mut r = Pipe::new(SimDuration::ZERO, 0.0, 0.0, 7);
        r.send(SimTime::ZERO, vec![0], true);
        assert_eq!((r.dropped, r.receive(SimTime(1)).len()), (1, 0));
    }
}
