-- Foreign keys between jobs and meshes (issue 17): the same as migrations/sqlite/0006.
-- Never edit once released: add a new migration instead.
--
-- `source_id` / `target_id` stay the job's history; `source_mesh` / `target_mesh` reference
-- the meshes while the job is enqueued or processing and are cleared when it finishes: the
-- insert of a job naming a deleted mesh fails, the delete of a mesh an unfinished job uses is
-- refused (NO ACTION), and a finished job holds no mesh.
ALTER TABLE jobs
    ADD COLUMN source_mesh TEXT REFERENCES meshes (id),
    ADD COLUMN target_mesh TEXT REFERENCES meshes (id);

UPDATE jobs SET source_mesh = source_id WHERE status IN ('enqueued', 'processing')
    AND source_id IN (SELECT id FROM meshes);
UPDATE jobs SET target_mesh = target_id WHERE status IN ('enqueued', 'processing')
    AND target_id IN (SELECT id FROM meshes);

CREATE INDEX jobs_source_mesh ON jobs (source_mesh);
CREATE INDEX jobs_target_mesh ON jobs (target_mesh);

CREATE FUNCTION fm_release_meshes() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF NEW.status IN ('succeeded', 'failed', 'canceled') THEN
        NEW.source_mesh := NULL;
        NEW.target_mesh := NULL;
    END IF;
    RETURN NEW;
END $$;
CREATE TRIGGER jobs_release_meshes BEFORE UPDATE OF status ON jobs
    FOR EACH ROW EXECUTE FUNCTION fm_release_meshes();
