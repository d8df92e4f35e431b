//! Capture: recordings round-trip bit-identically, replay keeps pace, slow consumers make
//! sources drop (and count) frames, damaged recordings are reported naming the file, TUM
//! sequences import, the demo recording replays, and the CLI does all of it end to end.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use airway_booth::capture::devices::{open_demo, record, start_stream, CameraMode, DeviceSpec};
use airway_booth::capture::recording::{
    create_recording, Recording, MANIFEST_FILE, TIMESTAMPS_FILE,
};
use airway_booth::capture::replay::{Pace, ReplayClock, ReplaySource};
use airway_booth::capture::source::{FrameSource, LiveStream, WhenFull};
use airway_booth::capture::sync::group_by_timestamp;
use airway_booth::capture::synthetic::{
    head_mesh, HeadMotion, HeadShape, KinectNoise, SyntheticCamera, SyntheticScene, SyntheticSource,
};
use airway_booth::capture::tum::import_tum;
use airway_booth::capture::{
    CaptureError, Frame, FrameData, Intrinsics, PixelFormat, StreamInfo, StreamRole,
};

const BIN: &str = env!("CARGO_BIN_EXE_airway-booth");

/// A small synthetic source of `role` (colour roles deliver JPEG like an MJPEG webcam).
fn small_source(role: StreamRole, frames: u64, fps: f64, start_ns: i64) -> SyntheticSource {
    let (width, height) = (96, 72);
    let scene = SyntheticScene {
        mesh: Arc::new(
            head_mesh(&HeadShape {
                rings: 24,
                segments: 32,
                ..HeadShape::default()
            })
            .unwrap(),
        ),
        motion: HeadMotion {
            yaw_amplitude_rad: 0.3,
            period_s: 1.0,
        },
        camera: SyntheticCamera {
            width,
            height,
            fps,
            intrinsics: Intrinsics::from_horizontal_fov(width, height, 60f64.to_radians()),
            ..SyntheticCamera::booth(role, Some(KinectNoise::default()))
        },
    };
    SyntheticSource::new(scene, start_ns, Some(frames), Pace::AsFastAsPossible, 9).unwrap()
}

fn drain(source: &mut impl FrameSource) -> Vec<Frame> {
    std::iter::from_fn(|| source.next_frame().unwrap()).collect()
}

/// Raw RGB frames, which the writer stores as PNG.
fn rgb_frames(count: u64, start_ns: i64) -> (StreamInfo, Vec<Frame>) {
    let info = StreamInfo {
        role: StreamRole::Profile,
        width: 40,
        height: 30,
        pixel_format: PixelFormat::Rgb8,
        nominal_fps: 30.0,
        intrinsics: Intrinsics::from_horizontal_fov(40, 30, 1.0),
        depth_scale_mm: None,
        device: "test pattern".into(),
    };
    let frames = (0..count)
        .map(|k| Frame {
            index: k * 2, // every other frame "dropped" upstream
            timestamp_ns: start_ns + k as i64 * 66_666_667,
            width: 40,
            height: 30,
            data: FrameData::Rgb8(
                (0..40 * 30 * 3)
                    .map(|i| ((i as u64 * 7 + k) % 256) as u8)
                    .collect::<Vec<u8>>()
                    .into(),
            ),
        })
        .collect();
    (info, frames)
}

/// Writes a three-stream recording and returns the frames written, per role.
fn write_recording(dir: &Path, frames_per_stream: u64, fps: f64) -> Vec<(StreamRole, Vec<Frame>)> {
    let start = 1_700_000_000_000_000_000;
    let mut frontal = small_source(StreamRole::Frontal, frames_per_stream, fps, start);
    let mut depth = small_source(StreamRole::Depth, frames_per_stream, fps, start + 7_000_000);
    let (profile_info, profile_frames) = rgb_frames(frames_per_stream / 2, start + 3_000_000);
    let infos = [frontal.info().clone(), profile_info, depth.info().clone()];
    let streams = vec![
        (StreamRole::Frontal, drain(&mut frontal)),
        (StreamRole::Profile, profile_frames),
        (StreamRole::Depth, drain(&mut depth)),
    ];
    let writers = create_recording(dir, &infos, "integration test").unwrap();
    for (mut writer, (_, frames)) in writers.into_iter().zip(&streams) {
        for frame in frames {
            writer.write(frame).unwrap();
        }
        writer.finish().unwrap();
    }
    streams
}

