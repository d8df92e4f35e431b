//! The booth's depth-scan clips fused into face scans in the background (issue 14: "after each
//! depth-scan step the booth fuses in the background; nothing blocks the capture of the next
//! step"), with KinectFusion (thesis 5.3, [`crate::recon::clip::fuse_frames`]).
//!
//! A fusion works from the store alone: the depth captures in force of the step, their 16-bit
//! PNG media, and the stream geometry the writer stores with every depth capture
//! ([`DEPTH_INTRINSICS_KEY`], [`DEPTH_SCALE_KEY`]). So a clip can be fused again after a
//! restart or a cancelled fusion, and nothing of the clip is kept in memory meanwhile — the
//! frames are read one at a time. The mesh is stored as binary PLY media with a `scans` row
//! whose method is [`FUSION_METHOD`], whose parameters hold the fusion report (frames used and
//! skipped and why, ICP residuals, voxel size, truncation, intrinsics and where they came from)
//! and whose source captures are the frames fused: its provenance.
//!
//! [`ScanFuser`] is the worker: one thread, a bounded queue, progress and Cancel for the
//! review screen. Dropping it cancels the fusion in progress, so closing the window never
//! waits for one.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, Sender, TrySendError};
use serde_json::json;

use crate::capture::calibration::IntrinsicsOrigin;
use crate::capture::frame::{decode_png, DecodedPng};
use crate::capture::Intrinsics;
use crate::domain::provenance::SourceKind;
use crate::recon::clip::{fuse_frames, ClipFrame, ClipSource, FusionReport, IntrinsicsSource};
use crate::recon::depth_image::DepthImage;
use crate::recon::fusion::FusionSettings;
use crate::recon::mesh_io::{write_mesh_to, MeshFormat, MeshIoError, WriteOptions};
use crate::recon::ReconError;
use crate::store::captures::{CaptureRecord, NewScan};
use crate::store::{DataDir, RowId, Store, StoreError};

/// Quality key of a depth capture holding its stream's intrinsics ([`Intrinsics`] as JSON).
pub const DEPTH_INTRINSICS_KEY: &str = "depth_intrinsics";
/// Quality key of a depth capture holding its millimetres per depth unit.
pub const DEPTH_SCALE_KEY: &str = "depth_scale_mm";
/// The method of scans fused here.
pub const FUSION_METHOD: &str = "kinect_fusion";
/// At most this many frames of a clip are fused, evenly spaced over it. KinectFusion tracks by
/// ICP between consecutive frames, which holds for a head turning ±45° over the 16 s clip at
/// 10 frames per second (under 1° between frames); fusing every frame of a 30 fps clip would
/// triple the time for no new surface.
pub const MAX_FUSED_FRAMES: usize = 160;
/// Fusions that may wait besides the one running (one per consultation's depth-scan step).
pub const QUEUE_FUSIONS: usize = 4;

