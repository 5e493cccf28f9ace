-- Learned models (issue 14): the same table as migrations/sqlite/0002, with native types.
-- Never edit once released: add a new migration instead.

CREATE TABLE models (
    id         TEXT PRIMARY KEY,
    created_at TIMESTAMPTZ NOT NULL DEFAULT now(),
    file_hash  TEXT NOT NULL,          -- blake3 of the model file (content-addressed blob)
    file_size  BIGINT NOT NULL,
    k          BIGINT NOT NULL,        -- basis size the model was learned at
    p          BIGINT NOT NULL,        -- dimension of Y_p
    summary    TEXT NOT NULL           -- the model's description without D and Y_p (JSON)
);
CREATE INDEX models_created ON models (created_at, id);

ALTER TABLE jobs ADD COLUMN model_id TEXT;   -- the model the job uses (`model` of its body)
CREATE INDEX jobs_model ON jobs (model_id);
