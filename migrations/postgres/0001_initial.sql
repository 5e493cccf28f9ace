-- flowmatch service store on PostgreSQL, version 1: the same tables as migrations/sqlite/0001,
-- with native types. Never edit once released: add a new migration instead.
-- Times are timestamptz; the API shows them as RFC 3339 UTC strings with milliseconds (fm_ts).

CREATE FUNCTION fm_ts(t timestamptz) RETURNS text LANGUAGE sql STABLE AS
$$ SELECT to_char(t AT TIME ZONE 'UTC', 'YYYY-MM-DD"T"HH24:MI:SS.MS"Z"') $$;

CREATE TABLE meshes (
    id           TEXT PRIMARY KEY,
    created_at   TIMESTAMPTZ NOT NULL DEFAULT now(),
    format       TEXT NOT NULL,            -- obj | off | ply
    file_hash    TEXT NOT NULL,            -- blake3 of the uploaded bytes (content-addressed file)
    file_size    BIGINT NOT NULL,
    content_hash TEXT NOT NULL,            -- blake3 of the cleaned mesh (basis cache key)
    vertices     BIGINT NOT NULL,          -- after cleaning
    faces        BIGINT NOT NULL,
    report       TEXT NOT NULL             -- validation report (JSON)
);
CREATE INDEX meshes_created ON meshes (created_at, id);

CREATE TABLE jobs (
    seq             BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,   -- queue order
    id              TEXT NOT NULL UNIQUE,
    status          TEXT NOT NULL
                    CHECK (status IN ('enqueued', 'processing', 'succeeded', 'failed', 'canceled')),
    source_id       TEXT NOT NULL,
    target_id       TEXT NOT NULL,
    request         TEXT NOT NULL,                       -- the POST body (JSON)
    request_hash    TEXT NOT NULL,
    idempotency_key TEXT UNIQUE,
    enqueued_at     TIMESTAMPTZ NOT NULL DEFAULT now(),
    started_at      TIMESTAMPTZ,
    finished_at     TIMESTAMPTZ,
    attempts        BIGINT NOT NULL DEFAULT 0,
    error_code      TEXT,
    error_message   TEXT,
    canceled_by     TEXT,
    result_hash     TEXT,                                -- content-addressed result file
    result_size     BIGINT
);
CREATE INDEX jobs_status_seq ON jobs (status, seq);
CREATE INDEX jobs_source ON jobs (source_id);
CREATE INDEX jobs_target ON jobs (target_id);
