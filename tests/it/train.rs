//! Training on and predicting from the stored cohort (`predict::service`): consultations with
//! ground truth and landmarked captures in a real SQLite store, the feature pipeline, the
//! thesis protocol, the registered model, and one consultation's prediction.

use std::collections::BTreeMap;

use chrono::NaiveDate;
use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use airway_booth::domain::{
    BedsideAssessment, BedsideMeasurements, CaptureSource, Consent, Consultation, CormackLehane,
    Identity, IntubationRecord, LaryngealPressure, LiftingForce, MallampatiClass, Patient, StudyId,
    VocalCords,
};
use airway_booth::morphometry::ConsultationShapes;
use airway_booth::predict::cohort::{DifficultyLabel, Scenario, DEMO_BANNER};
use airway_booth::predict::demo_shapes::DemoShapeSpec;
use airway_booth::predict::forest::ImportanceMeasure;
use airway_booth::predict::protocol::{KGrid, ProtocolConfig, ThresholdMethod};
use airway_booth::predict::service::{
    self, PredictionAvailability, ServiceError, TrainRequest, TrainStage, TrainingData,
};
use airway_booth::protocol::StepOutcome;
use airway_booth::store::captures::NewCapture;
use airway_booth::store::landmarks::{LandmarkPoint, LandmarkSource, NewLandmarkSet, Visibility};
use airway_booth::store::{DataDir, RowId, Store};

const ACTOR: &str = "dr.martin";

fn temp_store() -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&DataDir::at(dir.path())).unwrap();
    (dir, store)
}

/// A small but real protocol: 40 trees, every k of the (short) feature list, 2 threads.
fn small_config(partitions: usize) -> ProtocolConfig {
    ProtocolConfig {
        partitions,
        n_trees: 40,
        k_grid: KGrid {
            start: 20,
            stop: 20,
            step: 10,
        },
        max_features_factors: vec![1.0],
        importance: ImportanceMeasure::BalancedError,
        seed: 3,
        ..ProtocolConfig::default()
    }
}

/// An intubation record whose thesis 4.3.3 label is `label`: IDS 0 with grade I (easy), IDS 1
/// from grade IIa (intermediate), grade III (difficult).
fn intubation_for(label: DifficultyLabel) -> IntubationRecord {
    let grade = match label {
        DifficultyLabel::Easy => CormackLehane::Grade1,
        DifficultyLabel::Intermediate => CormackLehane::Grade2a,
        DifficultyLabel::Difficult => CormackLehane::Grade3,
    };
    IntubationRecord {
        attempts: Some(1),
        operators: Some(1),
        alternative_techniques: Some(vec![]),
        cormack_lehane_grade: Some(grade),
        lifting_force: Some(LiftingForce::Normal),
        laryngeal_pressure: Some(LaryngealPressure::NotApplied),
        vocal_cords: Some(VocalCords::Abducted),
        ..IntubationRecord::default()
    }
}

fn png_bytes(image: impl Into<image::DynamicImage>) -> Vec<u8> {
    let mut bytes = Vec::new();
    image
        .into()
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .unwrap();
    bytes
}

fn tiny_png() -> Vec<u8> {
    png_bytes(image::RgbImage::from_pixel(4, 4, image::Rgb([90, 60, 50])))
}

/// Enrols one consenting patient with a consultation whose captures carry `shapes` as manual
/// 68-point landmark sets, and (when given) the intubation that labels it.
fn enrol(store: &mut Store, shapes: &ConsultationShapes, label: Option<DifficultyLabel>) -> RowId {
    enrol_from(store, shapes, label, &camera())
}

/// The booth's description of a frontal webcam, the source of the fixtures' captures.
fn camera() -> CaptureSource {
    CaptureSource::Device {
        spec: "/dev/video0".into(),
        description: "HD Pro Webcam C920 (usb-0000:00:14.0-1)".into(),
    }
}

