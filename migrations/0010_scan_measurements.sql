-- airway-booth schema, version 10: measurements a reviewer makes on a scan (issue 15): straight
-- and surface distances and angles between points picked on the mesh, in the scan's frame and
-- millimetres. Append-only: removing a measurement records its retraction, so what was
-- measured and by whom stays on record.

CREATE TABLE scan_measurements (
    id           TEXT PRIMARY KEY CHECK (length(id) = 36),
    scan_id      TEXT NOT NULL REFERENCES scans (id),
    kind         TEXT NOT NULL CHECK (kind IN ('distance', 'geodesic', 'angle')),
    -- JSON array of [x, y, z] points (2 for distances, 3 for an angle at the second).
    points       TEXT NOT NULL CHECK (json_valid(points) AND json_type(points) = 'array'),
    value        REAL NOT NULL,
    unit         TEXT NOT NULL CHECK (unit IN ('mm', 'deg')),
    recorded_at  TEXT NOT NULL,
    recorded_by  TEXT NOT NULL CHECK (trim(recorded_by) <> '')
) STRICT;
CREATE INDEX scan_measurements_by_scan ON scan_measurements (scan_id);

CREATE TRIGGER scan_measurements_append_only_update BEFORE UPDATE ON scan_measurements
BEGIN SELECT RAISE(ABORT, 'scan_measurements is append-only: retract a measurement instead'); END;
CREATE TRIGGER scan_measurements_append_only_delete BEFORE DELETE ON scan_measurements
BEGIN SELECT RAISE(ABORT, 'scan_measurements is append-only: retract a measurement instead'); END;

CREATE TABLE scan_measurement_retractions (
    measurement_id  TEXT PRIMARY KEY REFERENCES scan_measurements (id),
    recorded_at     TEXT NOT NULL,
    recorded_by     TEXT NOT NULL CHECK (trim(recorded_by) <> '')
) STRICT;
