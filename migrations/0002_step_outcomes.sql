-- How each step of the booth protocol ended for a consultation (thesis 4.2.1): captured
-- automatically, captured by hand with a reason, skipped with a reason, a retake requested,
-- accepted or flagged for annotation at review. Append-only: the latest row of a step is its
-- state, earlier rows are its history; an interrupted consultation resumes at the first step
-- whose latest row does not close it.
CREATE TABLE step_outcomes (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    consultation_id  TEXT NOT NULL REFERENCES consultations (id),
    protocol_id      TEXT NOT NULL CHECK (protocol_id <> ''),
    protocol_step    TEXT NOT NULL CHECK (protocol_step <> '' AND protocol_step NOT GLOB '*[^a-z0-9_]*'),
    outcome          TEXT NOT NULL CHECK (outcome IN ('captured', 'captured_manually', 'skipped',
                                                      'retake_requested', 'accepted', 'flagged_for_annotation')),
    reason           TEXT CHECK (reason IS NULL OR trim(reason) <> ''),
    recorded_at      TEXT NOT NULL,
    recorded_by      TEXT NOT NULL CHECK (trim(recorded_by) <> ''),
    CHECK (outcome NOT IN ('captured_manually', 'skipped') OR reason IS NOT NULL)
) STRICT;
CREATE INDEX step_outcomes_by_consultation ON step_outcomes (consultation_id, protocol_step, recorded_at);
