-- airway-booth schema, version 13: the booth's calibration (issue 14). Each save is a new
-- version (1, 2, …) with its date and author; the latest is in force. The values (per stream
-- intrinsics, distortion and RMS, the extrinsics between streams) are one JSON document, the
-- same one every recording's manifest carries. Append-only: an older version stays on record
-- for the captures and recordings made under it.

CREATE TABLE booth_calibrations (
    version      INTEGER PRIMARY KEY CHECK (version >= 1),
    calibration  TEXT NOT NULL CHECK (json_valid(calibration) AND json_type(calibration) = 'object'),
    -- Total RMS over every stream's views (pixels), for listing without parsing the JSON.
    rms_px       REAL NOT NULL CHECK (rms_px >= 0),
    note         TEXT NOT NULL DEFAULT '',
    created_at   TEXT NOT NULL,
    created_by   TEXT NOT NULL CHECK (trim(created_by) <> '')
) STRICT;

CREATE TRIGGER booth_calibrations_append_only_update BEFORE UPDATE ON booth_calibrations
BEGIN SELECT RAISE(ABORT, 'booth_calibrations is append-only: save a new version instead'); END;
CREATE TRIGGER booth_calibrations_append_only_delete BEFORE DELETE ON booth_calibrations
BEGIN SELECT RAISE(ABORT, 'booth_calibrations is append-only: save a new version instead'); END;
