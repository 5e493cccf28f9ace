//! Prometheus text exposition (format 0.0.4) of the service's counters; names prefixed
//! `flowmatch_`. Gauges that live in the database (jobs by status, queue depth, the oldest
//! enqueued job's age) are read when `/metrics` is scraped. Histograms: request latency per
//! method and route ([`LATENCY_BUCKETS`]), job duration per kind and outcome ([`JOB_BUCKETS`]).

use super::store::leases::QueueStats;
use super::task::JobStatus;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Upper bounds (seconds) of the request latency histogram.
pub const LATENCY_BUCKETS: &[f64] = &[
    0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
];

/// Upper bounds (seconds) of the job duration histogram.
pub const JOB_BUCKETS: &[f64] = &[
    0.1, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0,
];

/// A Prometheus histogram: cumulative counts per upper bound, the sum and the count.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    bounds: &'static [f64],
    /// `counts[i]`: observations <= `bounds[i]`.
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

impl Histogram {
    pub fn new(bounds: &'static [f64]) -> Histogram {
        Histogram {
            bounds,
            counts: vec![0; bounds.len()],
            sum: 0.0,
            count: 0,
        }
    }

    pub fn observe(&mut self, v: f64) {
        for (b, c) in self.bounds.iter().zip(&mut self.counts) {
            if v <= *b {
                *c += 1;
            }
        }
        self.sum += v;
        self.count += 1;
    }

    /// The `_bucket`, `_sum` and `_count` lines of `name` with `labels` (`k="v",` each).
    fn render(&self, o: &mut String, name: &str, labels: &str) {
        for (b, c) in self.bounds.iter().zip(&self.counts) {
            let _ = writeln!(o, "{name}_bucket{{{labels}le=\"{b}\"}} {c}");
        }
        let _ = writeln!(o, "{name}_bucket{{{labels}le=\"+Inf\"}} {}", self.count);
        let labels = labels.trim_end_matches(',');
        let _ = writeln!(o, "{name}_sum{{{labels}}} {}", self.sum);
        let _ = writeln!(o, "{name}_count{{{labels}}} {}", self.count);
    }
}

/// The method label of a request: the methods of the API, `OTHER` for the rest (the label
/// set stays bounded whatever clients send).
fn method_label(m: &str) -> &'static str {
    match m {
        "GET" => "GET",
        "POST" => "POST",
        "DELETE" => "DELETE",
        "HEAD" => "HEAD",
        "OPTIONS" => "OPTIONS",
        "PUT" => "PUT",
        "PATCH" => "PATCH",
        _ => "OTHER",
    }
}

