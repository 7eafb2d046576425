//! Prometheus metrics: jobs by state, stage latencies, sketch backends, robots, HTTP.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StateLabel {
    pub state: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StageLabel {
    pub stage: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct SketchLabel {
    pub backend: String,
    pub outcome: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct HttpLabel {
    pub method: String,
    pub route: String,
    pub status: u16,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RouteLabel {
    pub route: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct OutcomeLabel {
    pub outcome: String,
}

fn stage_histogram() -> Histogram {
    // 1 ms … ~65 s: face detection is milliseconds, a Gemini call or a drawing is seconds.
    Histogram::new(exponential_buckets(0.001, 2.0, 17))
}

/// Every metric the service exports; cheap to update from any task.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    pub jobs: Family<StateLabel, Gauge>,
    pub stage_seconds: Family<StageLabel, Histogram>,
    pub sketches: Family<SketchLabel, Counter>,
    pub gemini_calls: Counter,
    pub gemini_errors: Counter,
    pub gemini_http_requests: Counter,
    pub gemini_retries: Counter,
    gemini_seen: std::sync::Mutex<crate::pipeline::sketch::gemini::GeminiStatsSnapshot>,
    pub robots: Family<StateLabel, Gauge>,
    pub drawings: Family<OutcomeLabel, Counter>,
    pub http_requests: Family<HttpLabel, Counter>,
    pub http_seconds: Family<RouteLabel, Histogram>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("painter");
        let jobs = Family::<StateLabel, Gauge>::default();
        registry.register("jobs", "Jobs by state", jobs.clone());
        let stage_seconds = Family::<StageLabel, Histogram>::new_with_constructor(
            stage_histogram as fn() -> Histogram,
        );
        let stage_seconds: Family<StageLabel, Histogram> = stage_seconds;
        registry.register(
            "stage_duration_seconds",
            "Pipeline stage latency",
            stage_seconds.clone(),
        );
        let sketches = Family::<SketchLabel, Counter>::default();
        registry.register("sketches", "Sketches by backend and outcome", sketches.clone());
        let gemini_calls = Counter::default();
        registry.register("gemini_calls", "Gemini generateContent calls", gemini_calls.clone());
        let gemini_errors = Counter::default();
        registry.register(
            "gemini_errors",
            "Gemini calls that failed (the local generator took over)",
            gemini_errors.clone(),
        );
        let gemini_http_requests = Counter::default();
        registry.register(
            "gemini_http_requests",
            "HTTP requests sent to Gemini (calls plus retries)",
            gemini_http_requests.clone(),
        );
        let gemini_retries = Counter::default();
        registry.register("gemini_retries", "Gemini requests retried", gemini_retries.clone());
        let robots = Family::<StateLabel, Gauge>::default();
        registry.register("robots", "Robots by state", robots.clone());
        let drawings = Family::<OutcomeLabel, Counter>::default();
        registry.register("drawings", "Drawings by outcome", drawings.clone());
        let http_requests = Family::<HttpLabel, Counter>::default();
        registry.register("http_requests", "HTTP requests", http_requests.clone());
        let http_seconds = Family::<RouteLabel, Histogram>::new_with_constructor(
            (|| Histogram::new(exponential_buckets(0.0001, 2.0, 16))) as fn() -> Histogram,
        );
        registry.register("http_request_duration_seconds", "HTTP latency", http_seconds.clone());
        Metrics {
            registry,
            jobs,
            stage_seconds,
            sketches,
            gemini_calls,
            gemini_errors,
            gemini_http_requests,
            gemini_retries,
            gemini_seen: Default::default(),
            robots,
            drawings,
            http_requests,
            http_seconds,
        }
    }

    pub fn observe_stage(&self, stage: &str, ms: f64) {
        self.stage_seconds
            .get_or_create(&StageLabel { stage: stage.to_string() })
            .observe(ms / 1000.0);
    }

    /// Brings the Gemini counters up to the client's own counts (they only grow).
    pub fn sync_gemini(&self, now: &crate::pipeline::sketch::gemini::GeminiStatsSnapshot) {
        let mut seen = self.gemini_seen.lock().unwrap_or_else(|e| e.into_inner());
        self.gemini_calls.inc_by(now.calls.saturating_sub(seen.calls));
        self.gemini_errors.inc_by(now.failures.saturating_sub(seen.failures));
        self.gemini_http_requests.inc_by(now.http_requests.saturating_sub(seen.http_requests));
        self.gemini_retries.inc_by(now.retries.saturating_sub(seen.retries));
        *seen = *now;
    }

    pub fn encode(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}
