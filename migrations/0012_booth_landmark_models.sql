-- airway-booth schema, version 12: which trained landmark model the booth fits per scheme
-- (issue 13, "Use in the booth"). Append-only: the latest row of a scheme is in force, so the
-- history of which model version landmarked which period stays readable; every landmark set
-- the booth stores names its model row itself (landmark_sets.model_id).
CREATE TABLE booth_landmark_models (
    id          TEXT PRIMARY KEY CHECK (length(id) = 36),
    -- The booth template the model fits: frontal 99 on the frontal stream, profile 52 on the
    -- profile stream (thesis fig. 4.3).
    scheme      TEXT NOT NULL CHECK (scheme IN ('booth_frontal99', 'booth_profile52')),
    model_id    TEXT NOT NULL REFERENCES models (id),
    chosen_at   TEXT NOT NULL,
    chosen_by   TEXT NOT NULL CHECK (trim(chosen_by) <> '')
) STRICT;
CREATE INDEX booth_landmark_models_by_scheme ON booth_landmark_models (scheme);

CREATE TRIGGER booth_landmark_models_append_only_update BEFORE UPDATE ON booth_landmark_models
BEGIN SELECT RAISE(ABORT, 'booth_landmark_models is append-only: choose another model instead'); END;
CREATE TRIGGER booth_landmark_models_append_only_delete BEFORE DELETE ON booth_landmark_models
BEGIN SELECT RAISE(ABORT, 'booth_landmark_models is append-only: choose another model instead'); END;