/// Why a clip was not fused; nothing is stored then.
#[derive(Debug, thiserror::Error)]
pub enum FuseError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Recon(#[from] ReconError),
    #[error(transparent)]
    Mesh(#[from] MeshIoError),
    #[error("step {step} of consultation {consultation} has no stored depth frames")]
    NoDepth { consultation: RowId, step: String },
    #[error("depth capture {capture} does not record its {field}; the clip cannot be fused")]
    MissingGeometry { capture: RowId, field: &'static str },
    #[error("the fusion of {frames} frames produced no surface (is the face in the depth range?)")]
    NoSurface { frames: usize },
}

/// A stored fused scan.
#[derive(Debug, Clone)]
pub struct FusedScan {
    pub scan: RowId,
    pub report: FusionReport,
}

/// The geometry of a stored depth clip.
struct ClipGeometry {
    intrinsics: Intrinsics,
    /// Whether `intrinsics` are the booth calibration's depth camera (the capture's
    /// `intrinsics` origin) or the stream's nominal ones.
    origin: IntrinsicsSource,
    scale_mm: f64,
    width: u32,
    height: u32,
}

fn clip_geometry(store: &Store, first: &CaptureRecord) -> Result<ClipGeometry, FuseError> {
    let quality = &first.capture.quality;
    let missing = |field| FuseError::MissingGeometry {
        capture: first.id,
        field,
    };
    let intrinsics: Intrinsics = quality
        .get(DEPTH_INTRINSICS_KEY)
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .ok_or_else(|| missing("intrinsics"))?;
    let scale_mm = quality
        .get(DEPTH_SCALE_KEY)
        .and_then(serde_json::Value::as_f64)
        .filter(|s| s.is_finite() && *s > 0.0)
        .ok_or_else(|| missing("depth scale"))?;
    let (width, height) = store
        .media_info(&first.capture.media)?
        .and_then(|m| m.dimensions)
        .ok_or_else(|| missing("image size"))?;
    let origin = match quality
        .get("intrinsics")
        .and_then(|v| serde_json::from_value::<IntrinsicsOrigin>(v.clone()).ok())
    {
        Some(IntrinsicsOrigin::Calibrated(version)) => IntrinsicsSource::Calibrated(version),
        _ => IntrinsicsSource::Nominal,
    };
    Ok(ClipGeometry {
        intrinsics,
        origin,
        scale_mm,
        width,
        height,
    })
}

/// `n` indices evenly spread over `0..len` (all of them when `len ≤ n`).
fn evenly_spaced(len: usize, n: usize) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    (0..n).map(|i| i * len / n).collect()
}

/// Fuses the depth frames in force of step `step_id` of `consultation` and stores the mesh as
/// a scan on behalf of `actor`. `progress(done, total)` is called after every frame; returning
/// `false` cancels, and a cancelled fusion stores nothing.
pub fn fuse_stored_step(
    store: &mut Store,
    actor: &str,
    consultation: RowId,
    step_id: &str,
    settings: FusionSettings,
    progress: &mut dyn FnMut(usize, usize) -> bool,
) -> Result<FusedScan, FuseError> {
    let mut clip: Vec<CaptureRecord> = store
        .current_captures(consultation)?
        .into_iter()
        .filter(|c| c.capture.protocol_step == step_id && c.capture.stream_role == "depth")
        .collect();
    clip.sort_by_key(|c| c.capture.frame_time_us);
    let Some(first) = clip.first() else {
        return Err(FuseError::NoDepth {
            consultation,
            step: step_id.to_string(),
        });
    };
    let geometry = clip_geometry(store, first)?;
    let demo = clip.iter().any(|c| {
        matches!(
            c.capture.source.kind(),
            SourceKind::Demo | SourceKind::Synthetic
        )
    });
    let chosen: Vec<&CaptureRecord> = evenly_spaced(clip.len(), MAX_FUSED_FRAMES)
        .into_iter()
        .map(|i| &clip[i])
        .collect();
    let source = ClipSource {
        name: format!("{step_id} step of consultation {consultation}"),
        device: first.capture.source.describe(),
        intrinsics: geometry.intrinsics,
        width: geometry.width as usize,
        height: geometry.height as usize,
        intrinsics_source: geometry.origin,
    };
    let reader: &Store = store;
    let frames = chosen.iter().enumerate().map(|(position, capture)| {
        let label = format!("depth capture {}", capture.id);
        let depth = reader
            .read_media(&capture.capture.media)
            .map_err(|e| e.to_string())
            .and_then(|bytes| {
                decode_png(
                    &bytes,
                    geometry.width,
                    geometry.height,
                    Path::new(&label),
                    false,
                )
                .map_err(|e| e.to_string())
            })
            .and_then(|decoded| match decoded {
                DecodedPng::Gray16(values) => DepthImage::from_sensor(
                    &values,
                    geometry.width as usize,
                    geometry.height as usize,
                    geometry.scale_mm as f32,
                )
                .ok_or_else(|| format!("{label}: not a depth map")),
                DecodedPng::Rgb8(_) => Err(format!("{label}: a colour image, not depth")),
            });
        ClipFrame {
            index: position as u64,
            timestamp_ns: capture.capture.frame_time_us as i64 * 1000,
            depth,
        }
    });
    let fused = fuse_frames(&source, chosen.len(), frames, None, settings, progress)?;
    if fused.mesh.triangles.is_empty() {
        return Err(FuseError::NoSurface {
            frames: fused.report.frames_used,
        });
    }
    let mut ply = Vec::new();
    write_mesh_to(
        &fused.mesh,
        &mut ply,
        MeshFormat::Ply,
        WriteOptions::default(),
        Path::new(&source.name),
    )?;
    let mut parameters = serde_json::Map::new();
    for (key, value) in [
        ("step", json!(step_id)),
        ("demo", json!(demo)),
        ("units", json!("mm")),
        ("frames_in_clip", json!(clip.len())),
        ("vertices", json!(fused.mesh.positions.len())),
        ("triangles", json!(fused.mesh.triangles.len())),
        ("vertex_colors", json!(fused.mesh.colors.is_some())),
        (
            "fusion",
            serde_json::to_value(&fused.report).unwrap_or_default(),
        ),
    ] {
        parameters.insert(key.to_owned(), value);
    }
    let source_captures = chosen.iter().map(|c| c.id).collect();
    let scan = store.write(actor, |w| {
        let media = w.put_media(&ply, MeshFormat::Ply.mime(), None)?;
        w.add_scan(&NewScan {
            consultation_id: consultation,
            media,
            method: FUSION_METHOD.into(),
            parameters,
            source_captures,
        })
    })?;
    Ok(FusedScan {
        scan,
        report: fused.report,
    })
}

/// A clip to fuse.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FuseRequest {
    pub consultation: RowId,
    pub step_id: String,
    pub step_title: String,
}

