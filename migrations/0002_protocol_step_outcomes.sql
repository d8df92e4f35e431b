-- airway-booth schema, version 2: how each booth protocol step of a consultation ended.
--
-- A step is captured automatically, captured manually (with the operator's reason) or skipped
-- (with a reason); the protocol session resumes an interrupted consultation from these rows
-- (src/protocol/session.rs). A retake appends an outcome that supersedes the previous one for
-- the same step, and the captures it stores name their outcome, so the captures in force are
-- those of the outcomes in force while retaken frames stay on record.

CREATE TABLE protocol_step_outcomes (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    consultation_id  TEXT NOT NULL REFERENCES consultations (id),
    protocol_step    TEXT NOT NULL CHECK (protocol_step <> '' AND protocol_step NOT GLOB '*[^a-z0-9_]*'),
    outcome          TEXT NOT NULL CHECK (outcome IN ('captured', 'captured_manually', 'skipped')),
    reason           TEXT CHECK (reason IS NULL OR trim(reason) <> ''),
    supersedes       TEXT UNIQUE REFERENCES protocol_step_outcomes (id),
    recorded_at      TEXT NOT NULL,
    recorded_by      TEXT NOT NULL CHECK (trim(recorded_by) <> ''),
    CHECK ((outcome = 'captured') = (reason IS NULL))
) STRICT;
CREATE INDEX protocol_step_outcomes_by_consultation ON protocol_step_outcomes (consultation_id, protocol_step);

-- Captures taken at a step name the outcome they belong to (NULL for captures stored outside
-- a protocol session, and for rows written by schema version 1).
ALTER TABLE captures ADD COLUMN step_outcome_id TEXT REFERENCES protocol_step_outcomes (id);

CREATE TRIGGER protocol_step_outcomes_append_only_update BEFORE UPDATE ON protocol_step_outcomes
BEGIN SELECT RAISE(ABORT, 'protocol_step_outcomes is append-only: record a retake instead'); END;
CREATE TRIGGER protocol_step_outcomes_append_only_delete BEFORE DELETE ON protocol_step_outcomes
BEGIN SELECT RAISE(ABORT, 'protocol_step_outcomes is append-only: record a retake instead'); END;
