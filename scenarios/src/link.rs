//! The in-memory lockstep link: real MAVLink 2 bytes between two endpoints, with
//! configurable latency, frame loss (seeded) and bandwidth, and outages driven by the
//! scenario's timed events.

use msgs::{SimDuration, SimTime};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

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
