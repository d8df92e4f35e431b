//! USB webcams through nokhwa (Video4Linux on Linux), the booth's two HD colour cameras
//! (thesis 4.2.1).
//!
//! Cameras are asked for MJPEG first: at 1280×720 and 30 fps it is the only format USB 2 UVC
//! webcams deliver at full rate, and the JPEG bytes are kept exactly as received, so recording
//! costs a file write and no re-encoding. Cameras that only offer uncompressed formats are
//! decoded to RGB by nokhwa and recorded as PNG.

use nokhwa::pixel_format::RgbFormat;
use nokhwa::utils::{
    ApiBackend, CameraFormat, CameraIndex, CameraInfo, FrameFormat, RequestedFormat,
    RequestedFormatType, Resolution,
};

use super::error::CaptureError;
use super::frame::{Frame, FrameData, Intrinsics, PixelFormat, StreamInfo, StreamRole};
use super::source::{capture_clock_ns, FrameSource};

/// Horizontal field of view assumed for an uncalibrated HD webcam (a typical 1080p USB webcam
/// such as the Logitech C920 has about 70°); replaced by calibration when one is available.
pub const NOMINAL_WEBCAM_HFOV_DEG: f64 = 70.0;

/// A camera found on the system.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraDescription {
    /// What to pass as `DEV` to open it: the V4L index.
    pub index: String,
    pub name: String,
    pub description: String,
}

impl std::fmt::Display for CameraDescription {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {} ({})", self.index, self.name, self.description)
    }
}

/// Lists the cameras the native backend can see (an empty list when there are none).
pub fn list_cameras() -> Result<Vec<CameraDescription>, CaptureError> {
    let cameras = nokhwa::query(ApiBackend::Auto).map_err(|e| CaptureError::Device {
        device: "camera backend".into(),
        reason: e.to_string(),
    })?;
    Ok(cameras.iter().map(describe).collect())
}

fn describe(info: &CameraInfo) -> CameraDescription {
    CameraDescription {
        index: info.index().as_string(),
        name: info.human_name(),
        description: info.description().to_string(),
    }
}

/// What to open and how.
#[derive(Debug, Clone, PartialEq)]
pub struct WebcamRequest {
    /// A V4L index ("0"), a device path ("/dev/video0") or part of the camera's name.
    pub device: String,
    pub role: StreamRole,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
}

/// An open webcam delivering frames as a [`FrameSource`].
pub struct WebcamSource {
    camera: nokhwa::Camera,
    info: StreamInfo,
    next_index: u64,
}

impl WebcamSource {
    /// Finds and opens the camera, negotiating the closest mode to the requested one (MJPEG
    /// preferred, then YUYV), and starts streaming.
    pub fn open(request: &WebcamRequest) -> Result<WebcamSource, CaptureError> {
        if request.role == StreamRole::Depth {
            return Err(CaptureError::InvalidParameter {
                name: "role",
                reason: "a webcam cannot be the depth stream".into(),
            });
        }
        let (cameras, query_problem) = match nokhwa::query(ApiBackend::Auto) {
            Ok(cameras) => (cameras, String::new()),
            Err(e) => (Vec::new(), format!(": {e}")),
        };
        let found =
            find_camera(&cameras, &request.device).ok_or_else(|| CaptureError::DeviceNotFound {
                device: request.device.clone(),
                available: if cameras.is_empty() {
                    format!("no cameras found{query_problem}")
                } else {
                    format!(
                        "cameras: {}",
                        cameras
                            .iter()
                            .map(|c| describe(c).to_string())
                            .collect::<Vec<_>>()
                            .join("; ")
                    )
                },
            })?;
        let device_error = |reason: String| CaptureError::Device {
            device: format!("{} ({})", request.device, found.human_name()),
            reason,
        };
        let mut last_error = String::new();
        let mut opened = None;
        for format in [FrameFormat::MJPEG, FrameFormat::YUYV] {
            let wanted = CameraFormat::new(
                Resolution::new(request.width, request.height),
                format,
                request.fps,
            );
            let formats = [format];
            let requested =
                RequestedFormat::with_formats(RequestedFormatType::Closest(wanted), &formats);
            match nokhwa::Camera::new(found.index().clone(), requested) {
                Ok(camera) => {
                    opened = Some(camera);
                    break;
                }
                Err(e) => last_error = e.to_string(),
            }
        }
        let mut camera = opened.ok_or_else(|| device_error(last_error))?;
        camera
            .open_stream()
            .map_err(|e| device_error(e.to_string()))?;
        let format = camera.camera_format();
        let (width, height) = (format.width(), format.height());
        let pixel_format = if format.format() == FrameFormat::MJPEG {
            PixelFormat::Mjpeg
        } else {
            PixelFormat::Rgb8
        };
        let info = StreamInfo {
            role: request.role,
            width,
            height,
            pixel_format,
            nominal_fps: f64::from(format.frame_rate()),
            intrinsics: Intrinsics::from_horizontal_fov(
                width,
                height,
                NOMINAL_WEBCAM_HFOV_DEG.to_radians(),
            ),
            depth_scale_mm: None,
            device: format!(
                "{} ({}, {}x{} {} @ {} fps)",
                found.human_name(),
                found.description(),
                width,
                height,
                format.format(),
                format.frame_rate()
            ),
        };
        Ok(WebcamSource {
            camera,
            info,
            next_index: 0,
        })
    }
}

fn find_camera<'a>(cameras: &'a [CameraInfo], device: &str) -> Option<&'a CameraInfo> {
    let wanted_index = device
        .strip_prefix("/dev/video")
        .unwrap_or(device)
        .parse::<u32>()
        .ok();
    cameras.iter().find(|c| match (wanted_index, c.index()) {
        (Some(wanted), CameraIndex::Index(index)) => *index == wanted,
        (Some(_), CameraIndex::String(_)) => false,
        (None, _) => c
            .human_name()
            .to_lowercase()
            .contains(&device.to_lowercase()),
    })
}

impl FrameSource for WebcamSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError> {
        let buffer = self.camera.frame().map_err(|e| CaptureError::Device {
            device: self.info.device.clone(),
            reason: e.to_string(),
        })?;
        // The capture time is taken when the driver hands the frame over.
        let timestamp_ns = capture_clock_ns();
        let resolution = buffer.resolution();
        let data = match buffer.source_frame_format() {
            FrameFormat::MJPEG => FrameData::Jpeg(buffer.buffer().into()),
            _ => FrameData::Rgb8(
                buffer
                    .decode_image::<RgbFormat>()
                    .map_err(|e| CaptureError::Device {
                        device: self.info.device.clone(),
                        reason: e.to_string(),
                    })?
                    .into_raw()
                    .into(),
            ),
        };
        let index = self.next_index;
        self.next_index += 1;
        Ok(Some(Frame {
            index,
            timestamp_ns,
            width: resolution.width(),
            height: resolution.height(),
            data,
        }))
    }
}

impl Drop for WebcamSource {
    fn drop(&mut self) {
        // Nothing to report to: the stream is going away either way.
        let _ = self.camera.stop_stream();
    }
}
