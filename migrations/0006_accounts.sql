-- airway-booth schema, version 6: accounts and an audit log that names fields, not values
-- (issue 11: sign-in, roles, erasure).
--
--  * `accounts`: local accounts, one role each, passwords as Argon2id PHC strings (never the
--    password). Disabled accounts keep their row so the audit log's names stay resolvable.
--  * `audit_log` is rebuilt because SQLite cannot alter a CHECK constraint: it gains the
--    actions `sign_in`, `sign_in_failed` (rate limiting reads them back), `erase` and
--    `delete`, and an update may name its changed fields without old values. Entries about
--    `patient_identities` that copied names, birth dates and record numbers are rewritten to
--    the list of fields they set or changed: identifying values live only in
--    `patient_identities`, so erasing that row erases them. Landmark points (derived from
--    the face) are dropped from old entries too; new ones log the scheme and point count.
--  * `patient_erasures`: the fact, date, account and reason of an erasure. Landmark sets and
--    their reviews stay append-only except for the rows of an erased patient, which the
--    erasure deletes in the transaction that records it.

CREATE TABLE accounts (
    id             TEXT PRIMARY KEY CHECK (length(id) = 36),
    name           TEXT NOT NULL UNIQUE CHECK (length(name) BETWEEN 1 AND 64 AND name NOT GLOB '*[^a-z0-9._-]*'),
    role           TEXT NOT NULL CHECK (role IN ('clinician', 'annotator', 'reviewer', 'administrator')),
    password_hash  TEXT NOT NULL CHECK (password_hash GLOB '$argon2id$*'),
    disabled       INTEGER NOT NULL DEFAULT 0 CHECK (disabled IN (0, 1)),
    created_at     TEXT NOT NULL,
    created_by     TEXT NOT NULL CHECK (trim(created_by) <> '')
) STRICT;

CREATE TABLE audit_log_v6 (
    seq         INTEGER PRIMARY KEY AUTOINCREMENT,
    id          TEXT NOT NULL UNIQUE CHECK (length(id) = 36),
    at          TEXT NOT NULL,
    actor       TEXT NOT NULL CHECK (trim(actor) <> ''),
    table_name  TEXT NOT NULL,
    row_id      TEXT NOT NULL,
    action      TEXT NOT NULL CHECK (action IN ('insert', 'update', 'delete', 'erase', 'sign_in', 'sign_in_failed')),
    old_value   TEXT CHECK (old_value IS NULL OR json_valid(old_value)),
    new_value   TEXT CHECK (new_value IS NULL OR json_valid(new_value)),
    CHECK (action <> 'insert' OR old_value IS NULL)
) STRICT;

INSERT INTO audit_log_v6 (seq, id, at, actor, table_name, row_id, action, old_value, new_value)
SELECT seq, id, at, actor, table_name, row_id, action,
       CASE WHEN table_name = 'patient_identities' THEN NULL ELSE old_value END,
       CASE WHEN table_name = 'patient_identities' THEN
           json_object('changed_fields', json((
               SELECT json_group_array(n.key) FROM json_each(a.new_value) n
               WHERE CASE WHEN a.old_value IS NULL THEN n.value IS NOT NULL
                          ELSE n.value IS NOT json_extract(a.old_value, '$."' || n.key || '"') END)))
       WHEN table_name = 'landmark_sets' AND json_valid(new_value) THEN json_remove(new_value, '$.points')
       ELSE new_value END
FROM audit_log a ORDER BY seq;

DROP TRIGGER audit_log_append_only_update;
DROP TRIGGER audit_log_append_only_delete;
DROP TABLE audit_log;
ALTER TABLE audit_log_v6 RENAME TO audit_log;
CREATE INDEX audit_log_by_row ON audit_log (table_name, row_id);
CREATE INDEX audit_log_by_actor ON audit_log (actor, at);

CREATE TRIGGER audit_log_append_only_update BEFORE UPDATE ON audit_log
BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END;
CREATE TRIGGER audit_log_append_only_delete BEFORE DELETE ON audit_log
BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END;

CREATE TABLE patient_erasures (
    patient_id  TEXT PRIMARY KEY REFERENCES patients (id),
    erased_at   TEXT NOT NULL,
    erased_by   TEXT NOT NULL CHECK (trim(erased_by) <> ''),
    reason      TEXT NOT NULL CHECK (trim(reason) <> '')
) STRICT;

DROP TRIGGER landmark_sets_append_only_delete;
CREATE TRIGGER landmark_sets_append_only_delete BEFORE DELETE ON landmark_sets
WHEN NOT EXISTS (
    SELECT 1 FROM captures k JOIN consultations c ON c.id = k.consultation_id
    JOIN patient_erasures e ON e.patient_id = c.patient_id WHERE k.id = OLD.capture_id)
BEGIN SELECT RAISE(ABORT, 'landmark_sets is append-only: add a superseding set instead'); END;

DROP TRIGGER landmark_reviews_append_only_delete;
CREATE TRIGGER landmark_reviews_append_only_delete BEFORE DELETE ON landmark_reviews
WHEN NOT EXISTS (
    SELECT 1 FROM landmark_sets s JOIN captures k ON k.id = s.capture_id
    JOIN consultations c ON c.id = k.consultation_id
    JOIN patient_erasures e ON e.patient_id = c.patient_id WHERE s.id = OLD.landmark_set_id)
BEGIN SELECT RAISE(ABORT, 'landmark_reviews is append-only'); END;
