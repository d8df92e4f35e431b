//! The booth's depth-scan clip fused into a stored scan from the store alone (issue 14: "after
//! each depth-scan step the booth fuses in the background"): the synthetic sensor's head turn
//! stored as the booth's writer stores depth captures, fused by `booth::fuser`, and the stored
//! PLY compared with the head mesh the frames were rendered from.

use airway_booth::booth::fuser::{
    fuse_stored_step, FuseError, DEPTH_INTRINSICS_KEY, DEPTH_SCALE_KEY, FUSION_METHOD,
};
use airway_booth::capture::frame::{encode_depth_png, RECORDING_PNG};
use airway_booth::domain::CaptureSource;
use airway_booth::protocol::StepOutcome;
use airway_booth::recon::fusion::FusionSettings;
use airway_booth::recon::mesh_io::{read_mesh_bytes, MeshFormat};
use airway_booth::recon::sequence::{mean_vertex_error_mm, SyntheticSequence};
use airway_booth::recon::ReconError;
use airway_booth::store::captures::NewCapture;
use airway_booth::store::{DataDir, RowId, Store};

use crate::store::{consultation, count, patient};

const ACTOR: &str = "dr.martin";
const STEP: &str = "depth_scan";

/// A consultation whose depth-scan step holds the frames of `sequence` as depth captures, with
/// or without the stream geometry the booth's writer stores.
fn stored_clip(store: &mut Store, sequence: &SyntheticSequence, geometry: bool) -> RowId {
    let camera = &sequence.camera;
    store
        .write(ACTOR, |w| {
            let study_id = w.new_study_id()?;
            let p = w.create_patient(&patient(study_id, "Anne Depth"))?;
            let c = w.add_consultation(p, &consultation())?;
            let outcome = w.record_step_outcome(c, STEP, &StepOutcome::Captured)?;
            for (k, frame) in sequence.frames.iter().enumerate() {
                let values: Vec<u16> = frame.mm.iter().map(|&d| d as u16).collect();
                let png =
                    encode_depth_png(&values, camera.width, camera.height, RECORDING_PNG).unwrap();
                let media = w.put_media(&png, "image/png", Some((camera.width, camera.height)))?;
                let mut quality = serde_json::Map::new();
                quality.insert("best_frame".into(), (k == 0).into());
                if geometry {
                    quality.insert(
                        DEPTH_INTRINSICS_KEY.into(),
                        serde_json::to_value(camera.intrinsics).unwrap(),
                    );
                    quality.insert(DEPTH_SCALE_KEY.into(), 1.0.into());
                }
                w.add_capture(&NewCapture {
                    consultation_id: c,
                    protocol_step: STEP.into(),
                    stream_role: "depth".into(),
                    media,
                    frame_time_us: 1_000_000 + (sequence.timestamps_s[k] * 1e6).round() as u64,
                    quality,
                    step_outcome_id: Some(outcome),
                    source: CaptureSource::Synthetic {
                        description: "synthetic depth sensor (procedural head)".into(),
                    },
                })?;
            }
            Ok(c)
        })
        .unwrap()
}

#[test]
fn a_stored_depth_clip_is_fused_into_a_scan_that_lies_on_the_head() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&DataDir::at(dir.path())).unwrap();
    // ±10° over 12 frames with the Kinect noise model (as the recon tests' recordings).
    let sequence = SyntheticSequence::head_turn(12, 10.0, true, 11).unwrap();
    let consultation = stored_clip(&mut store, &sequence, true);

    // Cancelled half-way: nothing is stored.
    let cancelled = fuse_stored_step(
        &mut store,
        ACTOR,
        consultation,
        STEP,
        FusionSettings::default(),
        &mut |done, _| done < 6,
    );
    assert!(
        matches!(
            cancelled,
            Err(FuseError::Recon(ReconError::Cancelled { frames: 6 }))
        ),
        "{cancelled:?}"
    );
    assert_eq!(count(&store, "scans"), 0);

    let mut calls = Vec::new();
    let fused = fuse_stored_step(
        &mut store,
        ACTOR,
        consultation,
        STEP,
        FusionSettings::default(),
        &mut |done, total| {
            calls.push((done, total));
            true
        },
    )
    .unwrap();
    assert_eq!(calls.last(), Some(&(12, 12)));
    assert_eq!(
        fused.report.frames_used, 12,
        "{:?}",
        fused.report.frames_skipped
    );

    let scans = store.list_scans().unwrap();
    assert_eq!(scans.len(), 1);
    let scan = &scans[0].record;
    assert_eq!(scan.id, fused.scan);
    assert_eq!(scan.scan.method, FUSION_METHOD);
    assert_eq!(scan.scan.consultation_id, consultation);
    assert_eq!(scan.scan.source_captures.len(), 12);
    assert_eq!(scan.created_by, ACTOR);
    let parameters = &scan.scan.parameters;
    assert_eq!(parameters["step"], STEP);
    // Frames from a synthetic sensor make a DEMO scan.
    assert_eq!(parameters["demo"], true);
    assert_eq!(parameters["fusion"]["frames_used"], 12);
    assert_eq!(parameters["fusion"]["intrinsics_source"], "nominal");

    // The stored mesh lies on the head: the fusion's world frame is the first camera's, so
    // the first true pose takes it onto the head mesh. 1 mm is the surface goal.
    let bytes = store.read_media(&scan.scan.media).unwrap();
    let mesh = read_mesh_bytes(&bytes, MeshFormat::Ply, std::path::Path::new("scan")).unwrap();
    assert_eq!(
        mesh.positions.len() as u64,
        parameters["vertices"].as_u64().unwrap()
    );
    let error = mean_vertex_error_mm(&mesh, &sequence.poses_mm[0], &sequence.truth());
    assert!(error < 1.0, "mean vertex-to-truth {error:.3} mm");
}

#[test]
fn a_clip_without_its_geometry_or_without_frames_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&DataDir::at(dir.path())).unwrap();
    let sequence = SyntheticSequence::head_turn(2, 0.0, false, 1).unwrap();
    let consultation = stored_clip(&mut store, &sequence, false);
    let error = fuse_stored_step(
        &mut store,
        ACTOR,
        consultation,
        STEP,
        FusionSettings::default(),
        &mut |_, _| true,
    )
    .unwrap_err();
    let first = store.current_captures(consultation).unwrap()[0].id;
    assert_eq!(
        error.to_string(),
        format!("depth capture {first} does not record its intrinsics; the clip cannot be fused")
    );
    let none = fuse_stored_step(
        &mut store,
        ACTOR,
        consultation,
        "rotation_left",
        FusionSettings::default(),
        &mut |_, _| true,
    )
    .unwrap_err();
    assert!(matches!(none, FuseError::NoDepth { .. }), "{none}");
    assert_eq!(count(&store, "scans"), 0);
}
