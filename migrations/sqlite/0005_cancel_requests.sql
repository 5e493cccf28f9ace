-- Cancel requests of processing jobs, kept across a restart (issue 17); PostgreSQL has the
-- column since its 0002. Never edit once released: add a new migration instead.
ALTER TABLE jobs ADD COLUMN cancel_requested_at TEXT;
