-- airway-booth schema, version 1.
--
-- Conventions (see src/store/mod.rs for the reasoning):
--  * Entity keys are UUIDv7 text (src/store/ids.rs), so databases from several sites can be
--    merged without renumbering; `sites` records where each patient was enrolled.
--  * Times are RFC 3339 UTC text with millisecond precision; calendar dates are YYYY-MM-DD.
--  * Booleans are INTEGER 0/1; enumerations are the snake_case text of their JSON form in
--    src/domain, so the database, JSON files and exports spell values identically.
--  * Every table is STRICT (no silent type coercion). CHECK constraints repeat the domain's
--    validation bounds (src/domain/consultation.rs, intubation.rs) as a second line of
--    defence against a bug or a hand-edited row.
--  * Clinical history is append-only: intubation records, consents, landmark sets, reviews,
--    predictions and the audit log are corrected by adding a superseding row; triggers refuse
--    UPDATE and DELETE on them.

CREATE TABLE sites (
    id          TEXT PRIMARY KEY CHECK (length(id) = 36),
    name        TEXT NOT NULL CHECK (trim(name) <> ''),
    is_local    INTEGER NOT NULL CHECK (is_local IN (0, 1)),
    created_at  TEXT NOT NULL
) STRICT;
-- Exactly one site is this installation; imported sites have is_local = 0.
CREATE UNIQUE INDEX sites_one_local ON sites (is_local) WHERE is_local = 1;

CREATE TABLE patients (
    id          TEXT PRIMARY KEY CHECK (length(id) = 36),
    study_id    TEXT NOT NULL UNIQUE CHECK (study_id GLOB 'AB-[0-9A-Z][0-9A-Z][0-9A-Z][0-9A-Z][0-9A-Z][0-9A-Z][0-9A-Z][0-9A-Z][0-9A-Z][0-9A-Z]'),
    sex         TEXT CHECK (sex IN ('female', 'male', 'other')),
    site_id     TEXT NOT NULL REFERENCES sites (id),
    created_at  TEXT NOT NULL,
    created_by  TEXT NOT NULL CHECK (trim(created_by) <> '')
) STRICT;

-- Identifying fields live apart so exports and inter-site exchange can leave this table out.
CREATE TABLE patient_identities (
    patient_id              TEXT PRIMARY KEY REFERENCES patients (id),
    full_name               TEXT NOT NULL CHECK (trim(full_name) <> ''),
    date_of_birth           TEXT CHECK (date_of_birth IS NULL OR date(date_of_birth) = date_of_birth),
    hospital_record_number  TEXT CHECK (hospital_record_number IS NULL OR trim(hospital_record_number) <> '')
) STRICT;

-- Consent history: a withdrawal or correction appends a row that supersedes the previous one.
CREATE TABLE consents (
    id           TEXT PRIMARY KEY CHECK (length(id) = 36),
    patient_id   TEXT NOT NULL REFERENCES patients (id),
    supersedes   TEXT UNIQUE REFERENCES consents (id),
    given        INTEGER NOT NULL CHECK (given IN (0, 1)),
    signed_on    TEXT CHECK (signed_on IS NULL OR date(signed_on) = signed_on),
    taken_by     TEXT CHECK (taken_by IS NULL OR trim(taken_by) <> ''),
    recorded_at  TEXT NOT NULL,
    recorded_by  TEXT NOT NULL CHECK (trim(recorded_by) <> ''),
    CHECK (given = 0 OR (signed_on IS NOT NULL AND taken_by IS NOT NULL))
) STRICT;
CREATE INDEX consents_by_patient ON consents (patient_id);

-- One preoperative visit (thesis section 4.2.2: demographics collected at the consultation).
CREATE TABLE consultations (
    id                              TEXT PRIMARY KEY CHECK (length(id) = 36),
    patient_id                      TEXT NOT NULL REFERENCES patients (id),
    visit_date                      TEXT NOT NULL CHECK (date(visit_date) = visit_date),
    operator                        TEXT NOT NULL CHECK (trim(operator) <> ''),
    stated_age_years                INTEGER CHECK (stated_age_years BETWEEN 0 AND 130),
    dentures                        INTEGER CHECK (dentures IN (0, 1)),
    beard                           INTEGER CHECK (beard IN (0, 1)),
    height_cm                       REAL CHECK (height_cm BETWEEN 50 AND 250),
    weight_kg                       REAL CHECK (weight_kg BETWEEN 2 AND 500),
    previous_difficult_intubation   TEXT CHECK (previous_difficult_intubation IN ('none', 'questionable', 'definite')),
    diseases_associated_with_difficult_intubation INTEGER CHECK (diseases_associated_with_difficult_intubation IN (0, 1)),
    airway_pathology_symptoms       INTEGER CHECK (airway_pathology_symptoms IN (0, 1)),
    created_at                      TEXT NOT NULL,
    created_by                      TEXT NOT NULL CHECK (trim(created_by) <> '')
) STRICT;
CREATE INDEX consultations_by_patient ON consultations (patient_id, visit_date);

