-- API keys and owners (issue 17). Never edit once released: add a new migration instead.
-- A key is stored as the BLAKE3 hash of its text; its id is the owner of the rows made with it.

CREATE TABLE api_keys (
    id         TEXT PRIMARY KEY NOT NULL,
    name       TEXT NOT NULL,
    key_hash   TEXT NOT NULL UNIQUE,
    admin      INTEGER NOT NULL DEFAULT 0,   -- sees every owner's rows
    created_at TEXT NOT NULL,
    revoked_at TEXT
);

-- NULL: made with --auth off (visible to admins only once auth is required).
ALTER TABLE meshes ADD COLUMN owner TEXT;
ALTER TABLE jobs ADD COLUMN owner TEXT;
ALTER TABLE models ADD COLUMN owner TEXT;
CREATE INDEX meshes_owner ON meshes (owner, created_at, id);
CREATE INDEX jobs_owner ON jobs (owner, seq);
CREATE INDEX models_owner ON models (owner, created_at, id);
