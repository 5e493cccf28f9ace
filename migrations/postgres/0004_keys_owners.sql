-- API keys and owners (issue 17): the same as migrations/sqlite/0003, with native types.
-- Never edit once released: add a new migration instead.

CREATE TABLE api_keys (
    id         TEXT PRIMARY KEY,
    name       TEXT NOT NULL,
    key_hash   TEXT NOT NULL UNIQUE,
    admin      BOOLEAN NOT NULL DEFAULT false,   -- sees every owner's rows
    created_at TIMESTAMPTZ NOT NULL DEFAULT now(),
    revoked_at TIMESTAMPTZ
);

-- NULL: made with --auth off (visible to admins only once auth is required).
ALTER TABLE meshes ADD COLUMN owner TEXT;
ALTER TABLE jobs ADD COLUMN owner TEXT;
ALTER TABLE models ADD COLUMN owner TEXT;
CREATE INDEX meshes_owner ON meshes (owner, created_at, id);
CREATE INDEX jobs_owner ON jobs (owner, seq);
CREATE INDEX models_owner ON models (owner, created_at, id);
