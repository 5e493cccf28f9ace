//! Prometheus text exposition (format 0.0.4) of the service's counters; names prefixed
//! `flowmatch_`. Gauges that live in the database (jobs by status, queue depth) are read when
//! `/metrics` is scraped.

use super::store::leases::QueueStats;
use super::task::JobStatus;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Default)]
pub struct Telemetry {
    pub http_requests: Mutex<BTreeMap<u16, u64>>,
    pub jobs_started: AtomicU64,
    pub jobs_finished: Mutex<BTreeMap<&'static str, u64>>,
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

    pub fn job_finished(&self, status: JobStatus) {
        if let Ok(mut m) = self.jobs_finished.lock() {
            *m.entry(status.as_str()).or_default() += 1;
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
    pub running: usize,
    pub cache_memory_hits: u64,
    pub cache_disk_hits: u64,
    pub cache_misses: u64,
    pub cache_bytes: u64,
    pub cache_entries: usize,
    pub cache_budget: u64,
    /// Free bytes of the data directory's file system (`None` when it cannot be read).
    pub data_dir_free_bytes: Option<u64>,
}

fn header(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

pub fn render(m: &Telemetry, s: &Snapshot) -> String {
    let mut o = String::new();
    let depth = s
        .jobs_by_status
        .iter()
        .find(|(k, _)| *k == JobStatus::Enqueued)
        .map(|x| x.1)
        .unwrap_or(0);
    header(
        &mut o,
        "flowmatch_queue_depth",
        "gauge",
        "Jobs waiting in the queue.",
    );
    let _ = writeln!(o, "flowmatch_queue_depth {depth}");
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
    header(
        &mut o,
        "flowmatch_jobs_running",
        "gauge",
        "Jobs computing in this process.",
    );
    let _ = writeln!(o, "flowmatch_jobs_running {}", s.running);
    if let Some(q) = &s.queue {
        header(
            &mut o,
            "flowmatch_queue_oldest_enqueued_seconds",
            "gauge",
            "Seconds the oldest enqueued job has waited (0 when none waits).",
        );
        let _ = writeln!(
            o,
            "flowmatch_queue_oldest_enqueued_seconds {}",
            q.oldest_enqueued_s
        );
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
    header(
        &mut o,
        "flowmatch_jobs_started_total",
        "counter",
        "Jobs started by this process.",
    );
    let _ = writeln!(
        o,
        "flowmatch_jobs_started_total {}",
        m.jobs_started.load(Ordering::Relaxed)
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
    header(
        &mut o,
        "flowmatch_jobs_panicked_total",
        "counter",
        "Jobs failed by a panic (code internal).",
    );
    let _ = writeln!(
        o,
        "flowmatch_jobs_panicked_total {}",
        m.jobs_panicked.load(Ordering::Relaxed)
    );
    header(
        &mut o,
        "flowmatch_jobs_rejected_total",
        "counter",
        "Job creations refused because the queue was full.",
    );
    let _ = writeln!(
        o,
        "flowmatch_jobs_rejected_total {}",
        m.jobs_rejected_queue_full.load(Ordering::Relaxed)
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
    header(
        &mut o,
        "flowmatch_basis_cache_misses_total",
        "counter",
        "Eigenbases computed.",
    );
    let _ = writeln!(o, "flowmatch_basis_cache_misses_total {}", s.cache_misses);
    header(
        &mut o,
        "flowmatch_basis_cache_bytes",
        "gauge",
        "Bytes of eigenbases held in memory.",
    );
    let _ = writeln!(o, "flowmatch_basis_cache_bytes {}", s.cache_bytes);
    header(
        &mut o,
        "flowmatch_basis_cache_budget_bytes",
        "gauge",
        "Memory budget of the eigenbasis cache.",
    );
    let _ = writeln!(o, "flowmatch_basis_cache_budget_bytes {}", s.cache_budget);
    header(
        &mut o,
        "flowmatch_basis_cache_entries",
        "gauge",
        "Eigenbases held in memory.",
    );
    let _ = writeln!(o, "flowmatch_basis_cache_entries {}", s.cache_entries);
    header(
        &mut o,
        "flowmatch_uploads_total",
        "counter",
        "Meshes uploaded.",
    );
    let _ = writeln!(
        o,
        "flowmatch_uploads_total {}",
        m.uploads.load(Ordering::Relaxed)
    );
    header(
        &mut o,
        "flowmatch_upload_bytes_total",
        "counter",
        "Bytes of accepted mesh uploads.",
    );
    let _ = writeln!(
        o,
        "flowmatch_upload_bytes_total {}",
        m.upload_bytes.load(Ordering::Relaxed)
    );
    header(
        &mut o,
        "flowmatch_upload_parses_waiting",
        "gauge",
        "Uploads received and waiting for a parse slot (--max-concurrent-parses).",
    );
    let _ = writeln!(
        o,
        "flowmatch_upload_parses_waiting {}",
        m.upload_parses_waiting.load(Ordering::Relaxed)
    );
    header(
        &mut o,
        "flowmatch_orphans_removed_total",
        "counter",
        "Blob store objects no row referred to, removed by the orphan sweep.",
    );
    let _ = writeln!(
        o,
        "flowmatch_orphans_removed_total {}",
        m.orphans_removed.load(Ordering::Relaxed)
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
