-- airway-booth schema, version 3: the review of a captured protocol step (issue: the review
-- screen accepts a step's captures or sends them to the annotators). Append-only: the latest
-- review of an outcome is its verdict; a retake creates a new outcome, which starts unreviewed.

CREATE TABLE protocol_step_reviews (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    step_outcome_id  TEXT NOT NULL REFERENCES protocol_step_outcomes (id),
    verdict          TEXT NOT NULL CHECK (verdict IN ('accepted', 'flagged_for_annotation')),
    note             TEXT CHECK (note IS NULL OR trim(note) <> ''),
    recorded_at      TEXT NOT NULL,
    recorded_by      TEXT NOT NULL CHECK (trim(recorded_by) <> '')
) STRICT;
CREATE INDEX protocol_step_reviews_by_outcome ON protocol_step_reviews (step_outcome_id);

CREATE TRIGGER protocol_step_reviews_append_only_update BEFORE UPDATE ON protocol_step_reviews
BEGIN SELECT RAISE(ABORT, 'protocol_step_reviews is append-only: record a new review instead'); END;
CREATE TRIGGER protocol_step_reviews_append_only_delete BEFORE DELETE ON protocol_step_reviews
BEGIN SELECT RAISE(ABORT, 'protocol_step_reviews is append-only: record a new review instead'); END;