/// The fusion running now.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionProgress {
    pub request: FuseRequest,
    pub done: usize,
    pub total: usize,
}

/// A fusion that ended: the scan stored (frames used, vertices), or why not.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionResult {
    pub request: FuseRequest,
    pub outcome: Result<FusionSummary, String>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionSummary {
    pub scan: RowId,
    pub frames_used: usize,
    pub frames_skipped: usize,
    pub vertices: usize,
}

/// What the review screen shows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FusionStatus {
    pub current: Option<FusionProgress>,
    /// Waiting, oldest first.
    pub queued: Vec<FuseRequest>,
    /// Ended this session, oldest first.
    pub finished: Vec<FusionResult>,
}

impl FusionStatus {
    /// Whether `request`'s clip is being fused or waits for it.
    pub fn is_pending(&self, consultation: RowId, step_id: &str) -> bool {
        let same = |r: &FuseRequest| r.consultation == consultation && r.step_id == step_id;
        self.current.as_ref().is_some_and(|c| same(&c.request)) || self.queued.iter().any(same)
    }
}

/// The fusion worker.
pub struct ScanFuser {
    jobs: Option<Sender<FuseRequest>>,
    status: Arc<Mutex<FusionStatus>>,
    cancel: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl ScanFuser {
    /// Starts the worker on `data_dir` (whose session it acts as), fusing with `settings`.
    pub fn spawn(
        data_dir: DataDir,
        actor: String,
        settings: FusionSettings,
    ) -> std::io::Result<ScanFuser> {
        let (jobs, job_rx) = crossbeam_channel::bounded(QUEUE_FUSIONS);
        let status = Arc::new(Mutex::new(FusionStatus::default()));
        let cancel = Arc::new(AtomicBool::new(false));
        let thread = {
            let status = Arc::clone(&status);
            let cancel = Arc::clone(&cancel);
            std::thread::Builder::new()
                .name("scan-fusion".into())
                .spawn(move || run(&data_dir, &actor, &settings, &job_rx, &status, &cancel))?
        };
        Ok(ScanFuser {
            jobs: Some(jobs),
            status,
            cancel,
            thread: Some(thread),
        })
    }

    /// Queues a clip, unless it is already pending; gives it back when the queue is full.
    pub fn submit(&self, request: FuseRequest) -> Result<(), FuseRequest> {
        let mut status = lock(&self.status);
        if status.is_pending(request.consultation, &request.step_id) {
            return Ok(());
        }
        let Some(jobs) = &self.jobs else {
            return Err(request);
        };
        match jobs.try_send(request.clone()) {
            Ok(()) => {
                status.queued.push(request);
                Ok(())
            }
            Err(TrySendError::Full(r) | TrySendError::Disconnected(r)) => Err(r),
        }
    }

    pub fn status(&self) -> FusionStatus {
        lock(&self.status).clone()
    }

    /// Stops the fusion in progress (it stores nothing); queued ones still run.
    pub fn cancel_current(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }
}

impl Drop for ScanFuser {
    fn drop(&mut self) {
        self.jobs = None;
        // Queued requests are abandoned with the window: their clips stay stored and can be
        // fused later from the review screen.
        self.cancel.store(true, Ordering::Relaxed);
        lock(&self.status).queued.clear();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn lock(status: &Mutex<FusionStatus>) -> std::sync::MutexGuard<'_, FusionStatus> {
    status.lock().unwrap_or_else(|p| p.into_inner())
}

fn run(
    data_dir: &DataDir,
    actor: &str,
    settings: &FusionSettings,
    jobs: &Receiver<FuseRequest>,
    status: &Mutex<FusionStatus>,
    cancel: &AtomicBool,
) {
    lower_priority();
    for request in jobs.iter() {
        {
            let mut s = lock(status);
            if !s.queued.contains(&request) {
                // Abandoned by `Drop`.
                break;
            }
            s.queued.retain(|r| r != &request);
            s.current = Some(FusionProgress {
                request: request.clone(),
                done: 0,
                total: 0,
            });
        }
        cancel.store(false, Ordering::Relaxed);
        let outcome = Store::open(data_dir)
            .map_err(FuseError::from)
            .and_then(|mut store| {
                fuse_stored_step(
                    &mut store,
                    actor,
                    request.consultation,
                    &request.step_id,
                    settings.clone(),
                    &mut |done, total| {
                        if let Some(current) = lock(status).current.as_mut() {
                            current.done = done;
                            current.total = total;
                        }
                        !cancel.load(Ordering::Relaxed)
                    },
                )
            });
        let outcome = match outcome {
            Ok(fused) => Ok(FusionSummary {
                scan: fused.scan,
                frames_used: fused.report.frames_used,
                frames_skipped: fused.report.frames_skipped.len(),
                vertices: fused.report.mesh_vertices,
            }),
            Err(FuseError::Recon(ReconError::Cancelled { frames })) => Err(format!(
                "cancelled after {frames} frames; nothing was stored"
            )),
            Err(e) => {
                log::error!("fusion of {}: {e}", request.step_title);
                Err(e.to_string())
            }
        };
        let mut s = lock(status);
        s.current = None;
        s.finished.push(FusionResult { request, outcome });
    }
}

/// Fusion is background work: it yields the cores to the booth's capture loop, the
/// landmarkers and the window (a fused scan can wait; a frame cannot). Linux applies
/// `setpriority(PRIO_PROCESS, 0, …)` to the calling thread only.
#[cfg(target_os = "linux")]
fn lower_priority() {
    // SAFETY: a plain system call on the calling thread; failure leaves the priority as it was.
    let _ = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 10) };
}

#[cfg(not(target_os = "linux"))]
fn lower_priority() {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evenly_spaced_frames_cover_the_clip() {
        assert_eq!(evenly_spaced(3, 5), vec![0, 1, 2]);
        assert_eq!(evenly_spaced(10, 5), vec![0, 2, 4, 6, 8]);
        let picked = evenly_spaced(964, MAX_FUSED_FRAMES);
        assert_eq!(picked.len(), MAX_FUSED_FRAMES);
        assert!(picked.windows(2).all(|w| w[1] > w[0]));
        // The last pick, ⌊(n−1)·L/n⌋, is at most ⌈L/n⌉ frames from the end.
        assert!(*picked.last().unwrap() >= 964 - 964usize.div_ceil(MAX_FUSED_FRAMES));
    }
}
