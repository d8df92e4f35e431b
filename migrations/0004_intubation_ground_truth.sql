-- airway-booth schema, version 4: the post-operative ground-truth form (issue 10). The form
-- records the time of the intubation and who intubated (thesis 4.2.2: "years of training of
-- intubator"), and a correction says why it was made.
--
-- intubation_records stays append-only (triggers of 0001): adding columns changes no row.
-- Versions written before this migration have no correction reason; from now on the store
-- refuses a version n > 1 without one, and so does the trigger below.

ALTER TABLE intubation_records ADD COLUMN intubation_time TEXT
    CHECK (intubation_time IS NULL OR (length(intubation_time) = 5 AND time(intubation_time || ':00') = intubation_time || ':00'));
ALTER TABLE intubation_records ADD COLUMN intubator TEXT
    CHECK (intubator IS NULL OR trim(intubator) <> '');
ALTER TABLE intubation_records ADD COLUMN correction_reason TEXT
    CHECK (correction_reason IS NULL OR trim(correction_reason) <> '');

CREATE TRIGGER intubation_records_correction_needs_reason BEFORE INSERT ON intubation_records
WHEN NEW.version > 1 AND NEW.correction_reason IS NULL
BEGIN SELECT RAISE(ABORT, 'a corrected intubation record (version > 1) needs a correction reason'); END;

-- The ground-truth worklist lists consultations oldest visit first.
CREATE INDEX consultations_by_visit_date ON consultations (visit_date);
