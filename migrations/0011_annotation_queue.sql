-- airway-booth schema, version 11: the annotation workspace (issue 13). Captures wait in a queue
-- per landmark scheme (flagged in review, or drawn as a quality-control sample); annotators are
-- assigned to them (two for a double-annotated item, blind to each other); their work is
-- recorded as events that name the landmark set saved and the time spent; a disputed double
-- annotation is closed by an adjudication naming the adjudicator and the set in force.
-- Everything is append-only: the status of an item is derived from its events.

-- The site's queue policy; the latest row is in force.
CREATE TABLE annotation_policies (
    id                 TEXT PRIMARY KEY CHECK (length(id) = 36),
    -- Share of the captures not flagged in review drawn into the queue for quality control.
    qc_fraction        REAL NOT NULL CHECK (qc_fraction >= 0 AND qc_fraction <= 1),
    -- Share of new items that go to two annotators.
    double_fraction    REAL NOT NULL CHECK (double_fraction >= 0 AND double_fraction <= 1),
    -- Mean point-to-point error over the outer inter-ocular distance above which the two
    -- annotations of a double item disagree (the item becomes disputed).
    dispute_threshold  REAL NOT NULL CHECK (dispute_threshold > 0),
    recorded_at        TEXT NOT NULL,
    recorded_by        TEXT NOT NULL CHECK (trim(recorded_by) <> '')
) STRICT;

CREATE TABLE annotation_items (
    id                 TEXT PRIMARY KEY CHECK (length(id) = 36),
    capture_id         TEXT NOT NULL REFERENCES captures (id),
    scheme             TEXT NOT NULL CHECK (scheme <> '' AND scheme NOT GLOB '*[^a-z0-9_]*'),
    reason             TEXT NOT NULL CHECK (reason IN ('review_flag', 'quality_sample')),
    double_annotation  INTEGER NOT NULL CHECK (double_annotation IN (0, 1)),
    created_at         TEXT NOT NULL,
    created_by         TEXT NOT NULL CHECK (trim(created_by) <> ''),
    UNIQUE (capture_id, scheme)
) STRICT;

CREATE TABLE annotation_assignments (
    id           TEXT PRIMARY KEY CHECK (length(id) = 36),
    item_id      TEXT NOT NULL REFERENCES annotation_items (id),
    annotator    TEXT NOT NULL CHECK (trim(annotator) <> ''),
    assigned_at  TEXT NOT NULL,
    assigned_by  TEXT NOT NULL CHECK (trim(assigned_by) <> ''),
    UNIQUE (item_id, annotator)
) STRICT;
CREATE INDEX annotation_assignments_by_annotator ON annotation_assignments (annotator);

-- 'saved': a landmark set by the annotator; 'adjudicated': the set in force of a disputed
-- double item, chosen or corrected by a third person.
CREATE TABLE annotation_events (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    item_id          TEXT NOT NULL REFERENCES annotation_items (id),
    kind             TEXT NOT NULL CHECK (kind IN ('started', 'saved', 'adjudicated')),
    actor            TEXT NOT NULL CHECK (trim(actor) <> ''),
    landmark_set_id  TEXT REFERENCES landmark_sets (id),
    seconds_spent    REAL CHECK (seconds_spent IS NULL OR seconds_spent >= 0),
    recorded_at      TEXT NOT NULL,
    CHECK ((kind = 'started') = (landmark_set_id IS NULL))
) STRICT;
CREATE INDEX annotation_events_by_item ON annotation_events (item_id);
CREATE INDEX annotation_events_by_set ON annotation_events (landmark_set_id);

CREATE TRIGGER annotation_policies_append_only_update BEFORE UPDATE ON annotation_policies
BEGIN SELECT RAISE(ABORT, 'annotation_policies is append-only: record a new policy instead'); END;
CREATE TRIGGER annotation_policies_append_only_delete BEFORE DELETE ON annotation_policies
BEGIN SELECT RAISE(ABORT, 'annotation_policies is append-only: record a new policy instead'); END;
CREATE TRIGGER annotation_items_append_only_update BEFORE UPDATE ON annotation_items
BEGIN SELECT RAISE(ABORT, 'annotation_items is append-only'); END;
-- Erasure (store::erasure) removes an erased patient's items with their captures.
CREATE TRIGGER annotation_items_append_only_delete BEFORE DELETE ON annotation_items
WHEN NOT EXISTS (
    SELECT 1 FROM captures k JOIN consultations c ON c.id = k.consultation_id
    JOIN patient_erasures e ON e.patient_id = c.patient_id WHERE k.id = OLD.capture_id)
BEGIN SELECT RAISE(ABORT, 'annotation_items is append-only'); END;
CREATE TRIGGER annotation_assignments_append_only_update BEFORE UPDATE ON annotation_assignments
BEGIN SELECT RAISE(ABORT, 'annotation_assignments is append-only'); END;
CREATE TRIGGER annotation_assignments_append_only_delete BEFORE DELETE ON annotation_assignments
WHEN NOT EXISTS (
    SELECT 1 FROM annotation_items i JOIN captures k ON k.id = i.capture_id
    JOIN consultations c ON c.id = k.consultation_id
    JOIN patient_erasures e ON e.patient_id = c.patient_id WHERE i.id = OLD.item_id)
BEGIN SELECT RAISE(ABORT, 'annotation_assignments is append-only'); END;
CREATE TRIGGER annotation_events_append_only_update BEFORE UPDATE ON annotation_events
BEGIN SELECT RAISE(ABORT, 'annotation_events is append-only'); END;
CREATE TRIGGER annotation_events_append_only_delete BEFORE DELETE ON annotation_events
WHEN NOT EXISTS (
    SELECT 1 FROM annotation_items i JOIN captures k ON k.id = i.capture_id
    JOIN consultations c ON c.id = k.consultation_id
    JOIN patient_erasures e ON e.patient_id = c.patient_id WHERE i.id = OLD.item_id)
BEGIN SELECT RAISE(ABORT, 'annotation_events is append-only'); END;
