//! Counters for `GET /metrics`, in Prometheus's text format.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// Upper bounds (seconds) of the latency histogram's buckets.
const LATENCY_BUCKETS: [f64; 12] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0,
];
/// Upper bounds of the batch-size histogram's buckets (frames per encoder call).
const BATCH_BUCKETS: [f64; 9] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0];

#[derive(Debug, Default)]
struct Histogram {
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

impl Histogram {
    fn observe(&mut self, bounds: &[f64], x: f64) {
        if self.counts.is_empty() {
            self.counts = vec![0; bounds.len()];
        }
        for (c, b) in self.counts.iter_mut().zip(bounds) {
            if x <= *b {
                *c += 1;
            }
        }
        self.sum += x;
        self.count += 1;
    }

    fn write(&self, out: &mut String, name: &str, labels: &str, bounds: &[f64]) {
        let sep = if labels.is_empty() { "" } else { "," };
        for (c, b) in self.counts.iter().zip(bounds) {
            let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"{b}\"}} {c}");
        }
        let _ = writeln!(
            out,
            "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {}",
            self.count
        );
        let braces = |s: &str| {
            if s.is_empty() {
                String::new()
            } else {
                format!("{{{s}}}")
            }
        };
        let _ = writeln!(out, "{name}_sum{} {}", braces(labels), self.sum);
        let _ = writeln!(out, "{name}_count{} {}", braces(labels), self.count);
    }
}

/// What the server counts.
#[derive(Debug, Default)]
pub struct Metrics {
    /// Open episodes.
    pub(crate) episodes: AtomicUsize,
    /// Jobs waiting for the model thread.
    pub(crate) queued: AtomicUsize,
    /// Frames scored.
    pub(crate) frames: AtomicU64,
    /// Episodes evicted for idleness.
    pub(crate) evicted: AtomicU64,
    /// Requests refused because the queue was full.
    pub(crate) rejected: AtomicU64,
    requests: Mutex<BTreeMap<(String, u16), u64>>,
    latency: Mutex<BTreeMap<String, Histogram>>,
    batches: Mutex<(Histogram, Histogram)>,
}

impl Metrics {
    /// Records a finished request.
    pub(crate) fn request(&self, route: &str, status: u16, took: Duration) {
        *self
            .requests
            .lock()
            .expect("metrics lock")
            .entry((route.to_string(), status))
            .or_default() += 1;
        self.latency
            .lock()
            .expect("metrics lock")
            .entry(route.to_string())
            .or_default()
            .observe(&LATENCY_BUCKETS, took.as_secs_f64());
    }

    /// Records one batch of the model thread: frames stepped, of which images encoded.
    pub(crate) fn batch(&self, frames: usize, images: usize) {
        let mut b = self.batches.lock().expect("metrics lock");
        b.0.observe(&BATCH_BUCKETS, frames as f64);
        if images > 0 {
            b.1.observe(&BATCH_BUCKETS, images as f64);
        }
    }

    /// Frames scored so far.
    pub fn frames(&self) -> u64 {
        self.frames.load(Ordering::Relaxed)
    }

    /// Episodes open now.
    pub fn episodes(&self) -> usize {
        self.episodes.load(Ordering::Relaxed)
    }

    /// The Prometheus text exposition.
    pub fn render(&self) -> String {
        let mut out = String::new();
        let gauge = |out: &mut String, name: &str, help: &str, kind: &str, v: u64| {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {v}"
            );
        };
        gauge(
            &mut out,
            "vita_episodes",
            "Open episodes.",
            "gauge",
            self.episodes() as u64,
        );
        gauge(
            &mut out,
            "vita_queue_depth",
            "Jobs waiting for the model thread.",
            "gauge",
            self.queued.load(Ordering::Relaxed) as u64,
        );
        gauge(
            &mut out,
            "vita_frames_total",
            "Frames scored.",
            "counter",
            self.frames(),
        );
        gauge(
            &mut out,
            "vita_evicted_total",
            "Episodes evicted after --idle-timeout.",
            "counter",
            self.evicted.load(Ordering::Relaxed),
        );
        gauge(
            &mut out,
            "vita_rejected_total",
            "Requests refused with 429 because the queue was full.",
            "counter",
            self.rejected.load(Ordering::Relaxed),
        );
        out.push_str("# HELP vita_requests_total Requests by route and status.\n");
        out.push_str("# TYPE vita_requests_total counter\n");
        for ((route, status), n) in self.requests.lock().expect("metrics lock").iter() {
            let _ = writeln!(
                out,
                "vita_requests_total{{route=\"{route}\",status=\"{status}\"}} {n}"
            );
        }
        out.push_str("# HELP vita_request_seconds Request latency by route.\n");
        out.push_str("# TYPE vita_request_seconds histogram\n");
        for (route, h) in self.latency.lock().expect("metrics lock").iter() {
            h.write(
                &mut out,
                "vita_request_seconds",
                &format!("route=\"{route}\""),
                &LATENCY_BUCKETS,
            );
        }
        let b = self.batches.lock().expect("metrics lock");
        out.push_str("# HELP vita_batch_frames Frames stepped per model-thread batch.\n");
        out.push_str("# TYPE vita_batch_frames histogram\n");
        b.0.write(&mut out, "vita_batch_frames", "", &BATCH_BUCKETS);
        out.push_str("# HELP vita_batch_images Images per encoder call.\n");
        out.push_str("# TYPE vita_batch_images histogram\n");
        b.1.write(&mut out, "vita_batch_images", "", &BATCH_BUCKETS);
        out
    }
}