-- Bedside tests of thesis section 2.2 (Tables 2.3 and 2.4, section 2.2.6); NULL = not measured.
CREATE TABLE bedside_measurements (
    consultation_id          TEXT PRIMARY KEY REFERENCES consultations (id),
    mallampati_class         INTEGER CHECK (mallampati_class BETWEEN 1 AND 4),
    thyromental_distance_cm  REAL CHECK (thyromental_distance_cm BETWEEN 1 AND 15),
    interincisor_gap_cm      REAL CHECK (interincisor_gap_cm BETWEEN 0 AND 8),
    mandibular_subluxation   TEXT CHECK (mandibular_subluxation IN ('beyond_upper_incisors', 'edge_to_edge', 'behind_upper_incisors')),
    head_neck_movement_deg   REAL CHECK (head_neck_movement_deg BETWEEN 0 AND 180),
    upper_lip_bite_class     TEXT CHECK (upper_lip_bite_class IN ('I', 'II', 'III')),
    neck_circumference_cm    REAL CHECK (neck_circumference_cm BETWEEN 15 AND 80),
    thyrosternal_distance_cm REAL CHECK (thyrosternal_distance_cm BETWEEN 1 AND 20),
    receding_mandible        TEXT CHECK (receding_mandible IN ('normal', 'moderate', 'severe')),
    buck_teeth               TEXT CHECK (buck_teeth IN ('normal', 'moderate', 'severe'))
) STRICT;

-- Peroperative airway management (thesis section 4.2.2, IDS of Table 2.1). Versioned: a
-- correction is version n+1 superseding version n; rows are never updated or deleted.
CREATE TABLE intubation_records (
    id                        TEXT PRIMARY KEY CHECK (length(id) = 36),
    consultation_id           TEXT NOT NULL REFERENCES consultations (id),
    version                   INTEGER NOT NULL CHECK (version >= 1),
    supersedes                TEXT UNIQUE REFERENCES intubation_records (id),
    recorded_at               TEXT NOT NULL,
    recorded_by               TEXT NOT NULL CHECK (trim(recorded_by) <> ''),
    intubation_date           TEXT CHECK (intubation_date IS NULL OR date(intubation_date) = intubation_date),
    attempts                  INTEGER CHECK (attempts BETWEEN 1 AND 20),
    operators                 INTEGER CHECK (operators BETWEEN 1 AND 10),
    alternative_techniques    TEXT CHECK (alternative_techniques IS NULL OR (json_valid(alternative_techniques) AND json_type(alternative_techniques) = 'array')),
    cormack_lehane_grade      TEXT CHECK (cormack_lehane_grade IN ('1', '2a', '2b', '3', '4')),
    blind_intubation_success  INTEGER NOT NULL CHECK (blind_intubation_success IN (0, 1)),
    lifting_force             TEXT CHECK (lifting_force IN ('normal', 'increased')),
    laryngeal_pressure        TEXT CHECK (laryngeal_pressure IN ('not_applied', 'sellick_only', 'applied')),
    vocal_cords               TEXT CHECK (vocal_cords IN ('abducted', 'adducted', 'not_visible')),
    impossible_intubation     INTEGER NOT NULL CHECK (impossible_intubation IN (0, 1)),
    mask_ventilation          TEXT CHECK (mask_ventilation IN ('easy', 'with_adjuvant', 'difficult', 'impossible')),
    blade_kind                TEXT CHECK (blade_kind IN ('macintosh', 'miller', 'mc_coy', 'hyperangulated', 'other')),
    blade_size                INTEGER CHECK (blade_size BETWEEN 0 AND 5),
    intubator_training_years  INTEGER CHECK (intubator_training_years BETWEEN 0 AND 60),
    accessories               TEXT NOT NULL CHECK (json_valid(accessories) AND json_type(accessories) = 'array'),
    airway_injuries           TEXT NOT NULL CHECK (json_valid(airway_injuries) AND json_type(airway_injuries) = 'array'),
    notes                     TEXT,
    UNIQUE (consultation_id, version),
    CHECK ((version = 1) = (supersedes IS NULL)),
    CHECK ((blade_kind IS NULL) = (blade_size IS NULL)),
    CHECK (operators IS NULL OR attempts IS NULL OR operators <= attempts),
    CHECK (NOT (blind_intubation_success = 1 AND impossible_intubation = 1))
) STRICT;