#[test]
fn record_then_replay_gives_identical_frames_and_timestamps() {
    let dir = tempfile::tempdir().unwrap();
    let recording_dir = dir.path().join("take");
    let written = write_recording(&recording_dir, 12, 30.0);
    let recording = Recording::open(&recording_dir).unwrap();
    assert_eq!(recording.streams().len(), 3);
    for (role, frames) in &written {
        let mut replay = ReplaySource::new(
            &recording,
            *role,
            Pace::AsFastAsPossible,
            false,
            ReplayClock::new(),
        )
        .unwrap();
        let replayed = drain(&mut replay);
        // Frame PartialEq covers index, timestamp, size and every payload byte.
        assert_eq!(
            &replayed, frames,
            "{role} stream differs after the round trip"
        );
    }
    // JPEG frames are stored byte for byte as delivered.
    let first_jpeg = std::fs::read(recording_dir.join("frontal/000000.jpg")).unwrap();
    assert_eq!(written[0].1[0].data, FrameData::Jpeg(first_jpeg.into()));
}

#[test]
fn realtime_replay_keeps_the_original_pace() {
    let dir = tempfile::tempdir().unwrap();
    let recording_dir = dir.path().join("take");
    write_recording(&recording_dir, 45, 30.0); // 1.5 s
    let recording = Recording::open(&recording_dir).unwrap();
    let clock = ReplayClock::new();
    let started = clock.start();
    let streams: Vec<LiveStream> = [StreamRole::Frontal, StreamRole::Depth]
        .into_iter()
        .map(|role| {
            let source =
                ReplaySource::new(&recording, role, Pace::Original, false, clock.clone()).unwrap();
            LiveStream::start(move || Ok(source), 8, WhenFull::DropNewest).unwrap()
        })
        .collect();
    let (first_ns, _) = recording.time_span_ns();
    // One consumer thread per stream, as the GUI and the recorder do.
    let consumers: Vec<_> = streams
        .into_iter()
        .map(|stream| {
            std::thread::spawn(move || {
                let mut arrivals = Vec::new();
                while let Some(frame) = stream.recv() {
                    let due_s = (frame.timestamp_ns - first_ns) as f64 * 1e-9;
                    arrivals.push((started.elapsed().as_secs_f64(), due_s));
                }
                (arrivals, stream.finish().unwrap())
            })
        })
        .collect();
    let mut arrivals = Vec::new();
    for consumer in consumers {
        let (stream_arrivals, counters) = consumer.join().unwrap();
        assert_eq!(counters.dropped, 0);
        assert_eq!(stream_arrivals.len(), 45);
        arrivals.extend(stream_arrivals);
    }
    let (last_arrival_s, span_s) = arrivals
        .iter()
        .copied()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    assert!(span_s > 1.4);
    let ratio = last_arrival_s / span_s;
    assert!(
        (0.9..=1.1).contains(&ratio),
        "replay took {ratio:.3} times the recorded span"
    );
    // No frame comes early (beyond timer granularity) nor later than 10 % of the span.
    for (arrival_s, due_s) in arrivals {
        let lateness = arrival_s - due_s;
        assert!(
            lateness > -0.005 && lateness < 0.1 * span_s,
            "frame due at {due_s} s came at {arrival_s} s"
        );
    }
}