#[derive(Default)]
pub struct Telemetry {
    pub http_requests: Mutex<BTreeMap<u16, u64>>,
    pub jobs_started: AtomicU64,
    pub jobs_finished: Mutex<BTreeMap<&'static str, u64>>,
    /// Request latency per (method, route pattern; `unmatched` for no route).
    pub request_seconds: Mutex<BTreeMap<(&'static str, String), Histogram>>,
    /// Job duration (its attempt in this process, claim to outcome) per (kind, status).
    pub job_seconds: Mutex<BTreeMap<(String, &'static str), Histogram>>,
    pub jobs_rejected_queue_full: AtomicU64,
    pub jobs_panicked: AtomicU64,
    /// Per stage: (count, total seconds).
    pub stage_seconds: Mutex<BTreeMap<String, (u64, f64)>>,
    pub uploads: AtomicU64,
    pub upload_bytes: AtomicU64,
    /// Uploads received and waiting for a parse slot (`--max-concurrent-parses`).
    pub upload_parses_waiting: AtomicU64,
    /// Objects removed by the orphan sweep ([`super::retention`]).
    pub orphans_removed: AtomicU64,
    /// Bytes in the blob store per prefix, as of the last sweep.
    pub blob_bytes: Mutex<Vec<(&'static str, u64)>>,
}

impl Telemetry {
    pub fn count_request(&self, status: u16) {
        if let Ok(mut m) = self.http_requests.lock() {
            *m.entry(status).or_default() += 1;
        }
    }

    /// A job of `kind` finished with `status` after `seconds`.
    pub fn job_finished(&self, kind: &str, status: JobStatus, seconds: f64) {
        if let Ok(mut m) = self.jobs_finished.lock() {
            *m.entry(status.as_str()).or_default() += 1;
        }
        if let Ok(mut m) = self.job_seconds.lock() {
            m.entry((kind.to_string(), status.as_str()))
                .or_insert_with(|| Histogram::new(JOB_BUCKETS))
                .observe(seconds);
        }
    }

    /// A request to `route` (its pattern) answered after `seconds`.
    pub fn request_done(&self, method: &str, route: &str, seconds: f64) {
        if let Ok(mut m) = self.request_seconds.lock() {
            m.entry((method_label(method), route.to_string()))
                .or_insert_with(|| Histogram::new(LATENCY_BUCKETS))
                .observe(seconds);
        }
    }

    pub fn stage_done(&self, stage: &str, seconds: f64) {
        if let Ok(mut m) = self.stage_seconds.lock() {
            let e = m.entry(stage.to_string()).or_default();
            e.0 += 1;
            e.1 += seconds;
        }
    }
}

/// Values read at scrape time from the store, the cache and the executor.
pub struct Snapshot {
    pub jobs_by_status: Vec<(JobStatus, i64)>,
    /// PostgreSQL: queue figures over all processes (`None` on SQLite).
    pub queue: Option<QueueStats>,
    /// Seconds the oldest enqueued job has waited (0 when none waits).
    pub oldest_enqueued_s: f64,
    pub running: usize,
    pub cache_memory_hits: u64,
    pub cache_disk_hits: u64,
    pub cache_misses: u64,
    pub cache_bytes: u64,
    pub cache_entries: usize,
    pub cache_budget: u64,
    /// Persisted eigenbases removed by `--basis-disk-budget-bytes`.
    pub cache_disk_evictions: u64,
    /// Free bytes of the data directory's file system (`None` when it cannot be read).
    pub data_dir_free_bytes: Option<u64>,
}

fn header(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// A metric of one sample without labels: its `# HELP` and `# TYPE` lines and `name value`.
fn metric(out: &mut String, name: &str, kind: &str, help: &str, value: impl std::fmt::Display) {
    header(out, name, kind, help);
    let _ = writeln!(out, "{name} {value}");
}

pub fn render(m: &Telemetry, s: &Snapshot) -> String {
    let mut o = String::new();
    let depth = s
        .jobs_by_status
        .iter()
        .find(|(k, _)| *k == JobStatus::Enqueued)
        .map(|x| x.1)
        .unwrap_or(0);
    metric(
        &mut o,
        "flowmatch_queue_depth",
        "gauge",
        "Jobs waiting in the queue.",
        depth,
    );
    header(
        &mut o,
        "flowmatch_jobs",
        "gauge",
        "Jobs in the store by status.",
    );
    for st in JobStatus::ALL {
        let n = s
            .jobs_by_status
            .iter()
            .find(|(k, _)| *k == st)
            .map(|x| x.1)
            .unwrap_or(0);
        let _ = writeln!(o, "flowmatch_jobs{{status=\"{st}\"}} {n}");
    }
    metric(
        &mut o,
        "flowmatch_jobs_running",
        "gauge",
        "Jobs computing in this process.",
        s.running,
    );
    metric(
        &mut o,
        "flowmatch_queue_oldest_enqueued_seconds",
        "gauge",
        "Seconds the oldest enqueued job has waited (0 when none waits).",
        s.oldest_enqueued_s,
    );
    if let Some(q) = &s.queue {
        header(
            &mut o,
            "flowmatch_worker_jobs_running",
            "gauge",
            "Jobs processing under each worker's lease (all processes).",
        );
        for (w, n) in &q.running_by_worker {
            let w = w.replace('\\', "\\\\").replace('"', "\\\"");
            let _ = writeln!(o, "flowmatch_worker_jobs_running{{worker=\"{w}\"}} {n}");
        }
        header(
            &mut o,
            "flowmatch_lease_expiries_total",
            "counter",
            "Job leases that expired (their worker stopped), all processes.",
        );
        let _ = writeln!(o, "flowmatch_lease_expiries_total {}", q.lease_expiries);
    }
    metric(
        &mut o,
        "flowmatch_jobs_started_total",
        "counter",
        "Jobs started by this process.",
        m.jobs_started.load(Ordering::Relaxed),
    );
    header(
        &mut o,
        "flowmatch_jobs_finished_total",
        "counter",
        "Jobs finished by this process, by status.",
    );
    if let Ok(f) = m.jobs_finished.lock() {
        for (st, n) in f.iter() {
            let _ = writeln!(o, "flowmatch_jobs_finished_total{{status=\"{st}\"}} {n}");
        }
    }
    metric(
        &mut o,
        "flowmatch_jobs_panicked_total",
        "counter",
        "Jobs failed by a panic (code internal).",
        m.jobs_panicked.load(Ordering::Relaxed),
    );
    metric(
        &mut o,
        "flowmatch_jobs_rejected_total",
        "counter",
        "Job creations refused because the queue was full.",
        m.jobs_rejected_queue_full.load(Ordering::Relaxed),
    );
    header(
        &mut o,
        "flowmatch_stage_duration_seconds",
        "summary",
        "Time spent in each pipeline stage.",
    );
    if let Ok(st) = m.stage_seconds.lock() {
        for (stage, (n, sum)) in st.iter() {
            let _ = writeln!(
                o,
                "flowmatch_stage_duration_seconds_sum{{stage=\"{stage}\"}} {sum}"
            );
            let _ = writeln!(
                o,
                "flowmatch_stage_duration_seconds_count{{stage=\"{stage}\"}} {n}"
            );
        }
    }
    header(
        &mut o,
        "flowmatch_basis_cache_hits_total",
        "counter",
        "Eigenbasis cache hits, by tier.",
    );
    let _ = writeln!(
        o,
        "flowmatch_basis_cache_hits_total{{tier=\"memory\"}} {}",
        s.cache_memory_hits
    );
    let _ = writeln!(
        o,
        "flowmatch_basis_cache_hits_total{{tier=\"disk\"}} {}",
        s.cache_disk_hits
    );
    metric(
        &mut o,
        "flowmatch_basis_cache_misses_total",
        "counter",
        "Eigenbases computed.",
        s.cache_misses,
    );
    metric(
        &mut o,
        "flowmatch_basis_cache_bytes",
        "gauge",
        "Bytes of eigenbases held in memory.",
        s.cache_bytes,
    );
    metric(
        &mut o,
        "flowmatch_basis_cache_budget_bytes",
        "gauge",
        "Memory budget of the eigenbasis cache.",
        s.cache_budget,
    );
    metric(
        &mut o,
        "flowmatch_basis_cache_entries",
        "gauge",
        "Eigenbases held in memory.",
        s.cache_entries,
    );
    metric(
        &mut o,
        "flowmatch_basis_disk_evictions_total",
        "counter",
        "Persisted eigenbases removed as least recently used beyond --basis-disk-budget-bytes.",
        s.cache_disk_evictions,
    );
    metric(
        &mut o,
        "flowmatch_uploads_total",
        "counter",
        "Meshes uploaded.",
        m.uploads.load(Ordering::Relaxed),
    );
    metric(
        &mut o,
        "flowmatch_upload_bytes_total",
        "counter",
        "Bytes of accepted mesh uploads.",
        m.upload_bytes.load(Ordering::Relaxed),
    );
    metric(
        &mut o,
        "flowmatch_upload_parses_waiting",
        "gauge",
        "Uploads received and waiting for a parse slot (--max-concurrent-parses).",
        m.upload_parses_waiting.load(Ordering::Relaxed),
    );
    metric(
        &mut o,
        "flowmatch_orphans_removed_total",
        "counter",
        "Blob store objects no row referred to, removed by the orphan sweep.",
        m.orphans_removed.load(Ordering::Relaxed),
    );
    header(
        &mut o,
        "flowmatch_blob_bytes",
        "gauge",
        "Bytes in the blob store by kind, as of the last orphan sweep (hourly).",
    );
    if let Ok(d) = m.blob_bytes.lock() {
        for (kind, n) in d.iter() {
            let _ = writeln!(o, "flowmatch_blob_bytes{{kind=\"{kind}\"}} {n}");
        }
    }
    if let Some(free) = s.data_dir_free_bytes {
        header(
            &mut o,
            "flowmatch_data_dir_free_bytes",
            "gauge",
            "Free bytes of the data directory's file system (--min-free-bytes is kept).",
        );
        let _ = writeln!(o, "flowmatch_data_dir_free_bytes {free}");
    }
    header(
        &mut o,
        "flowmatch_http_request_duration_seconds",
        "histogram",
        "Request latency by method and route pattern (unmatched: no route).",
    );
    if let Ok(h) = m.request_seconds.lock() {
        for ((method, route), hist) in h.iter() {
            let route = route.replace('\\', "\\\\").replace('"', "\\\"");
            hist.render(
                &mut o,
                "flowmatch_http_request_duration_seconds",
                &format!("method=\"{method}\",route=\"{route}\","),
            );
        }
    }
    header(
        &mut o,
        "flowmatch_job_duration_seconds",
        "histogram",
        "Duration of the jobs run by this process (claim to outcome), by kind and status.",
    );
    if let Ok(h) = m.job_seconds.lock() {
        for ((kind, status), hist) in h.iter() {
            hist.render(
                &mut o,
                "flowmatch_job_duration_seconds",
                &format!("kind=\"{kind}\",status=\"{status}\","),
            );
        }
    }
    header(
        &mut o,
        "flowmatch_http_requests_total",
        "counter",
        "HTTP responses by status code.",
    );
    if let Ok(h) = m.http_requests.lock() {
        for (code, n) in h.iter() {
            let _ = writeln!(o, "flowmatch_http_requests_total{{status=\"{code}\"}} {n}");
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histograms_are_cumulative_with_sum_and_count() {
        let mut h = Histogram::new(&[0.1, 1.0]);
        for v in [0.05, 0.1, 0.5, 3.0] {
            h.observe(v);
        }
        let mut o = String::new();
        h.render(&mut o, "x", "a=\"b\",");
        assert_eq!(
            o,
            "x_bucket{a=\"b\",le=\"0.1\"} 2\nx_bucket{a=\"b\",le=\"1\"} 3\n\
             x_bucket{a=\"b\",le=\"+Inf\"} 4\nx_sum{a=\"b\"} 3.65\nx_count{a=\"b\"} 4\n"
        );
        assert_eq!(method_label("BREW"), "OTHER");
    }
}
