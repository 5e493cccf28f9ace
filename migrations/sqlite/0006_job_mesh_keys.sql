-- Foreign keys between jobs and meshes (issue 17). Never edit once released: add a new
-- migration instead.
--
-- `source_id` / `target_id` stay the job's history (a finished job keeps the ids of meshes
-- deleted since). `source_mesh` / `target_mesh` reference the meshes while the job is enqueued
-- or processing, and are cleared when it finishes (trigger below): so the database itself
-- refuses a job naming a mesh that does not exist (the insert fails: the upload/delete race
-- cannot queue a job on a deleted mesh) and the delete of a mesh an unfinished job uses
-- (the default NO ACTION: the delete fails; answered 409 mesh_in_use), while a finished job never holds a mesh.
ALTER TABLE jobs ADD COLUMN source_mesh TEXT REFERENCES meshes (id);
ALTER TABLE jobs ADD COLUMN target_mesh TEXT REFERENCES meshes (id);

-- Unfinished jobs of an existing store hold their meshes (when they still exist; a job whose
-- mesh is gone fails with mesh_unavailable when it runs, as before).
UPDATE jobs SET source_mesh = source_id WHERE status IN ('enqueued', 'processing')
    AND source_id IN (SELECT id FROM meshes);
UPDATE jobs SET target_mesh = target_id WHERE status IN ('enqueued', 'processing')
    AND target_id IN (SELECT id FROM meshes);

CREATE INDEX jobs_source_mesh ON jobs (source_mesh);
CREATE INDEX jobs_target_mesh ON jobs (target_mesh);

CREATE TRIGGER jobs_release_meshes AFTER UPDATE OF status ON jobs
    WHEN NEW.status IN ('succeeded', 'failed', 'canceled')
        AND (NEW.source_mesh IS NOT NULL OR NEW.target_mesh IS NOT NULL)
BEGIN
    UPDATE jobs SET source_mesh = NULL, target_mesh = NULL WHERE seq = NEW.seq;
END;
