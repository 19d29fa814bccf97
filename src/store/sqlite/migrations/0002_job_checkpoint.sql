-- A running job's optimizer state, saved so a later attempt resumes from it; cleared when
-- the job ends.
ALTER TABLE jobs ADD COLUMN checkpoint BLOB;
