//! The progress line's ETA from the recent rate of simulated time per wall second: in a
//! collapse the steps shrink as it goes, and the rate since the start (what the ETA used)
//! then promises minutes for what takes hours.

use std::collections::VecDeque;

/// Wall and simulated times of the recent steps.
pub struct EtaClock {
    start: f64,
    samples: VecDeque<(f64, f64)>,
}

/// The rate is measured over the last tenth of the wall time so far, at least this long (so
/// that the first seconds' noise does not decide it).
const MIN_WINDOW: f64 = 10.0;

impl EtaClock {
    /// A clock starting at wall time `wall` (seconds) and simulated time `t`.
    pub fn new(wall: f64, t: f64) -> Self {
        EtaClock {
            start: wall,
            samples: VecDeque::from([(wall, t)]),
        }
    }

    /// Records the state after a step. Samples older than the window are dropped, keeping
    /// the last one before it as the window's start.
    pub fn record(&mut self, wall: f64, t: f64) {
        self.samples.push_back((wall, t));
        let window = MIN_WINDOW.max(0.1 * (wall - self.start));
        while self.samples.len() > 2 && self.samples[1].0 <= wall - window {
            self.samples.pop_front();
        }
    }

    /// Seconds to reach `t_end` at the rate of the window; None before any time passed.
    pub fn seconds_left(&self, t_end: f64) -> Option<f64> {
        let (&(w0, t0), &(w1, t1)) = (self.samples.front()?, self.samples.back()?);
        let rate = (t1 - t0) / (w1 - w0);
        let eta = (t_end - t1).max(0.0) / rate;
        (rate > 0.0 && eta.is_finite()).then_some(eta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A collapse whose rate of simulated time falls tenfold after 100 s of wall time (1 per
    /// s, then 0.1 per s): 200 s later, with 50 left to simulate, the true time left is 500
    /// s. The window's rate gives that; the rate since the start (120 / 300 s) gave 125 s.
    #[test]
    fn follows_a_falling_rate() {
        let mut c = EtaClock::new(0.0, 0.0);
        let (mut wall, mut t) = (0.0, 0.0);
        while wall < 300.0 {
            wall += 1.0;
            t += if wall <= 100.0 { 1.0 } else { 0.1 };
            c.record(wall, t);
        }
        let t_end = t + 50.0;
        let eta = c.seconds_left(t_end).unwrap();
        assert!((eta - 500.0).abs() < 1e-6, "{eta}");
        let since_start = 50.0 * wall / t;
        assert!((since_start - 125.0).abs() < 1e-9, "{since_start}");
    }

    /// No time passed: unknown. A steady rate: exact.
    #[test]
    fn unknown_then_steady() {
        let mut c = EtaClock::new(5.0, 1.0);
        assert_eq!(c.seconds_left(2.0), None);
        c.record(7.0, 1.5);
        assert_eq!(c.seconds_left(2.0), Some(2.0));
    }
}