/// [`enrol`] with captures stored as coming from `source`.
fn enrol_from(
    store: &mut Store,
    shapes: &ConsultationShapes,
    label: Option<DifficultyLabel>,
    source: &CaptureSource,
) -> RowId {
    enrol_with(store, shapes, label, None, &BTreeMap::new(), source)
}

/// [`enrol`] with a Mallampati class at the bedside and, per step, the photo stored for it
/// (a 4×4 placeholder for the others: only the tongue-out photo is read).
fn enrol_with(
    store: &mut Store,
    shapes: &ConsultationShapes,
    label: Option<DifficultyLabel>,
    mallampati: Option<MallampatiClass>,
    photos: &BTreeMap<String, Vec<u8>>,
    source: &CaptureSource,
) -> RowId {
    let png = tiny_png();
    store
        .write(ACTOR, |w| {
            let patient = Patient {
                study_id: w.new_study_id()?,
                identity: Identity {
                    full_name: "Cohort Patient".into(),
                    date_of_birth: None,
                    hospital_record_number: None,
                },
                sex: None,
                consent: Consent {
                    given: true,
                    date: NaiveDate::from_ymd_opt(2026, 1, 5),
                    recorded_by: Some("Dr Martin".into()),
                },
            };
            let patient = w.create_patient(&patient)?;
            let consultation = w.add_consultation(
                patient,
                &Consultation {
                    visit_date: NaiveDate::from_ymd_opt(2026, 1, 5).unwrap(),
                    operator: "Dr Martin".into(),
                    stated_age_years: Some(50),
                    dentures: None,
                    beard: None,
                    assessment: BedsideAssessment {
                        measurements: BedsideMeasurements {
                            mallampati_class: mallampati,
                            ..BedsideMeasurements::default()
                        },
                        ..BedsideAssessment::default()
                    },
                },
            )?;
            let placeholder = w.put_media(&png, "image/png", Some((4, 4)))?;
            for (step, image) in &shapes.steps {
                let media = match photos.get(step) {
                    Some(bytes) => w.put_media(bytes, "image/png", None)?,
                    None => placeholder,
                };
                let outcome = w.record_step_outcome(consultation, step, &StepOutcome::Captured)?;
                let mut quality = serde_json::Map::new();
                quality.insert("best_frame".into(), true.into());
                let capture = w.add_capture(&NewCapture {
                    consultation_id: consultation,
                    protocol_step: step.clone(),
                    stream_role: "frontal".into(),
                    media,
                    frame_time_us: 0,
                    quality,
                    step_outcome_id: Some(outcome),
                    source: source.clone(),
                })?;
                w.add_landmark_set(&NewLandmarkSet {
                    capture_id: capture,
                    scheme: "ibug68".into(),
                    source: LandmarkSource::Manual {
                        annotator: "annotator".into(),
                    },
                    supersedes: None,
                    points: image
                        .points
                        .iter()
                        .map(|p| LandmarkPoint {
                            x: p.x,
                            y: p.y,
                            visibility: Visibility::Visible,
                        })
                        .collect(),
                })?;
            }
            if let Some(label) = label {
                w.record_intubation(consultation, &intubation_for(label))?;
            }
            Ok(consultation)
        })
        .unwrap()
}

#[test]
fn an_empty_store_has_no_model_and_cannot_train() {
    let (_dir, mut store) = temp_store();
    let status = service::cohort_status(&store).unwrap();
    assert_eq!(status.consultations, 0);
    assert_eq!(status.usable, [0, 0, 0]);
    let shapes = DemoShapeSpec::default().generate().shapes.remove(0);
    let consultation = enrol(&mut store, &shapes, None);
    assert_eq!(
        service::predict_consultation(&store, consultation).unwrap(),
        PredictionAvailability::NoModel
    );
    let status = service::cohort_status(&store).unwrap();
    assert_eq!((status.consultations, status.labelled), (1, [0, 0, 0]));
    assert_eq!(status.excluded.len(), 1, "{:?}", status.excluded);
    let error = service::train_with_config(
        &mut store,
        ACTOR,
        &TrainRequest::default(),
        &small_config(2),
        &mut |_| true,
    )
    .unwrap_err();
    assert!(matches!(error, ServiceError::NotEnoughData(_)), "{error}");
    assert!(store.list_models().unwrap().is_empty());
}