-- Content-addressed files under <data-dir>/media/ (src/store/media.rs).
CREATE TABLE media (
    sha256      TEXT PRIMARY KEY CHECK (length(sha256) = 64 AND sha256 NOT GLOB '*[^0-9a-f]*'),
    mime        TEXT NOT NULL CHECK (mime GLOB '?*/?*'),
    size_bytes  INTEGER NOT NULL CHECK (size_bytes >= 0),
    width       INTEGER CHECK (width > 0),
    height      INTEGER CHECK (height > 0),
    created_at  TEXT NOT NULL,
    CHECK ((width IS NULL) = (height IS NULL))
) STRICT;

-- One stored frame of one stream at one protocol step (thesis section 4.2.1: frontal and
-- profile cameras and a depth sensor, guided through poses). frame_time_us is the frame's
-- timestamp on the capture session clock, used to pair frames across streams.
CREATE TABLE captures (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    consultation_id  TEXT NOT NULL REFERENCES consultations (id),
    protocol_step    TEXT NOT NULL CHECK (protocol_step <> '' AND protocol_step NOT GLOB '*[^a-z0-9_]*'),
    stream_role      TEXT NOT NULL CHECK (stream_role <> '' AND stream_role NOT GLOB '*[^a-z0-9_]*'),
    media_sha256     TEXT NOT NULL REFERENCES media (sha256),
    frame_time_us    INTEGER NOT NULL CHECK (frame_time_us >= 0),
    captured_at      TEXT NOT NULL,
    captured_by      TEXT NOT NULL CHECK (trim(captured_by) <> ''),
    quality          TEXT NOT NULL CHECK (json_valid(quality) AND json_type(quality) = 'object')
) STRICT;
CREATE INDEX captures_by_consultation ON captures (consultation_id, protocol_step, stream_role);
CREATE INDEX captures_by_media ON captures (media_sha256);

-- Trained or installed models (landmark regressors, classifiers). The file is either stored
-- as media or, for third-party files installed by the system, referenced by path.
CREATE TABLE models (
    id             TEXT PRIMARY KEY CHECK (length(id) = 36),
    kind           TEXT NOT NULL CHECK (kind <> '' AND kind NOT GLOB '*[^a-z0-9_]*'),
    version        INTEGER NOT NULL CHECK (version >= 1),
    parameters     TEXT NOT NULL CHECK (json_valid(parameters) AND json_type(parameters) = 'object'),
    metrics        TEXT NOT NULL CHECK (json_valid(metrics) AND json_type(metrics) = 'object'),
    file_sha256    TEXT REFERENCES media (sha256),
    external_path  TEXT CHECK (external_path IS NULL OR external_path <> ''),
    created_at     TEXT NOT NULL,
    created_by     TEXT NOT NULL CHECK (trim(created_by) <> ''),
    UNIQUE (kind, version),
    CHECK (file_sha256 IS NULL OR external_path IS NULL)
) STRICT;

