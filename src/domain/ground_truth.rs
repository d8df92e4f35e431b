//! Ground-truth class of an intubation, exactly as thesis section 4.3.3 ("Class definitions")
//! combines Adnet's IDS with the Cormack–Lehane definition of difficult laryngoscopy:
//!
//! - easy: IDS = 0 (which implies grade I and success at the first attempt);
//! - intermediate: 0 < IDS ≤ 5 and laryngoscopic grade smaller than III;
//! - difficult: IDS > 5, or laryngoscopic grade III or IV.
//!
//! How missing data is resolved (the thesis' form was often incomplete):
//! - grade III/IV makes the intubation difficult even when the IDS is missing or ≤ 5;
//! - an impossible intubation (IDS = ∞) is difficult;
//! - IDS = 0 is easy on its own, as the definition says (a recorded grade III/IV still wins);
//! - 0 < IDS ≤ 5 with no recorded grade is unlabeled: the grade could be III, which would make
//!   it difficult, so no label is safer than a guessed one (this only happens after a blind
//!   intubation, the one case where the IDS is computable without the grade);
//! - no IDS and no grade III/IV → unlabeled.

use serde::{Deserialize, Serialize};

use super::intubation::{field, CormackLehane, DifficultyDegree, Ids, IntubationRecord};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroundTruthLabel {
    Easy,
    Intermediate,
    Difficult,
    /// Not enough ground truth to assign a class; excluded from training and evaluation.
    Unlabeled,
}

/// The label for an IDS (if computable) and the first oral attempt's grade (if recorded).
pub fn ground_truth_label(ids: Option<Ids>, grade: Option<CormackLehane>) -> GroundTruthLabel {
    let difficult_view = grade.is_some_and(CormackLehane::is_difficult_laryngoscopy);
    match ids {
        _ if difficult_view => GroundTruthLabel::Difficult,
        Some(ids) if ids.exceeds_five() => GroundTruthLabel::Difficult,
        Some(Ids::Points(0)) => GroundTruthLabel::Easy,
        Some(Ids::Points(_)) if grade.is_some() => GroundTruthLabel::Intermediate,
        Some(_) | None => GroundTruthLabel::Unlabeled,
    }
}

impl IntubationRecord {
    /// The thesis 4.3.3 label of this record.
    pub fn ground_truth_label(&self) -> GroundTruthLabel {
        ground_truth_label(self.ids().ok(), self.cormack_lehane_grade)
    }

    /// The IDS, its degree, the label and the rule that gave it, and what is missing: what
    /// the ground-truth form and `intubation show` display.
    pub fn ground_truth(&self) -> GroundTruth {
        let ids = self.ids();
        let grade = self.cormack_lehane_grade;
        let label = ground_truth_label(ids.as_ref().ok().copied(), grade);
        let ids_missing = ids.as_ref().err().cloned().unwrap_or_default();
        let difficult_view = grade.is_some_and(CormackLehane::is_difficult_laryngoscopy);
        let (rule, label_missing) = match ids {
            _ if difficult_view && ids.is_err() => (
                "Cormack\u{2013}Lehane grade III or IV is a difficult laryngoscopy: difficult even without an IDS",
                Vec::new(),
            ),
            _ if difficult_view => (
                "Cormack\u{2013}Lehane grade III or IV is a difficult laryngoscopy: difficult whatever the IDS",
                Vec::new(),
            ),
            Ok(Ids::Impossible) => ("Impossible intubation (IDS = \u{221e}) is difficult", Vec::new()),
            Ok(ids) if ids.exceeds_five() => ("IDS > 5 is difficult", Vec::new()),
            Ok(Ids::Points(0)) => ("IDS = 0 is easy", Vec::new()),
            Ok(_) if grade.is_some() => (
                "0 < IDS \u{2264} 5 with a grade below III is intermediate",
                Vec::new(),
            ),
            Ok(_) => (
                "0 < IDS \u{2264} 5 but no Cormack\u{2013}Lehane grade: grade III or IV would make it difficult",
                vec![field::CORMACK_LEHANE],
            ),
            Err(_) if grade.is_some() => (
                "no IDS and a grade below III: the IDS decides the class",
                ids_missing.clone(),
            ),
            Err(_) => (
                "neither an IDS nor a Cormack\u{2013}Lehane grade III or IV",
                ids_missing.clone(),
            ),
        };
        let ids = ids.ok();
        GroundTruth {
            ids,
            degree: ids.map(Ids::difficulty),
            label,
            rule,
            ids_missing,
            label_missing,
        }
    }
}

