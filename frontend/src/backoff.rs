//! Reconnect backoff: exponential from 250 ms, doubling per attempt, capped at 5 s, ±20 % jitter.

/// How long to wait before each reconnect attempt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackoffPolicy {
    /// Delay before the first retry, ms.
    pub initial_ms: u32,
    /// Largest nominal delay, ms; jitter is applied after this cap.
    pub max_ms: u32,
    /// Relative jitter: the delay is drawn uniformly from nominal × [1 - jitter, 1 + jitter).
    pub jitter: f64,
}

impl Default for BackoffPolicy {
    fn default() -> Self {
        Self {
            initial_ms: 250,
            max_ms: 5_000,
            jitter: 0.2,
        }
    }
}

impl BackoffPolicy {
    /// Delay before retry number `attempt` (1-based) without jitter, ms.
    pub fn nominal_ms(&self, attempt: u32) -> u32 {
        let doublings = attempt.saturating_sub(1).min(31);
        let nominal = u64::from(self.initial_ms) << doublings;
        nominal.min(u64::from(self.max_ms)) as u32
    }

    /// Delay before retry number `attempt`, jittered by `unit_random` in [0, 1), ms.
    pub fn delay_ms(&self, attempt: u32, unit_random: f64) -> u32 {
        let unit = if unit_random.is_finite() {
            unit_random.clamp(0.0, 1.0)
        } else {
            0.5
        };
        let scale = 1.0 + self.jitter * (2.0 * unit - 1.0);
        (f64::from(self.nominal_ms(attempt)) * scale)
            .round()
            .max(0.0) as u32
    }
}

/// One scheduled retry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retry {
    /// 1 for the first retry after a connection was lost or refused.
    pub attempt: u32,
    pub delay_ms: u32,
}

/// The retry counter of one connection: grows on each failure, resets once the server welcomes us.
#[derive(Debug, Clone)]
pub struct Backoff {
    policy: BackoffPolicy,
    /// Retries scheduled since the last reset.
    n_attempts: u32,
}

impl Backoff {
    pub fn new(policy: BackoffPolicy) -> Self {
        Self {
            policy,
            n_attempts: 0,
        }
    }

    /// Schedule the next retry; `unit_random` in [0, 1) picks the jitter.
    pub fn next_retry(&mut self, unit_random: f64) -> Retry {
        self.n_attempts = self.n_attempts.saturating_add(1);
        Retry {
            attempt: self.n_attempts,
            delay_ms: self.policy.delay_ms(self.n_attempts, unit_random),
        }
    }

    /// Forget past failures (after a successful join).
    pub fn reset(&mut self) {
        self.n_attempts = 0;
    }

    /// Retries scheduled since the last reset.
    pub fn n_attempts(&self) -> u32 {
        self.n_attempts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubles_from_250_ms_up_to_the_cap() {
        let p = BackoffPolicy::default();
        let nominal: Vec<u32> = (1..=7).map(|a| p.nominal_ms(a)).collect();
        assert_eq!(nominal, [250, 500, 1_000, 2_000, 4_000, 5_000, 5_000]);
        assert_eq!(p.nominal_ms(u32::MAX), 5_000);
        assert_eq!(p.nominal_ms(0), 250);
    }

    #[test]
    fn jitter_stays_within_twenty_percent() {
        let p = BackoffPolicy::default();
        assert_eq!(p.delay_ms(1, 0.0), 200);
        assert_eq!(p.delay_ms(1, 0.5), 250);
        assert_eq!(p.delay_ms(1, 0.999_999), 300);
        assert_eq!(p.delay_ms(6, 0.0), 4_000);
        assert_eq!(p.delay_ms(6, 1.0), 6_000);
        // Out-of-range randomness cannot push the delay outside the band.
        assert_eq!(p.delay_ms(2, 7.0), 600);
        assert_eq!(p.delay_ms(2, -1.0), 400);
        assert_eq!(p.delay_ms(2, f64::NAN), 500);
    }

    #[test]
    fn counter_grows_and_resets() {
        let mut b = Backoff::new(BackoffPolicy::default());
        assert_eq!(
            b.next_retry(0.5),
            Retry {
                attempt: 1,
                delay_ms: 250
            }
        );
        assert_eq!(
            b.next_retry(0.5),
            Retry {
                attempt: 2,
                delay_ms: 500
            }
        );
        assert_eq!(
            b.next_retry(0.5),
            Retry {
                attempt: 3,
                delay_ms: 1_000
            }
        );
        assert_eq!(b.n_attempts(), 3);
        b.reset();
        assert_eq!(
            b.next_retry(0.5),
            Retry {
                attempt: 1,
                delay_ms: 250
            }
        );
    }
}
