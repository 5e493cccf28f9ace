-- Training jobs (issue 14): the same as migrations/sqlite/0004.
-- Never edit once released: add a new migration instead.
ALTER TABLE jobs ADD COLUMN kind TEXT NOT NULL DEFAULT 'match' CHECK (kind IN ('match', 'learn'));