/// Everything derived from one intubation record (Tables 2.1, 2.2 and section 4.3.3).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct GroundTruth {
    pub ids: Option<Ids>,
    /// Table 2.2, when the IDS is computable.
    pub degree: Option<DifficultyDegree>,
    pub label: GroundTruthLabel,
    /// The branch of the 4.3.3 definition that gave the label, in words.
    pub rule: &'static str,
    /// Fields the IDS needs that are not recorded (JSON names; see [`field::label`]).
    pub ids_missing: Vec<&'static str>,
    /// Fields whose entry could label an unlabeled record (empty once labeled).
    pub label_missing: Vec<&'static str>,
}

impl DifficultyDegree {
    /// Table 2.2's wording.
    pub fn title(self) -> &'static str {
        match self {
            DifficultyDegree::Easy => "Easy intubation",
            DifficultyDegree::SlightDifficulty => "Slight difficulty",
            DifficultyDegree::ModerateToMajorDifficulty => "Moderate to major difficulty",
            DifficultyDegree::Impossible => "Impossible intubation",
        }
    }
}

impl GroundTruthLabel {
    pub fn title(self) -> &'static str {
        match self {
            GroundTruthLabel::Easy => "easy",
            GroundTruthLabel::Intermediate => "intermediate",
            GroundTruthLabel::Difficult => "difficult",
            GroundTruthLabel::Unlabeled => "unlabeled",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::intubation::{LaryngealPressure, LiftingForce, VocalCords};
    use CormackLehane::*;
    use GroundTruthLabel::*;

    #[test]
    fn every_branch_of_the_definition() {
        let cases: &[(Option<Ids>, Option<CormackLehane>, GroundTruthLabel, &str)] = &[
            (Some(Ids::Points(0)), Some(Grade1), Easy, "IDS 0, grade I"),
            (
                Some(Ids::Points(0)),
                None,
                Easy,
                "IDS 0 alone (blind success)",
            ),
            (
                Some(Ids::Points(1)),
                Some(Grade2a),
                Intermediate,
                "IDS 1, grade IIa",
            ),
            (
                Some(Ids::Points(5)),
                Some(Grade2b),
                Intermediate,
                "IDS 5 is still ≤ 5",
            ),
            (
                Some(Ids::Points(5)),
                Some(Grade1),
                Intermediate,
                "IDS 5, grade I",
            ),
            (
                Some(Ids::Points(6)),
                Some(Grade1),
                Difficult,
                "IDS 6 > 5 with a good view",
            ),
            (
                Some(Ids::Points(6)),
                None,
                Difficult,
                "IDS 6, grade missing",
            ),
            (
                Some(Ids::Points(2)),
                Some(Grade3),
                Difficult,
                "IDS ≤ 5 but grade III",
            ),
            (
                Some(Ids::Points(3)),
                Some(Grade4),
                Difficult,
                "IDS ≤ 5 but grade IV",
            ),
            (
                Some(Ids::Points(0)),
                Some(Grade3),
                Difficult,
                "blind success, oral view III",
            ),
            (
                Some(Ids::Impossible),
                None,
                Difficult,
                "impossible intubation",
            ),
            (
                Some(Ids::Impossible),
                Some(Grade2a),
                Difficult,
                "impossible despite view IIa",
            ),
            (None, Some(Grade3), Difficult, "IDS missing, grade III"),
            (None, Some(Grade4), Difficult, "IDS missing, grade IV"),
            (None, Some(Grade1), Unlabeled, "IDS missing, grade I"),
            (None, Some(Grade2b), Unlabeled, "IDS missing, grade IIb"),
            (None, None, Unlabeled, "nothing recorded"),
            (
                Some(Ids::Points(3)),
                None,
                Unlabeled,
                "0 < IDS ≤ 5 with grade unknown",
            ),
        ];
        for &(ids, grade, expected, case) in cases {
            assert_eq!(ground_truth_label(ids, grade), expected, "{case}");
        }
    }

    #[test]
    fn a_record_with_grade_3_and_missing_ids_fields_is_difficult() {
        let record = IntubationRecord {
            cormack_lehane_grade: Some(Grade3),
            ..IntubationRecord::default()
        };
        assert!(record.ids().is_err());
        assert_eq!(record.ground_truth_label(), Difficult);
    }

    #[test]
    fn a_complete_record_is_labeled_from_its_ids() {
        // Two attempts by one operator, grade IIb, normal force, no pressure, abducted cords:
        // IDS = N1 (1) + N4 (2 − 1 = 1) = 2 → intermediate.
        let record = IntubationRecord {
            attempts: Some(2),
            operators: Some(1),
            alternative_techniques: Some(vec![]),
            cormack_lehane_grade: Some(Grade2b),
            lifting_force: Some(LiftingForce::Normal),
            laryngeal_pressure: Some(LaryngealPressure::NotApplied),
            vocal_cords: Some(VocalCords::Abducted),
            ..IntubationRecord::default()
        };
        assert_eq!(record.ids(), Ok(Ids::Points(2)));
        assert_eq!(record.ground_truth_label(), Intermediate);
        let impossible = IntubationRecord {
            impossible_intubation: true,
            ..record
        };
        assert_eq!(impossible.ground_truth_label(), Difficult);
    }

    #[test]
    fn the_summary_names_the_rule_and_what_would_label_the_record() {
        use crate::domain::intubation::field;
        // Grade III with no IDS item: the Cormack-only rule of 4.3.3.
        let grade_only = IntubationRecord {
            cormack_lehane_grade: Some(Grade3),
            ..IntubationRecord::default()
        };
        let truth = grade_only.ground_truth();
        assert_eq!(
            (truth.ids, truth.degree, truth.label),
            (None, None, Difficult)
        );
        assert!(truth.rule.contains("even without an IDS"), "{}", truth.rule);
        assert!(truth.label_missing.is_empty());
        assert_eq!(truth.ids_missing.len(), 6, "{:?}", truth.ids_missing);

        // Grade IIa with nothing else: no label until the IDS items are entered.
        let grade_2a = IntubationRecord {
            cormack_lehane_grade: Some(Grade2a),
            attempts: Some(1),
            ..IntubationRecord::default()
        };
        let truth = grade_2a.ground_truth();
        assert_eq!(truth.label, Unlabeled);
        assert_eq!(
            field::needs(&truth.label_missing),
            "needs Number of operators, Alternative techniques, Lifting force, Laryngeal pressure, Vocal cords"
        );

        // Blind success after two attempts without a grade: IDS 1, the grade would decide.
        let blind = IntubationRecord {
            attempts: Some(2),
            operators: Some(1),
            alternative_techniques: Some(vec![]),
            blind_intubation_success: true,
            lifting_force: Some(LiftingForce::Normal),
            laryngeal_pressure: Some(LaryngealPressure::NotApplied),
            vocal_cords: Some(VocalCords::NotVisible),
            ..IntubationRecord::default()
        };
        let truth = blind.ground_truth();
        assert_eq!((truth.ids, truth.label), (Some(Ids::Points(1)), Unlabeled));
        assert_eq!(
            truth.degree,
            Some(crate::domain::DifficultyDegree::SlightDifficulty)
        );
        assert_eq!(
            field::needs(&truth.label_missing),
            "needs Cormack\u{2013}Lehane grade"
        );
    }
}
