-- Worker processes (issue 16, item 2): leases, progress in the store, cancel requests, wake-ups.
-- Never edit once released: add a new migration instead.

ALTER TABLE jobs
    ADD COLUMN worker              TEXT,             -- the worker holding the lease
    ADD COLUMN lease_expires_at    TIMESTAMPTZ,      -- renewed by the worker's heartbeat
    ADD COLUMN lease_expiries      BIGINT NOT NULL DEFAULT 0,  -- leases of this job that expired
    ADD COLUMN stage               TEXT,             -- current pipeline stage (processing)
    ADD COLUMN progress            DOUBLE PRECISION, -- fraction of the stage in [0, 1]
    ADD COLUMN cancel_requested_at TIMESTAMPTZ;      -- POST /v1/jobs/{id}/cancel while processing
                                                     -- (read by the worker's heartbeat)
CREATE INDEX jobs_lease ON jobs (lease_expires_at) WHERE status = 'processing';

-- Idle workers LISTEN on flowmatch_jobs: a job became claimable (payload: its id).
CREATE FUNCTION fm_notify_enqueued() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM pg_notify('flowmatch_jobs', NEW.id);
    RETURN NULL;
END $$;
CREATE TRIGGER jobs_enqueued AFTER INSERT OR UPDATE OF status ON jobs
    FOR EACH ROW WHEN (NEW.status = 'enqueued') EXECUTE FUNCTION fm_notify_enqueued();
