//! The consultation form's measured bedside values (issue 14): the interincisor gap measured
//! on the registered depth of the mouth-open capture is shown as a suggestion, the clinician
//! confirms it, later overrides it, and the store keeps who entered what — the confirmed
//! measurement with its captures and calibration version, then the typed value with the
//! suggestion it overrode. Driven through the window with egui_kittest.

use egui_kittest::kittest::Queryable;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use airway_booth::capture::calibration::IntrinsicsOrigin;
use airway_booth::capture::synthetic::SyntheticCamera;
use airway_booth::capture::StreamRole;
use airway_booth::morphometry::synthetic::face_mm;
use airway_booth::predict::service;
use airway_booth::store::bedside_entries::{BedsideValueSource, MeasurementBasis};
use airway_booth::store::{DataDir, Store};
use airway_booth::vision::scheme::BuiltinScheme;

use crate::depth_features::{landmarks_of, rig_calibration, stored_step};
use crate::ui::{replace_text, settle, window};

const OPERATOR: &str = "test-operator";

#[test]
fn measured_interincisor_gap_is_suggested_confirmed_overridden_and_attributed() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let mut store = Store::open(&data_dir).unwrap();
    let frontal = SyntheticCamera::booth(StreamRole::Frontal, None);
    let depth = SyntheticCamera::booth(StreamRole::Depth, None);
    // A fronto-parallel wall 350 mm in front of the frontal camera (700 − 300 − 50 mm from
    // the depth sensor): every landmark's depth is known, so the gap is the 3D distance of
    // two points on that plane.
    let depth_mm = vec![650u16; (depth.width * depth.height) as usize];
    store
        .save_calibration(OPERATOR, &rig_calibration(&frontal, &depth, true), "rig")
        .unwrap();
    let face = face_mm(
        BuiltinScheme::Ibug68,
        40.0,
        0.0,
        &mut ChaCha8Rng::seed_from_u64(3),
    )
    .unwrap();
    let points = landmarks_of(&frontal, &face);
    let (consultation, colour, depth_capture) = stored_step(
        &mut store,
        "frontal_mouth_open",
        &frontal,
        &depth,
        &depth_mm,
        &points,
        IntrinsicsOrigin::Calibrated(1),
        10_000,
    );
    // The value the form must suggest, computed by the service directly.
    let measured = service::measured_bedside(&store, consultation)
        .unwrap()
        .interincisor_gap()
        .expect("the gap is measurable");
    assert_eq!(measured.provenance.depth_capture, depth_capture);
    let cm = measured.value_mm / 10.0;
    // Independent check of the value: inner_lip_2 and inner_lip_6 back-projected onto the
    // plane z = 350 mm through the pinhole, X = z·K⁻¹(u, v, 1)ᵀ (the window's median of a
    // constant map is the constant).
    let k = frontal.intrinsics;
    let on_plane = |p: &nalgebra::Point2<f64>| k.ray(p.x, p.y) * 350.0;
    let scheme = airway_booth::morphometry::builtin_scheme(BuiltinScheme::Ibug68).unwrap();
    let index = |id: &str| scheme.points().iter().position(|p| p.id == id).unwrap();
    let expected =
        (on_plane(&points[index("inner_lip_2")]) - on_plane(&points[index("inner_lip_6")])).norm();
    assert!(
        (measured.value_mm - expected).abs() < 1e-6,
        "{} vs {expected}",
        measured.value_mm
    );

    let study_id = store.list_patients().unwrap()[0].study_id.to_string();
    let mut harness = window(store, OPERATOR, 1400.0, 1000.0);
    harness.run();
    harness.get_by_label(&study_id).click();
    harness.run();
    harness.get_by_label("Open consultations").click();
    harness.run();
    harness.get_by_label("visit 2016-04-12").click();
    harness.run();
    // The measurement arrives from the form's worker.
    let suggestion = format!("Measured {cm:.1} cm (calibration v1)");
    let start = std::time::Instant::now();
    while harness.query_by_label(&suggestion).is_none() {
        assert!(
            start.elapsed().as_secs() < 30,
            "no suggestion {suggestion:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
        harness.step();
    }
    // Nothing measured on the profile: no thyromental suggestion.
    assert!(harness
        .query_by_label("Confirm measured thyromental distance")
        .is_none());

    harness
        .get_by_label("Confirm measured interincisor gap")
        .click();
    settle(&mut harness);
    harness.get_by_label("confirmed from the measurement (not saved yet)");
    harness.get_by_label("Save consultation").click();
    settle(&mut harness);
    harness.get_by_label_contains("confirmed from the measurement by test-operator on ");

    let reader = Store::open(&data_dir).unwrap();
    let rounded = (cm * 10.0).round() / 10.0;
    let stored = reader.consultation(consultation).unwrap().unwrap();
    assert_eq!(
        stored
            .consultation
            .assessment
            .measurements
            .interincisor_gap_cm
            .map(|v| v.0),
        Some(rounded)
    );
    let basis = MeasurementBasis {
        measured_mm: measured.value_mm,
        colour_capture: colour,
        depth_capture,
        intrinsics: IntrinsicsOrigin::Calibrated(1),
    };
    let entries = reader.bedside_entries(consultation).unwrap();
    assert_eq!(entries.len(), 1, "{entries:?}");
    assert_eq!(entries[0].entered_by, OPERATOR);
    assert_eq!(entries[0].entry.field, "measurements.interincisor_gap_cm");
    assert_eq!(entries[0].entry.value_cm, Some(rounded));
    assert_eq!(
        entries[0].entry.source,
        BedsideValueSource::Measured(basis.clone())
    );

    // The clinician measures 3.9 cm at the bedside and overrides the measurement.
    replace_text(&mut harness, "Interincisor gap", "3.9");
    harness.get_by_label("entered by you, overriding the measurement (not saved yet)");
    harness.get_by_label("Save consultation").click();
    settle(&mut harness);
    let entries = reader.bedside_entries(consultation).unwrap();
    assert_eq!(entries.len(), 2, "{entries:?}");
    assert_eq!(entries[1].entry.value_cm, Some(3.9));
    assert_eq!(
        entries[1].entry.source,
        BedsideValueSource::Entered {
            suggestion: Some(basis)
        }
    );
    let note = format!(
        "entered by {OPERATOR} on {}, overriding the measured {cm:.1} cm",
        &entries[1].entered_at[..10]
    );
    harness.get_by_label(&note);
    // The other measurable field was not touched: no entry for it.
    assert!(entries
        .iter()
        .all(|e| e.entry.field == "measurements.interincisor_gap_cm"));
}
