-- Learned models (issue 14): uploaded model files (`flowmatch learn --out`), and the model a job
-- uses. Never edit once released: add a new migration instead.

CREATE TABLE models (
    id         TEXT PRIMARY KEY NOT NULL,
    created_at TEXT NOT NULL,
    file_hash  TEXT NOT NULL,          -- blake3 of the model file (content-addressed blob)
    file_size  INTEGER NOT NULL,
    k          INTEGER NOT NULL,       -- basis size the model was learned at
    p          INTEGER NOT NULL,       -- dimension of Y_p
    summary    TEXT NOT NULL           -- the model's description without D and Y_p (JSON)
);
CREATE INDEX models_created ON models (created_at, id);

ALTER TABLE jobs ADD COLUMN model_id TEXT;   -- the model the job uses (`model` of its body)
CREATE INDEX jobs_model ON jobs (model_id);
