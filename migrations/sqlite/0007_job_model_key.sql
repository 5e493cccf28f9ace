-- A foreign key between jobs and models (issue 17), as 0006 did for meshes. Never edit once
-- released: add a new migration instead.
--
-- `model_id` stays the job's history (a finished job keeps the id of a model deleted since).
-- `job_model` references the model while the job is enqueued or processing and is cleared when
-- it finishes (trigger below): the database itself refuses the delete of a model an unfinished
-- job uses (NO ACTION: answered 409 model_in_use) and a job naming a model that does not exist.
ALTER TABLE jobs ADD COLUMN job_model TEXT REFERENCES models (id);

UPDATE jobs SET job_model = model_id WHERE status IN ('enqueued', 'processing')
    AND model_id IN (SELECT id FROM models);

CREATE INDEX jobs_job_model ON jobs (job_model);

CREATE TRIGGER jobs_release_model AFTER UPDATE OF status ON jobs
    WHEN NEW.status IN ('succeeded', 'failed', 'canceled') AND NEW.job_model IS NOT NULL
BEGIN
    UPDATE jobs SET job_model = NULL WHERE seq = NEW.seq;
END;