#[test]
fn slow_consumer_makes_the_source_drop_and_count_frames() {
    // 300 frames at 300 fps (1 s) into a 4-frame queue, read at most 50 frames/s.
    let source = small_source(StreamRole::Depth, 300, 300.0, 0);
    let scene_frames = 300;
    let stream = LiveStream::start(
        move || {
            Ok(PacedSource {
                inner: source,
                started: None,
            })
        },
        4,
        WhenFull::DropNewest,
    )
    .unwrap();
    let mut received = Vec::new();
    while let Some(frame) = stream.recv() {
        assert!(stream.queued() <= 4, "queue grew beyond its capacity");
        received.push(frame.index);
        std::thread::sleep(Duration::from_millis(20));
    }
    let counters = stream.finish().unwrap();
    assert_eq!(counters.produced, scene_frames);
    assert_eq!(received.len() as u64 + counters.dropped, scene_frames);
    assert!(
        counters.dropped > scene_frames / 2,
        "only {} dropped",
        counters.dropped
    );
    // What was delivered is in order: drops remove frames, never reorder them.
    assert!(received.windows(2).all(|w| w[0] < w[1]));
}

/// Runs a synthetic source at its nominal frame rate, like a camera.
struct PacedSource {
    inner: SyntheticSource,
    started: Option<Instant>,
}