#[test]
fn a_demo_model_learns_the_synthetic_signal_and_says_demo_everywhere() {
    let (_dir, mut store) = temp_store();
    let request = TrainRequest {
        data: TrainingData::Demo { seed: 4 },
        scenario: Scenario::EasyVsDifficult,
        partitions: 6,
        ..TrainRequest::default()
    };
    // Cancelling after the first partition stores nothing.
    let cancelled = service::train_with_config(
        &mut store,
        ACTOR,
        &request,
        &small_config(6),
        &mut |p| !matches!(p.stage, TrainStage::Evaluating { done, .. } if done >= 1),
    )
    .unwrap_err();
    assert!(matches!(cancelled, ServiceError::Cancelled), "{cancelled}");
    assert!(store.list_models().unwrap().is_empty());

    let mut stages = Vec::new();
    let trained =
        service::train_with_config(&mut store, ACTOR, &request, &small_config(6), &mut |p| {
            stages.push(p.fraction);
            true
        })
        .unwrap();
    assert_eq!(trained.model.banner.as_deref(), Some(DEMO_BANNER));
    assert_eq!(trained.model.scheme, "ibug68-v1");
    // Two independent signals of d′ = 1 give a Bayes AUC of Φ(1) = 0.84 before landmark
    // noise; six partitions with 12 difficult test patients each estimate the mean AUC to
    // about ±0.04 (SE of one partition ≈ 0.06). The forest must be well above chance and
    // cannot beat the Bayes bound by more than that sampling error.
    let auc = trained.report.auc.mean;
    assert!(auc > 0.68 && auc < 0.84 + 0.08, "AUC {auc}");
    assert!(stages.windows(2).all(|w| w[0] <= w[1]), "{stages:?}");
    assert_eq!(stages.last().copied(), Some(1.0));
    let models = service::difficulty_models(&store).unwrap();
    assert_eq!(models.len(), 1);
    assert_eq!(models[0].record.version, trained.version);
    assert_eq!(models[0].model.features, trained.model.features);

    // A consultation whose mouth opening is small and mandible short (a difficult demo patient
    // drawn with a large effect) gets a DEMO prediction with its explanation.
    let difficult = DemoShapeSpec {
        patients: 966,
        effect_size: 3.0,
        seed: 77,
    }
    .generate();
    let index = difficult
        .labels
        .iter()
        .position(|l| *l == DifficultyLabel::Difficult)
        .unwrap();
    let consultation = enrol(&mut store, &difficult.shapes[index], None);
    let PredictionAvailability::Ready(prediction) =
        service::predict_consultation(&store, consultation).unwrap()
    else {
        panic!("expected a prediction");
    };
    assert_eq!(prediction.banner.as_deref(), Some(DEMO_BANNER));
    assert_eq!(prediction.contributions.len(), trained.model.features.len());
    assert!(prediction
        .contributions
        .windows(2)
        .all(|w| w[0].effect.abs() >= w[1].effect.abs()));
    assert_eq!(prediction.input_captures.len(), 2);
    let id = service::record_prediction(&mut store, ACTOR, &prediction).unwrap();
    let stored = store.predictions_of(consultation).unwrap();
    assert_eq!(stored.len(), 1);
    assert_eq!(stored[0].id, id);
    assert_eq!(
        stored[0].prediction.predicted_label, None,
        "demo output names no label"
    );
    assert_eq!(
        stored[0].prediction.outputs["feature_set"],
        serde_json::json!("ibug68-v1")
    );
}

