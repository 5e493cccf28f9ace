-- Training jobs (issue 14): a job either matches two meshes or learns a model from several.
-- Never edit once released: add a new migration instead.
ALTER TABLE jobs ADD COLUMN kind TEXT NOT NULL DEFAULT 'match' CHECK (kind IN ('match', 'learn'));