impl FrameSource for PacedSource {
    fn info(&self) -> &StreamInfo {
        self.inner.info()
    }
    fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError> {
        let started = *self.started.get_or_insert_with(Instant::now);
        let frame = self.inner.next_frame()?;
        if let Some(frame) = &frame {
            let due = Duration::from_nanos(frame.timestamp_ns as u64);
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        Ok(frame)
    }
}

fn replay_validate(dir: &Path) -> (bool, String) {
    let output = Command::new(BIN)
        .arg("replay")
        .arg(dir)
        .arg("--validate")
        .output()
        .unwrap();
    (
        output.status.success(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// A fresh valid recording for one damage scenario.
fn fresh(parent: &Path, name: &str) -> PathBuf {
    let dir = parent.join(name);
    write_recording(&dir, 4, 30.0);
    dir
}

#[test]
fn damaged_recordings_are_reported_naming_the_file() {
    let root = tempfile::tempdir().unwrap();

    // Corrupt JPEG: valid markers, garbage inside. Only a full decode notices.
    let dir = fresh(root.path(), "corrupt");
    let bad = dir.join("frontal/000002.jpg");
    let mut bytes = std::fs::read(&bad).unwrap();
    let n = bytes.len();
    for b in &mut bytes[20..n - 2] {
        *b = 0x5A;
    }
    std::fs::write(&bad, &bytes).unwrap();
    let error = Recording::open(&dir).unwrap().validate().unwrap_err();
    assert!(error.to_string().contains("frontal/000002.jpg"), "{error}");
    let (ok, stderr) = replay_validate(&dir);
    assert!(!ok && stderr.contains("frontal/000002.jpg"), "{stderr}");

    // Truncated JPEG and truncated depth PNG: reading the frame already fails.
    let dir = fresh(root.path(), "truncated");
    let jpeg = dir.join("frontal/000001.jpg");
    let bytes = std::fs::read(&jpeg).unwrap();
    std::fs::write(&jpeg, &bytes[..bytes.len() / 2]).unwrap();
    let recording = Recording::open(&dir).unwrap();
    let error = recording
        .stream(StreamRole::Frontal)
        .unwrap()
        .read_frame(1)
        .unwrap_err();
    assert!(
        error.to_string().contains("frontal/000001.jpg") && error.to_string().contains("truncated"),
        "{error}"
    );
    let (ok, stderr) = replay_validate(&dir);
    assert!(!ok && stderr.contains("frontal/000001.jpg"), "{stderr}");

    let dir = fresh(root.path(), "truncated_png");
    let png = dir.join("depth/000003.png");
    let bytes = std::fs::read(&png).unwrap();
    std::fs::write(&png, &bytes[..bytes.len() - 40]).unwrap();
    let (ok, stderr) = replay_validate(&dir);
    assert!(!ok && stderr.contains("depth/000003.png"), "{stderr}");

    // A frame file listed in the timestamps but missing on disk.
    let dir = fresh(root.path(), "missing_frame");
    std::fs::remove_file(dir.join("profile/000002.png")).unwrap();
    let (ok, stderr) = replay_validate(&dir);
    assert!(!ok && stderr.contains("profile/000002.png"), "{stderr}");

    // Missing manifest.
    let dir = fresh(root.path(), "no_manifest");
    std::fs::remove_file(dir.join(MANIFEST_FILE)).unwrap();
    let error = Recording::open(&dir).unwrap_err();
    assert!(matches!(error, CaptureError::ManifestMissing { .. }));
    assert!(
        error.to_string().contains("no_manifest/manifest.json"),
        "{error}"
    );
    let (ok, stderr) = replay_validate(&dir);
    assert!(!ok && stderr.contains("manifest.json"), "{stderr}");

    // Unknown format version.
    let dir = fresh(root.path(), "future");
    let manifest = dir.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&manifest).unwrap();
    std::fs::write(
        &manifest,
        text.replace("\"format_version\": 1", "\"format_version\": 7"),
    )
    .unwrap();
    let error = Recording::open(&dir).unwrap_err();
    assert!(
        matches!(
            error,
            CaptureError::UnsupportedFormatVersion { found: 7, .. }
        ),
        "{error}"
    );
    assert!(error.to_string().contains("future/manifest.json"));
    let (ok, stderr) = replay_validate(&dir);
    assert!(!ok && stderr.contains("version 7"), "{stderr}");

    // A stream with no frames.
    let dir = fresh(root.path(), "empty_stream");
    std::fs::write(
        dir.join("profile").join(TIMESTAMPS_FILE),
        "frame_index,capture_time_ns\n",
    )
    .unwrap();
    let error = Recording::open(&dir).unwrap_err();
    assert!(matches!(error, CaptureError::NoFrames { .. }));
    assert!(
        error.to_string().contains("profile/timestamps.csv"),
        "{error}"
    );
    let (ok, stderr) = replay_validate(&dir);
    assert!(!ok && stderr.contains("profile/timestamps.csv"), "{stderr}");

    // A malformed timestamps line.
    let dir = fresh(root.path(), "bad_line");
    let timestamps = dir.join("depth").join(TIMESTAMPS_FILE);
    let text = std::fs::read_to_string(&timestamps).unwrap();
    std::fs::write(&timestamps, text.replacen("\n1,", "\nx1,", 1)).unwrap();
    let error = Recording::open(&dir).unwrap_err();
    assert!(
        error.to_string().contains("depth/timestamps.csv, line 3"),
        "{error}"
    );

    // And a healthy recording validates.
    let dir = fresh(root.path(), "healthy");
    let (ok, stderr) = replay_validate(&dir);
    assert!(ok, "{stderr}");
}

fn write_tum_sequence(dir: &Path) -> Vec<Vec<u16>> {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let (w, h) = (16u32, 12u32);
    let mut rgb_index = String::from("# color images\n# file: 'test'\n# timestamp filename\n");
    let mut depth_index = String::from("# depth maps\n# timestamp filename\n");
    let mut depth_values = Vec::new();
    for k in 0..3u32 {
        let t_rgb = format!("1305031102.{:06}", 175304 + k * 33333);
        let t_depth = format!("1305031102.{:06}", 160407 + k * 33333);
        let rgb = image::RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x * 10) as u8, (y * 20) as u8, (k * 50) as u8])
        });
        rgb.save(dir.join(format!("rgb/{t_rgb}.png"))).unwrap();
        // 5000 units per metre: 1 m = 5000, 0.8123 m = 4061.5 -> stored 4062.
        let values: Vec<u16> = (0..w * h)
            .map(|i| {
                if i % 7 == 0 {
                    0
                } else {
                    4000 + (i as u16) * 3 + k as u16
                }
            })
            .collect();
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, values.clone())
            .unwrap()
            .save(dir.join(format!("depth/{t_depth}.png")))
            .unwrap();
        depth_values.push(values);
        rgb_index.push_str(&format!("{t_rgb} rgb/{t_rgb}.png\n"));
        depth_index.push_str(&format!("{t_depth} depth/{t_depth}.png\n"));
    }
    std::fs::write(dir.join("rgb.txt"), rgb_index).unwrap();
    std::fs::write(dir.join("depth.txt"), depth_index).unwrap();
    depth_values
}