#[test]
fn the_stored_cohort_trains_a_clinical_model_that_predicts_a_new_consultation() {
    let (_dir, mut store) = temp_store();
    // A strong signal (d′ = 3 on each of two measurements: a Bayes AUC of Φ(3) ≈ 0.999 easy vs
    // difficult, ≈ 0.99 against the intermediates, which sit a quarter of the way) so that four
    // partitions with 5 difficult test patients each must find it despite their sampling noise.
    let cohort = DemoShapeSpec {
        patients: 400,
        effect_size: 3.0,
        seed: 11,
    }
    .generate();
    for (shapes, label) in cohort.shapes.iter().zip(&cohort.labels) {
        enrol(&mut store, shapes, Some(*label));
    }
    // One patient without ground truth and one with only the neutral capture are counted out.
    enrol(&mut store, &cohort.shapes[0], None);
    let mut neutral_only = cohort.shapes[1].clone();
    neutral_only.steps.remove("frontal_mouth_open");
    enrol(&mut store, &neutral_only, Some(DifficultyLabel::Easy));
    // Thirty labelled consultations captured from the demo recording (all "difficult", so
    // that training on them would show): left out of training, and counted.
    let demo = CaptureSource::Demo {
        path: "ui-assets/demo/recording".into(),
        sha256: "d".repeat(64),
    };
    let difficult: Vec<usize> = (0..cohort.labels.len())
        .filter(|&i| cohort.labels[i] == DifficultyLabel::Difficult)
        .collect();
    for i in 0..30 {
        let shapes = &cohort.shapes[difficult[i % difficult.len()]];
        enrol_from(&mut store, shapes, Some(DifficultyLabel::Difficult), &demo);
    }

    let status = service::cohort_status(&store).unwrap();
    assert!(
        status
            .excluded
            .contains(&(service::NOT_PATIENT_DATA.to_string(), 30)),
        "{:?}",
        status.excluded
    );
    let counts = |wanted| cohort.labels.iter().filter(|l| **l == wanted).count();
    let expected = [
        counts(DifficultyLabel::Easy),
        counts(DifficultyLabel::Intermediate),
        counts(DifficultyLabel::Difficult),
    ];
    assert_eq!(status.consultations, 432);
    assert_eq!(status.labelled, [expected[0] + 1, expected[1], expected[2]]);
    assert_eq!(status.usable, [expected[0] + 1, expected[1], expected[2]]);

    let request = TrainRequest {
        partitions: 4,
        threshold: ThresholdMethod::Youden,
        ..TrainRequest::default()
    };
    let trained =
        service::train_with_config(&mut store, ACTOR, &request, &small_config(4), &mut |_| true)
            .unwrap();
    assert_eq!(trained.model.banner, None);
    // The neutral-only consultation lacks the mouth features everyone else has; the demo
    // consultations never reach the features.
    assert_eq!(trained.model.training.patients, 400);
    assert_eq!(trained.model.training.difficult, expected[2]);
    assert!(
        trained
            .excluded
            .contains(&(service::NOT_PATIENT_DATA.to_string(), 30)),
        "{:?}",
        trained.excluded
    );
    let registered = store
        .latest_model(service::DIFFICULTY_MODEL_KIND)
        .unwrap()
        .unwrap();
    assert!(registered.model.parameters["excluded_consultations"]
        .as_array()
        .unwrap()
        .iter()
        .any(|e| e["reason"] == service::NOT_PATIENT_DATA && e["count"] == 30));
    // The export marks them in its source column.
    let export = store.cohort_export().unwrap();
    let sources: Vec<&str> = export.rows.iter().map(|r| r.source.as_str()).collect();
    assert_eq!(sources.iter().filter(|s| **s == "demo").count(), 30);
    assert_eq!(sources.iter().filter(|s| **s == "device").count(), 402);
    assert_eq!(trained.model.threshold.method, ThresholdMethod::Youden);
    assert!(
        trained.report.auc.mean > 0.85,
        "AUC {}",
        trained.report.auc.mean
    );
    let dates = (
        trained.model.training.first_date,
        trained.model.training.last_date,
    );
    assert_eq!(dates.0, NaiveDate::from_ymd_opt(2026, 1, 5));

    // A new patient with only the neutral step cannot be predicted yet, and is told why.
    let consultation = enrol(&mut store, &neutral_only, None);
    match service::predict_consultation(&store, consultation).unwrap() {
        PredictionAvailability::MissingInputs { missing, .. } => {
            assert!(!missing.is_empty());
            assert!(
                missing
                    .iter()
                    .all(|m| m.name.starts_with("frontal_mouth_open.")),
                "{missing:?}"
            );
        }
        other => panic!("expected missing inputs, got {other:?}"),
    }
    let complete = enrol(&mut store, &cohort.shapes[2], None);
    let PredictionAvailability::Ready(prediction) =
        service::predict_consultation(&store, complete).unwrap()
    else {
        panic!("expected a prediction");
    };
    assert_eq!(prediction.banner, None);
    assert!((0.0..=1.0).contains(&prediction.prediction.probability_difficult));
    for name in &trained.model.features {
        assert!(prediction.features.values[name].is_finite(), "{name}");
    }
}