-- Landmarks on one capture (thesis section 1.3; Figure 1.5's 68-point scheme and others).
-- Automatic sets name the model, manual sets the annotator; a correction supersedes the set
-- it corrects, so every annotator's work is kept for inter-annotator analysis.
-- points: JSON array of {"x": px, "y": px, "visibility": "visible"|"occluded"|"absent"}.
CREATE TABLE landmark_sets (
    id           TEXT PRIMARY KEY CHECK (length(id) = 36),
    capture_id   TEXT NOT NULL REFERENCES captures (id),
    scheme       TEXT NOT NULL CHECK (scheme <> '' AND scheme NOT GLOB '*[^a-z0-9_]*'),
    source       TEXT NOT NULL CHECK (source IN ('auto', 'manual')),
    model_id     TEXT REFERENCES models (id),
    annotator    TEXT CHECK (annotator IS NULL OR trim(annotator) <> ''),
    supersedes   TEXT REFERENCES landmark_sets (id),
    created_at   TEXT NOT NULL,
    point_count  INTEGER NOT NULL CHECK (point_count >= 1),
    points       TEXT NOT NULL CHECK (json_valid(points) AND json_type(points) = 'array' AND json_array_length(points) = point_count),
    CHECK ((source = 'auto' AND model_id IS NOT NULL) OR (source = 'manual' AND annotator IS NOT NULL))
) STRICT;
CREATE INDEX landmark_sets_by_capture ON landmark_sets (capture_id, scheme);

-- Review of a landmark set by a second person before it may enter a training set.
CREATE TABLE landmark_reviews (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    landmark_set_id  TEXT NOT NULL REFERENCES landmark_sets (id),
    reviewer         TEXT NOT NULL CHECK (trim(reviewer) <> ''),
    verdict          TEXT NOT NULL CHECK (verdict IN ('accepted', 'rejected')),
    comment          TEXT,
    reviewed_at      TEXT NOT NULL
) STRICT;
CREATE INDEX landmark_reviews_by_set ON landmark_reviews (landmark_set_id);

-- A model's output for one consultation (thesis section 4.3.3 classes).
CREATE TABLE predictions (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    consultation_id  TEXT NOT NULL REFERENCES consultations (id),
    model_id         TEXT NOT NULL REFERENCES models (id),
    predicted_label  TEXT CHECK (predicted_label IN ('easy', 'intermediate', 'difficult')),
    score            REAL,
    outputs          TEXT NOT NULL CHECK (json_valid(outputs) AND json_type(outputs) = 'object'),
    input_captures   TEXT NOT NULL CHECK (json_valid(input_captures) AND json_type(input_captures) = 'array'),
    created_at       TEXT NOT NULL,
    created_by       TEXT NOT NULL CHECK (trim(created_by) <> '')
) STRICT;
CREATE INDEX predictions_by_consultation ON predictions (consultation_id);

-- Fused 3D scans of a consultation (thesis section 5.3, Kinect Fusion): the mesh is media,
-- the depth captures it was fused from are listed by id.
CREATE TABLE scans (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    consultation_id  TEXT NOT NULL REFERENCES consultations (id),
    media_sha256     TEXT NOT NULL REFERENCES media (sha256),
    method           TEXT NOT NULL CHECK (method <> '' AND method NOT GLOB '*[^a-z0-9_]*'),
    parameters       TEXT NOT NULL CHECK (json_valid(parameters) AND json_type(parameters) = 'object'),
    source_captures  TEXT NOT NULL CHECK (json_valid(source_captures) AND json_type(source_captures) = 'array'),
    created_at       TEXT NOT NULL,
    created_by       TEXT NOT NULL CHECK (trim(created_by) <> '')
) STRICT;
CREATE INDEX scans_by_consultation ON scans (consultation_id);

-- Who changed what, written in the same transaction as the change. `seq` orders entries on
-- this site; `id` identifies them across sites.
CREATE TABLE audit_log (
    seq         INTEGER PRIMARY KEY AUTOINCREMENT,
    id          TEXT NOT NULL UNIQUE CHECK (length(id) = 36),
    at          TEXT NOT NULL,
    actor       TEXT NOT NULL CHECK (trim(actor) <> ''),
    table_name  TEXT NOT NULL,
    row_id      TEXT NOT NULL,
    action      TEXT NOT NULL CHECK (action IN ('insert', 'update')),
    old_value   TEXT CHECK (old_value IS NULL OR json_valid(old_value)),
    new_value   TEXT CHECK (new_value IS NULL OR json_valid(new_value)),
    CHECK ((action = 'insert') = (old_value IS NULL))
) STRICT;
CREATE INDEX audit_log_by_row ON audit_log (table_name, row_id);

CREATE TRIGGER intubation_records_append_only_update BEFORE UPDATE ON intubation_records
BEGIN SELECT RAISE(ABORT, 'intubation_records is append-only: add a new version instead'); END;
CREATE TRIGGER intubation_records_append_only_delete BEFORE DELETE ON intubation_records
BEGIN SELECT RAISE(ABORT, 'intubation_records is append-only: add a new version instead'); END;
CREATE TRIGGER consents_append_only_update BEFORE UPDATE ON consents
BEGIN SELECT RAISE(ABORT, 'consents is append-only: add a superseding consent instead'); END;
CREATE TRIGGER consents_append_only_delete BEFORE DELETE ON consents
BEGIN SELECT RAISE(ABORT, 'consents is append-only: add a superseding consent instead'); END;
CREATE TRIGGER landmark_sets_append_only_update BEFORE UPDATE ON landmark_sets
BEGIN SELECT RAISE(ABORT, 'landmark_sets is append-only: add a superseding set instead'); END;
CREATE TRIGGER landmark_sets_append_only_delete BEFORE DELETE ON landmark_sets
BEGIN SELECT RAISE(ABORT, 'landmark_sets is append-only: add a superseding set instead'); END;
CREATE TRIGGER landmark_reviews_append_only_update BEFORE UPDATE ON landmark_reviews
BEGIN SELECT RAISE(ABORT, 'landmark_reviews is append-only'); END;
CREATE TRIGGER landmark_reviews_append_only_delete BEFORE DELETE ON landmark_reviews
BEGIN SELECT RAISE(ABORT, 'landmark_reviews is append-only'); END;
CREATE TRIGGER predictions_append_only_update BEFORE UPDATE ON predictions
BEGIN SELECT RAISE(ABORT, 'predictions is append-only'); END;
CREATE TRIGGER predictions_append_only_delete BEFORE DELETE ON predictions
BEGIN SELECT RAISE(ABORT, 'predictions is append-only'); END;
CREATE TRIGGER audit_log_append_only_update BEFORE UPDATE ON audit_log
BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END;
CREATE TRIGGER audit_log_append_only_delete BEFORE DELETE ON audit_log
BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END;
