-- flowmatch service store, version 1. Never edit once released: add a new migration instead.
-- Timestamps are RFC 3339 UTC strings with milliseconds.

CREATE TABLE meshes (
    id           TEXT PRIMARY KEY NOT NULL,
    created_at   TEXT NOT NULL,
    format       TEXT NOT NULL,            -- obj | off | ply
    file_hash    TEXT NOT NULL,            -- blake3 of the uploaded bytes (content-addressed file)
    file_size    INTEGER NOT NULL,
    content_hash TEXT NOT NULL,            -- blake3 of the cleaned mesh (basis cache key)
    vertices     INTEGER NOT NULL,         -- after cleaning
    faces        INTEGER NOT NULL,
    report       TEXT NOT NULL             -- validation report (JSON)
);
CREATE INDEX meshes_created ON meshes (created_at, id);

CREATE TABLE jobs (
    seq             INTEGER PRIMARY KEY AUTOINCREMENT,   -- queue order
    id              TEXT NOT NULL UNIQUE,
    status          TEXT NOT NULL
                    CHECK (status IN ('enqueued', 'processing', 'succeeded', 'failed', 'canceled')),
    source_id       TEXT NOT NULL,
    target_id       TEXT NOT NULL,
    request         TEXT NOT NULL,                       -- the POST body (JSON)
    request_hash    TEXT NOT NULL,
    idempotency_key TEXT UNIQUE,
    enqueued_at     TEXT NOT NULL,
    started_at      TEXT,
    finished_at     TEXT,
    attempts        INTEGER NOT NULL DEFAULT 0,
    error_code      TEXT,
    error_message   TEXT,
    canceled_by     TEXT,
    result_hash     TEXT,                                -- content-addressed result file
    result_size     INTEGER
);
CREATE INDEX jobs_status_seq ON jobs (status, seq);
CREATE INDEX jobs_source ON jobs (source_id);
CREATE INDEX jobs_target ON jobs (target_id);
