-- The instance (`--instance-name`) whose worker claimed a job's latest attempt; NULL for a
-- job never claimed (and for every job claimed before this step).
ALTER TABLE jobs ADD COLUMN instance TEXT;