#[test]
fn tum_sequence_imports_as_a_booth_recording() {
    let root = tempfile::tempdir().unwrap();
    let tum = root.path().join("rgbd_dataset_test");
    let raw_depth = write_tum_sequence(&tum);
    let out = root.path().join("imported");
    let summary = import_tum(
        &tum,
        &out,
        Intrinsics {
            fx: 517.3,
            fy: 516.5,
            cx: 318.6,
            cy: 255.3,
        },
    )
    .unwrap();
    assert_eq!((summary.colour_frames, summary.depth_frames), (3, 3));

    let recording = Recording::open(&out).unwrap();
    recording.validate().unwrap();
    let depth = recording.stream(StreamRole::Depth).unwrap();
    assert_eq!(depth.frames[0].1, 1_305_031_102_160_407_000);
    assert_eq!(depth.frames[2].1, 1_305_031_102_227_073_000);
    for (k, raw) in raw_depth.iter().enumerate() {
        let frame = depth.read_frame(k).unwrap();
        let mm = frame.depth().unwrap();
        for (stored, tum_units) in mm.iter().zip(raw) {
            // 5000 units per metre = 5 units per millimetre, rounded to the nearest mm.
            assert!((f64::from(*stored) - f64::from(*tum_units) / 5.0).abs() <= 0.5);
            assert_eq!(*stored == 0, *tum_units == 0);
        }
    }
    let colour = recording
        .stream(StreamRole::Frontal)
        .unwrap()
        .read_frame(1)
        .unwrap();
    let rgb = colour.to_rgb().unwrap();
    assert_eq!(rgb.get_pixel(3, 2).0, [30, 40, 50]);

    // Replays through the same CLI as a booth recording.
    let output = Command::new(BIN)
        .args(["replay", "--info"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(output.status.success());
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("depth: 16x12 Depth16, 3 frames"),
        "{stdout}"
    );

    // A malformed index line is reported with file and line.
    std::fs::write(
        tum.join("depth.txt"),
        "# header\n1305031102.16 depth/a.png extra\n",
    )
    .unwrap();
    let error = import_tum(
        &tum,
        &root.path().join("again"),
        Intrinsics {
            fx: 525.0,
            fy: 525.0,
            cx: 7.5,
            cy: 5.5,
        },
    )
    .unwrap_err();
    assert!(error.to_string().contains("depth.txt, line 2"), "{error}");
}

#[test]
fn cli_records_from_synthetic_and_recorded_devices() {
    let root = tempfile::tempdir().unwrap();
    let source = root.path().join("source");
    write_recording(&source, 30, 30.0);
    let out = root.path().join("take");
    let output = Command::new(BIN)
        .args(["record", "--depth", "synthetic", "--seconds", "1"])
        .arg("--frontal")
        .arg(&source)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let recording = Recording::open(&out).unwrap();
    recording.validate().unwrap();
    let frontal = recording.stream(StreamRole::Frontal).unwrap();
    assert_eq!(frontal.info.pixel_format, PixelFormat::Mjpeg);
    // The recorded frontal frames are the source recording's frames, byte for byte.
    let original = Recording::open(&source).unwrap();
    let original_frontal = original.stream(StreamRole::Frontal).unwrap();
    assert!(
        frontal.frames.len() >= 20,
        "{} frontal frames",
        frontal.frames.len()
    );
    for k in 0..frontal.frames.len() {
        assert_eq!(
            frontal.read_frame(k).unwrap(),
            original_frontal.read_frame(k).unwrap()
        );
    }
    // The synthetic depth sensor delivers ~30 frames in one second (640x480 renders).
    let depth = recording.stream(StreamRole::Depth).unwrap();
    assert!(
        depth.frames.len() >= 10,
        "{} depth frames",
        depth.frames.len()
    );

    // A missing webcam is named in the error.
    let output = Command::new(BIN)
        .args([
            "record",
            "--frontal",
            "no-such-camera-xyz",
            "--seconds",
            "1",
            "--out",
        ])
        .arg(root.path().join("never"))
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("no-such-camera-xyz") && stderr.contains("not found"),
        "{stderr}"
    );
}

