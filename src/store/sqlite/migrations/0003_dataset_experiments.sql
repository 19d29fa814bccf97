-- The experiments a dataset's columns hold one after the other: a JSON array of their
-- sample counts (summing to `n`). NULL, as in every dataset stored before, is one
-- experiment of all `n` samples.
ALTER TABLE datasets ADD COLUMN experiments TEXT;
