-- airway-booth schema, version 14: "Use in the booth" for the iBUG 68 scheme (issue 13). A
-- 68-point model trained here may replace dlib's .dat of the settings for the booth's
-- tracking and 68-point fit, so booth_landmark_models also takes the ibug68 scheme. SQLite
-- cannot change a CHECK in place: the table is rebuilt with the same rows, index and
-- append-only triggers (nothing refers to it).
DROP TRIGGER booth_landmark_models_append_only_update;
DROP TRIGGER booth_landmark_models_append_only_delete;
CREATE TABLE booth_landmark_models_v14 (
    id          TEXT PRIMARY KEY CHECK (length(id) = 36),
    -- The scheme the model fits: iBUG 68 (the tracking and the 68-point fit on the frontal
    -- stream), frontal 99 on the frontal stream, profile 52 on the profile stream (thesis
    -- fig. 4.3).
    scheme      TEXT NOT NULL CHECK (scheme IN ('ibug68', 'booth_frontal99', 'booth_profile52')),
    model_id    TEXT NOT NULL REFERENCES models (id),
    chosen_at   TEXT NOT NULL,
    chosen_by   TEXT NOT NULL CHECK (trim(chosen_by) <> '')
) STRICT;
INSERT INTO booth_landmark_models_v14 (rowid, id, scheme, model_id, chosen_at, chosen_by)
    SELECT rowid, id, scheme, model_id, chosen_at, chosen_by FROM booth_landmark_models;
DROP INDEX booth_landmark_models_by_scheme;
DROP TABLE booth_landmark_models;
ALTER TABLE booth_landmark_models_v14 RENAME TO booth_landmark_models;
CREATE INDEX booth_landmark_models_by_scheme ON booth_landmark_models (scheme);

CREATE TRIGGER booth_landmark_models_append_only_update BEFORE UPDATE ON booth_landmark_models
BEGIN SELECT RAISE(ABORT, 'booth_landmark_models is append-only: choose another model instead'); END;
CREATE TRIGGER booth_landmark_models_append_only_delete BEFORE DELETE ON booth_landmark_models
BEGIN SELECT RAISE(ABORT, 'booth_landmark_models is append-only: choose another model instead'); END;