#[test]
fn missing_devices_are_named_in_the_error() {
    let error = start_stream(
        StreamRole::Profile,
        &DeviceSpec::Webcam("no-such-camera-xyz".into()),
        CameraMode::default(),
        None,
        0,
    )
    .err()
    .unwrap();
    assert!(
        error.to_string().contains("'no-such-camera-xyz' not found"),
        "{error}"
    );
    let error = start_stream(
        StreamRole::Depth,
        &DeviceSpec::parse("./no/such/recording"),
        CameraMode::default(),
        None,
        0,
    )
    .err()
    .unwrap();
    assert!(
        error
            .to_string()
            .contains("no/such/recording/manifest.json"),
        "{error}"
    );
}

#[test]
fn recording_from_live_streams_counts_what_it_wrote() {
    let root = tempfile::tempdir().unwrap();
    let source = root.path().join("source");
    write_recording(&source, 20, 30.0);
    let streams = vec![
        start_stream(
            StreamRole::Frontal,
            &DeviceSpec::Recording(source.clone()),
            CameraMode::default(),
            None,
            0,
        )
        .unwrap(),
        start_stream(
            StreamRole::Depth,
            &DeviceSpec::Recording(source.clone()),
            CameraMode::default(),
            None,
            0,
        )
        .unwrap(),
    ];
    let out = root.path().join("copy");
    let summaries = record(streams, 2.0, &out, None).unwrap();
    for summary in &summaries {
        assert_eq!(summary.frames_written, 20, "{:?}", summary.info.role);
        assert_eq!(summary.counters.dropped, 0);
    }
    let copy = Recording::open(&out).unwrap();
    let original = Recording::open(&source).unwrap();
    for role in [StreamRole::Frontal, StreamRole::Depth] {
        assert_eq!(
            copy.stream(role).unwrap().frames,
            original.stream(role).unwrap().frames
        );
    }
}

#[test]
fn demo_recording_replays_in_a_loop_and_synchronises() {
    let demo = airway_booth::capture::devices::demo_recording_dir(None);
    let recording = Recording::open(&demo).unwrap();
    assert_eq!(
        recording.validate().unwrap() as usize,
        recording
            .streams()
            .iter()
            .map(|s| s.frames.len())
            .sum::<usize>()
    );
    let frontal = recording.stream(StreamRole::Frontal).unwrap();
    let depth = recording.stream(StreamRole::Depth).unwrap();
    assert_eq!(frontal.info.pixel_format, PixelFormat::Mjpeg);
    assert!(
        recording.stream(StreamRole::Profile).is_none(),
        "no profile frames may be invented"
    );

    // Every frontal frame pairs with one depth frame within half a frame interval.
    let times = |s: &airway_booth::capture::recording::RecordedStream| {
        s.frames.iter().map(|f| f.1).collect::<Vec<_>>()
    };
    let half_interval = (0.5e9 / frontal.info.nominal_fps) as i64;
    let report = group_by_timestamp(
        &[
            (StreamRole::Frontal, &times(frontal)),
            (StreamRole::Depth, &times(depth)),
        ],
        half_interval,
    )
    .unwrap();
    assert_eq!(report.groups.len(), frontal.frames.len());
    assert_eq!(report.unmatched_count(), 0);

    // What the booth opens when no camera is configured: both streams, looping.
    let sources = open_demo(None).unwrap();
    let mut roles: Vec<StreamRole> = sources.iter().map(|s| s.info().role).collect();
    roles.sort();
    assert_eq!(roles, vec![StreamRole::Frontal, StreamRole::Depth]);

    // Looping, stepped: the second pass continues the timeline.
    let n = frontal.frames.len();
    let mut stepped = ReplaySource::new(
        &recording,
        StreamRole::Frontal,
        Pace::AsFastAsPossible,
        true,
        ReplayClock::new(),
    )
    .unwrap();
    let frames: Vec<Frame> = (0..n + 2)
        .map(|_| stepped.next_frame().unwrap().unwrap())
        .collect();
    assert!(frames
        .windows(2)
        .all(|w| w[1].timestamp_ns > w[0].timestamp_ns && w[1].index > w[0].index));
    assert_eq!(frames[n].data, frames[0].data);
    assert_eq!(stepped.loops_done(), 1);
}
