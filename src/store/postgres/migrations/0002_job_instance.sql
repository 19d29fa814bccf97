-- The instance (`--instance-name`) whose worker claimed a job's latest attempt, as SQLite's
-- step 0004; NULL for a job never claimed.
ALTER TABLE jobs ADD COLUMN instance TEXT;