/// The evaluation fits the shape PCA inside each partition's training set (and each fold's):
/// a person's correction that moves the landmarks of one partition's test patients leaves
/// everything the partition learnt from its training patients — the cross-validated AUC, the
/// selected features, the thresholds — bit-identical. With the PCA fitted on the whole cohort
/// first, the corrected test patients would move the training patients' coefficients.
#[test]
fn held_out_patients_do_not_shape_the_features_their_partition_trains_on() {
    let (_dir, mut store) = temp_store();
    let cohort = DemoShapeSpec {
        patients: 150,
        effect_size: 1.0,
        seed: 21,
    }
    .generate();
    for (shapes, label) in cohort.shapes.iter().zip(&cohort.labels) {
        enrol(&mut store, shapes, Some(*label));
    }
    let request = TrainRequest {
        partitions: 1,
        ..TrainRequest::default()
    };
    let config = small_config(1);
    let before =
        service::train_with_config(&mut store, ACTOR, &request, &config, &mut |_| true).unwrap();
    let partition = before.report.partitions[0].clone();
    let rows = service::training_cohort(&store, TrainingData::StoredCohort).unwrap();
    // The features the partition ranks include shape coefficients (eq. 4.2).
    assert!(
        rows.features
            .names()
            .iter()
            .any(|f| f.contains(".shape_pc")),
        "{:?}",
        rows.features.names()
    );
    for &row in &partition.test_rows {
        let study_id = rows.ids[row].split('#').next().unwrap();
        let patient = store
            .patient_by_study_id(&StudyId::parse(study_id).unwrap())
            .unwrap()
            .unwrap();
        let consultation = store.consultations_of(patient.id).unwrap()[0].id;
        for capture in store.current_captures(consultation).unwrap() {
            let old = store.current_landmark_sets(capture.id).unwrap().remove(0);
            // A non-rigid change of the face (its lower half stretched), not a similarity
            // the Procrustes alignment would remove.
            let top = old
                .set
                .points
                .iter()
                .map(|p| p.y)
                .fold(f64::INFINITY, f64::min);
            let points = old
                .set
                .points
                .iter()
                .map(|p| LandmarkPoint {
                    y: p.y + 0.005 * (p.y - top).powi(2),
                    ..*p
                })
                .collect();
            store
                .write(ACTOR, |w| {
                    w.add_landmark_set(&NewLandmarkSet {
                        capture_id: capture.id,
                        scheme: "ibug68".into(),
                        source: LandmarkSource::Manual {
                            annotator: "second annotator".into(),
                        },
                        supersedes: Some(old.id),
                        points,
                    })
                })
                .unwrap();
        }
    }
    let after =
        service::train_with_config(&mut store, ACTOR, &request, &config, &mut |_| true).unwrap();
    let again = &after.report.partitions[0];
    assert_eq!(again.train_rows, partition.train_rows);
    assert_eq!(again.test_rows, partition.test_rows);
    assert_eq!(again.selected_features, partition.selected_features);
    assert_eq!(again.max_features, partition.max_features);
    assert_eq!(again.thresholds, partition.thresholds);
    assert_eq!(again.cv_auc, partition.cv_auc);
    // The correction is in force: the test patients' own features moved.
    let corrected = service::training_cohort(&store, TrainingData::StoredCohort).unwrap();
    assert_ne!(corrected.features, rows.features);
}

