//! Per-client token buckets: a burst is allowed, a sustained flood gets 429 + Retry-After.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Instant;

#[derive(Debug, Clone, Copy)]
struct Bucket {
    tokens: f64,
    last: Instant,
}

/// A token bucket per client key. A rate of 0 disables the limiter.
#[derive(Debug)]
pub struct RateLimiter {
    /// Tokens added per second.
    rate: f64,
    capacity: f64,
    buckets: Mutex<HashMap<String, Bucket>>,
}

impl RateLimiter {
    pub fn per_minute(per_min: u32, burst: u32) -> Self {
        RateLimiter {
            rate: per_min as f64 / 60.0,
            capacity: burst.max(1) as f64,
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// `per_sec` requests per second with a burst of twice that.
    pub fn per_second(per_sec: u32) -> Self {
        RateLimiter {
            rate: per_sec as f64,
            capacity: (per_sec as f64 * 2.0).max(1.0),
            buckets: Mutex::new(HashMap::new()),
        }
    }

    pub fn enabled(&self) -> bool {
        self.rate > 0.0
    }

    /// Whether `client` has a token, without taking it; Err(seconds to wait) when not.
    pub fn peek(&self, client: &str) -> Result<(), u64> {
        if !self.enabled() {
            return Ok(());
        }
        let map = self.buckets.lock().unwrap_or_else(|e| e.into_inner());
        let Some(b) = map.get(client) else { return Ok(()) };
        let tokens = (b.tokens + b.last.elapsed().as_secs_f64() * self.rate).min(self.capacity);
        if tokens >= 1.0 {
            Ok(())
        } else {
            Err(((1.0 - tokens) / self.rate).ceil().max(1.0) as u64)
        }
    }

    /// Takes one token for `client`; Err(seconds to wait) when the bucket is empty.
    pub fn check(&self, client: &str) -> Result<(), u64> {
        if !self.enabled() {
            return Ok(());
        }
        let now = Instant::now();
        let mut map = self.buckets.lock().unwrap_or_else(|e| e.into_inner());
        if map.len() > 50_000 {
            // Forget clients whose bucket has refilled: they lose nothing.
            let (rate, cap) = (self.rate, self.capacity);
            map.retain(|_, b| b.tokens + now.duration_since(b.last).as_secs_f64() * rate < cap);
        }
        let b =
            map.entry(client.to_string()).or_insert(Bucket { tokens: self.capacity, last: now });
        b.tokens =
            (b.tokens + now.duration_since(b.last).as_secs_f64() * self.rate).min(self.capacity);
        b.last = now;
        if b.tokens >= 1.0 {
            b.tokens -= 1.0;
            Ok(())
        } else {
            Err(((1.0 - b.tokens) / self.rate).ceil().max(1.0) as u64)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn burst_then_refuse_with_retry_after() {
        let l = RateLimiter::per_minute(6, 3);
        for _ in 0..3 {
            assert!(l.check("a").is_ok());
        }
        let wait = l.check("a").unwrap_err();
        assert!((1..=10).contains(&wait), "{wait}");
        assert!(l.check("b").is_ok(), "clients are independent");
    }

    #[test]
    fn peek_tells_without_taking() {
        let l = RateLimiter::per_minute(6, 2);
        assert!(l.peek("a").is_ok(), "an unknown client has its whole burst");
        assert!(l.check("a").is_ok());
        for _ in 0..5 {
            assert!(l.peek("a").is_ok(), "peeking takes nothing");
        }
        assert!(l.check("a").is_ok());
        let wait = l.peek("a").unwrap_err();
        assert!((1..=10).contains(&wait), "{wait}");
        assert!(l.check("a").is_err());
    }

    #[test]
    fn zero_rate_is_off() {
        let l = RateLimiter::per_second(0);
        for _ in 0..1000 {
            assert!(l.check("a").is_ok());
        }
    }
}
