-- A foreign key between jobs and models (issue 17): the same as migrations/sqlite/0007.
-- Never edit once released: add a new migration instead.
--
-- `model_id` stays the job's history; `job_model` references the model while the job is
-- enqueued or processing and is cleared when it finishes: the delete of a model an unfinished
-- job uses is refused (NO ACTION), and a finished job holds no model.
ALTER TABLE jobs ADD COLUMN job_model TEXT REFERENCES models (id);

UPDATE jobs SET job_model = model_id WHERE status IN ('enqueued', 'processing')
    AND model_id IN (SELECT id FROM models);

CREATE INDEX jobs_job_model ON jobs (job_model);

CREATE FUNCTION fm_release_model() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF NEW.status IN ('succeeded', 'failed', 'canceled') THEN
        NEW.job_model := NULL;
    END IF;
    RETURN NEW;
END $$;
CREATE TRIGGER jobs_release_model BEFORE UPDATE OF status ON jobs
    FOR EACH ROW EXECUTE FUNCTION fm_release_model();
