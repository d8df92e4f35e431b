-- airway-booth schema, version 5: where every capture came from (issue 10: a real patient's
-- captures could come from the demo recording and nothing said so).
--
-- source_kind is the kind of source (src/domain/provenance.rs): a device in front of the
-- patient, a recording replayed, the demo recording shipped with the application, or a
-- synthetic sensor; `source` is its JSON description (device name and bus path or serial;
-- recording path and content hash). Rows written by schema version 4 or older keep NULL in
-- both: their source was not recorded, and they are read as unknown (never training data).

ALTER TABLE captures ADD COLUMN source_kind TEXT
    CHECK (source_kind IS NULL OR source_kind IN ('device', 'recording', 'demo', 'synthetic'));
ALTER TABLE captures ADD COLUMN source TEXT
    CHECK ((source IS NULL) = (source_kind IS NULL)
           AND (source IS NULL OR (json_valid(source) AND json_type(source) = 'object'
                                   AND json_extract(source, '$.kind') = source_kind)));
CREATE INDEX captures_by_source_kind ON captures (consultation_id, source_kind);