/// A 640×480 tongue-out photo whose oral cavity (inside the inner-lip contour, points 60–67)
/// shows the pharynx (dark) above the tongue (bright): the visible share of the cavity shrinks
/// with the Mallampati class as in thesis figure 3.1 (80 %, 60 %, 40 %, 20 % for classes 1–4),
/// with Gaussian noise of 10 grey levels.
fn tongue_out_photo(points: &[Point2<f64>], class: u8, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mouth: Vec<Point2<f64>> = points[60..68].to_vec();
    let top = mouth.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
    let bottom = mouth.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max);
    let visible = 1.0 - 0.2 * f64::from(class);
    let inside = |x: f64, y: f64| {
        let mut crossings = false;
        for i in 0..mouth.len() {
            let (a, b) = (mouth[i], mouth[(i + 1) % mouth.len()]);
            if (a.y > y) != (b.y > y) && x < a.x + (y - a.y) / (b.y - a.y) * (b.x - a.x) {
                crossings = !crossings;
            }
        }
        crossings
    };
    let image = image::GrayImage::from_fn(640, 480, |x, y| {
        let (x, y) = (f64::from(x), f64::from(y));
        let base = if inside(x, y) {
            if (y - top) / (bottom - top) < visible {
                40.0
            } else {
                180.0
            }
        } else {
            120.0
        };
        let noise: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
        image::Luma([(base + 10.0 * noise).clamp(0.0, 255.0) as u8])
    });
    png_bytes(image)
}

#[test]
fn the_mallampati_classifier_trains_on_stored_tongue_out_photos() {
    let (_dir, mut store) = temp_store();
    // No tongue-out capture yet: nothing to train on, and the error says so.
    let error = service::train_mallampati(&mut store, ACTOR, 33, 0).unwrap_err();
    assert!(matches!(error, ServiceError::NotEnoughData(_)), "{error}");

    let shapes = DemoShapeSpec {
        patients: 966,
        seed: 5,
        ..DemoShapeSpec::default()
    }
    .generate()
    .shapes;
    let classes = [
        MallampatiClass::Class1,
        MallampatiClass::Class2,
        MallampatiClass::Class3,
        MallampatiClass::Class4,
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for (i, patient) in shapes.iter().take(24).enumerate() {
        let class = classes[i % 4];
        let open = patient.steps["frontal_mouth_open"].clone();
        let mut photo_shapes = patient.clone();
        photo_shapes
            .steps
            .insert("frontal_tongue_out".into(), open.clone());
        let photos = BTreeMap::from([(
            "frontal_tongue_out".to_string(),
            tongue_out_photo(&open.points, class.number(), &mut rng),
        )]);
        enrol_with(
            &mut store,
            &photo_shapes,
            None,
            Some(class),
            &photos,
            &camera(),
        );
    }
    let trained = service::train_mallampati(&mut store, ACTOR, 33, 0).unwrap();
    let summary = &trained.summary;
    assert_eq!((summary.samples, summary.subjects), (24, 24));
    assert_eq!(summary.class_counts, [6, 6, 6, 6]);
    assert!(!summary.features.is_empty());
    // Neighbouring classes differ in a fifth of the cavity's pixels by 140 grey levels against
    // noise of 10: the texture separates them, so leave-one-subject-out must get at least 20 of
    // 24 right (a confusion of neighbouring classes on a few warped-boundary cases at most).
    assert!(
        summary.loso.accuracy >= 20.0 / 24.0,
        "LOSO accuracy {} {:?}",
        summary.loso.accuracy,
        summary.loso.confusion
    );
    let registered = store
        .latest_model(service::MALLAMPATI_MODEL_KIND)
        .unwrap()
        .unwrap();
    assert_eq!(registered.id, trained.model_id);
}
