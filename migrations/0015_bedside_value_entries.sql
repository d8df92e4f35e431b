-- airway-booth schema, version 15: who entered each measurable bedside value (issue 14). The
-- thyromental distance and the interincisor gap can be measured from the captures (registered
-- depth); the consultation form shows the measurement as a suggestion, and every value saved
-- for these fields records whether it is a measurement a person confirmed (with the colour and
-- depth captures it was measured on and the calibration version, or nominal intrinsics) or a
-- value the person entered (with the suggestion shown at the time, if any). Append-only: the
-- latest entry of a consultation's field is the one in force, the earlier ones stay on record.
-- The capture ids are kept as text without a foreign key: erasing a patient deletes their
-- captures, and the entry still says what the value was measured on.

CREATE TABLE bedside_value_entries (
    id               TEXT PRIMARY KEY CHECK (length(id) = 36),
    consultation_id  TEXT NOT NULL REFERENCES consultations (id),
    field            TEXT NOT NULL CHECK (field IN ('measurements.thyromental_distance_cm',
                                                    'measurements.interincisor_gap_cm')),
    -- The value saved in the consultation (cm); NULL when the field was cleared.
    value_cm         REAL CHECK (value_cm IS NULL OR value_cm >= 0),
    kind             TEXT NOT NULL CHECK (kind IN ('measured', 'entered')),
    -- The measurement (mm): confirmed for 'measured', the suggestion overridden for 'entered'.
    measured_mm      REAL CHECK (measured_mm IS NULL OR measured_mm >= 0),
    colour_capture   TEXT CHECK (colour_capture IS NULL OR length(colour_capture) = 36),
    depth_capture    TEXT CHECK (depth_capture IS NULL OR length(depth_capture) = 36),
    -- IntrinsicsOrigin as JSON: {"kind":"calibrated","version":N} or {"kind":"nominal"}.
    intrinsics       TEXT CHECK (intrinsics IS NULL OR json_valid(intrinsics)),
    entered_at       TEXT NOT NULL,
    entered_by       TEXT NOT NULL CHECK (trim(entered_by) <> ''),
    CHECK (kind = 'entered' OR (value_cm IS NOT NULL AND measured_mm IS NOT NULL
           AND colour_capture IS NOT NULL AND depth_capture IS NOT NULL AND intrinsics IS NOT NULL)),
    CHECK ((measured_mm IS NULL) = (intrinsics IS NULL))
) STRICT;
CREATE INDEX bedside_value_entries_by_consultation ON bedside_value_entries (consultation_id, field);

CREATE TRIGGER bedside_value_entries_append_only_update BEFORE UPDATE ON bedside_value_entries
BEGIN SELECT RAISE(ABORT, 'bedside_value_entries is append-only: record a new entry instead'); END;
CREATE TRIGGER bedside_value_entries_append_only_delete BEFORE DELETE ON bedside_value_entries
BEGIN SELECT RAISE(ABORT, 'bedside_value_entries is append-only: record a new entry instead'); END;
