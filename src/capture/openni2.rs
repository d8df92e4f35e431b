//! Depth sensors through OpenNI 2 (PrimeSense Carmine, Asus Xtion, Orbbec Astra, Kinect v1
//! through the Freenect driver): the booth's depth camera (thesis 5.3). Built only with the
//! cargo feature `openni2`, linked against Debian's `libopenni2-dev`.
//!
//! The surface is deliberately small: open a device by URI, stream 640×480 depth in
//! millimetres (`ONI_PIXEL_FORMAT_DEPTH_1_MM`) and derive intrinsics from the stream's fields of
//! view. Everything else (queueing, recording, sync) is shared with the other sources. This
//! backend has not been run against hardware in development (no sensor available); it is
//! compiled in CI.

use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::sync::OnceLock;

use super::error::CaptureError;
use super::frame::{Frame, FrameData, Intrinsics, PixelFormat, StreamInfo, StreamRole};
use super::source::{capture_clock_ns, FrameSource};

/// Mirrors of the C declarations in `/usr/include/openni2/OniCTypes.h` and `OniCEnums.h`.
mod ffi {
    use std::ffi::{c_char, c_int, c_void};

    pub type OniStatus = c_int;
    pub const ONI_STATUS_OK: OniStatus = 0;
    pub const ONI_SENSOR_DEPTH: c_int = 3;
    pub const ONI_PIXEL_FORMAT_DEPTH_1_MM: c_int = 100;
    pub const ONI_STREAM_PROPERTY_HORIZONTAL_FOV: c_int = 1;
    pub const ONI_STREAM_PROPERTY_VERTICAL_FOV: c_int = 2;
    pub const ONI_STREAM_PROPERTY_VIDEO_MODE: c_int = 3;
    /// ONI_CREATE_API_VERSION(2, 2).
    pub const ONI_API_VERSION: c_int = 2 * 1000 + 2;
    pub const ONI_MAX_STR: usize = 256;
    pub const READ_TIMEOUT_MS: c_int = 2000;

    #[repr(C)]
    pub struct OniDeviceInfo {
        pub uri: [c_char; ONI_MAX_STR],
        pub vendor: [c_char; ONI_MAX_STR],
        pub name: [c_char; ONI_MAX_STR],
        pub usb_vendor_id: u16,
        pub usb_product_id: u16,
    }

    #[repr(C)]
    #[derive(Clone, Copy)]
    pub struct OniVideoMode {
        pub pixel_format: c_int,
        pub resolution_x: c_int,
        pub resolution_y: c_int,
        pub fps: c_int,
    }

    #[repr(C)]
    pub struct OniFrame {
        pub data_size: c_int,
        pub data: *mut c_void,
        pub sensor_type: c_int,
        pub timestamp: u64,
        pub frame_index: c_int,
        pub width: c_int,
        pub height: c_int,
        pub video_mode: OniVideoMode,
        pub cropping_enabled: c_int,
        pub crop_origin_x: c_int,
        pub crop_origin_y: c_int,
        pub stride: c_int,
    }

    pub enum OniDevice {}
    pub enum OniStream {}

    #[link(name = "OpenNI2")]
    extern "C" {
        pub fn oniInitialize(api_version: c_int) -> OniStatus;
        pub fn oniGetExtendedError() -> *const c_char;
        pub fn oniGetDeviceList(devices: *mut *mut OniDeviceInfo, count: *mut c_int) -> OniStatus;
        pub fn oniReleaseDeviceList(devices: *mut OniDeviceInfo) -> OniStatus;
        pub fn oniDeviceOpen(uri: *const c_char, device: *mut *mut OniDevice) -> OniStatus;
        pub fn oniDeviceClose(device: *mut OniDevice) -> OniStatus;
        pub fn oniDeviceCreateStream(
            device: *mut OniDevice,
            sensor_type: c_int,
            stream: *mut *mut OniStream,
        ) -> OniStatus;
        pub fn oniStreamDestroy(stream: *mut OniStream);
        pub fn oniStreamStart(stream: *mut OniStream) -> OniStatus;
        pub fn oniStreamStop(stream: *mut OniStream);
        pub fn oniStreamReadFrame(stream: *mut OniStream, frame: *mut *mut OniFrame) -> OniStatus;
        pub fn oniWaitForAnyStream(
            streams: *mut *mut OniStream,
            count: c_int,
            ready: *mut c_int,
            timeout_ms: c_int,
        ) -> OniStatus;
        pub fn oniFrameRelease(frame: *mut OniFrame);
        pub fn oniStreamSetProperty(
            stream: *mut OniStream,
            property: c_int,
            data: *const c_void,
            size: c_int,
        ) -> OniStatus;
        pub fn oniStreamGetProperty(
            stream: *mut OniStream,
            property: c_int,
            data: *mut c_void,
            size: *mut c_int,
        ) -> OniStatus;
    }
}

fn last_error() -> String {
    // SAFETY: OpenNI returns a pointer to a static, NUL-terminated buffer (or null).
    let text = unsafe { ffi::oniGetExtendedError() };
    if text.is_null() {
        return "unknown OpenNI error".into();
    }
    // SAFETY: non-null and NUL-terminated, per the OpenNI API.
    unsafe { CStr::from_ptr(text) }
        .to_string_lossy()
        .into_owned()
}

fn initialize() -> Result<(), CaptureError> {
    static INIT: OnceLock<Result<(), String>> = OnceLock::new();
    INIT.get_or_init(|| {
        // SAFETY: plain C call; OpenNI may be initialised from any thread.
        let status = unsafe { ffi::oniInitialize(ffi::ONI_API_VERSION) };
        if status == ffi::ONI_STATUS_OK {
            Ok(())
        } else {
            Err(last_error())
        }
    })
    .clone()
    .map_err(|reason| CaptureError::Device {
        device: "OpenNI2".into(),
        reason,
    })
}

fn c_text(field: &[c_char]) -> String {
    let bytes: Vec<u8> = field
        .iter()
        .take_while(|&&c| c != 0)
        .map(|&c| c as u8)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// A depth sensor OpenNI can see.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DepthSensorDescription {
    pub uri: String,
    pub vendor: String,
    pub name: String,
}

/// Lists connected OpenNI devices.
pub fn list_depth_sensors() -> Result<Vec<DepthSensorDescription>, CaptureError> {
    initialize()?;
    let mut list: *mut ffi::OniDeviceInfo = std::ptr::null_mut();
    let mut count: c_int = 0;
    // SAFETY: OpenNI fills both out-parameters; the list is released below.
    let status = unsafe { ffi::oniGetDeviceList(&mut list, &mut count) };
    if status != ffi::ONI_STATUS_OK {
        return Err(CaptureError::Device {
            device: "OpenNI2".into(),
            reason: last_error(),
        });
    }
    let mut sensors = Vec::new();
    if !list.is_null() {
        for i in 0..usize::try_from(count).unwrap_or(0) {
            // SAFETY: OpenNI returned `count` contiguous entries starting at `list`.
            let info = unsafe { &*list.add(i) };
            sensors.push(DepthSensorDescription {
                uri: c_text(&info.uri),
                vendor: c_text(&info.vendor),
                name: c_text(&info.name),
            });
        }
        // SAFETY: `list` came from oniGetDeviceList.
        unsafe { ffi::oniReleaseDeviceList(list) };
    }
    Ok(sensors)
}

/// An open OpenNI depth stream.
pub struct OpenNiDepthSource {
    device: *mut ffi::OniDevice,
    stream: *mut ffi::OniStream,
    info: StreamInfo,
    next_index: u64,
}

impl OpenNiDepthSource {
    /// Opens the device with `uri` (the first device when `uri` is empty) and starts a
    /// 640×480, 30 fps, 1 mm depth stream.
    pub fn open(uri: &str) -> Result<OpenNiDepthSource, CaptureError> {
        initialize()?;
        let sensors = list_depth_sensors()?;
        let chosen = if uri.is_empty() {
            sensors.first()
        } else {
            sensors.iter().find(|s| s.uri == uri)
        }
        .ok_or_else(|| CaptureError::DeviceNotFound {
            device: if uri.is_empty() {
                "openni2".into()
            } else {
                uri.to_string()
            },
            available: if sensors.is_empty() {
                "no OpenNI depth sensors found".into()
            } else {
                format!(
                    "OpenNI devices: {}",
                    sensors
                        .iter()
                        .map(|s| s.uri.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            },
        })?
        .clone();
        let device_name = format!("{} {} ({})", chosen.vendor, chosen.name, chosen.uri);
        let fail = |what: &str| CaptureError::Device {
            device: device_name.clone(),
            reason: format!("{what}: {}", last_error()),
        };
        let c_uri = CString::new(chosen.uri.clone()).map_err(|_| CaptureError::Device {
            device: device_name.clone(),
            reason: "device URI contains a NUL byte".into(),
        })?;
        let mut device: *mut ffi::OniDevice = std::ptr::null_mut();
        // SAFETY: valid C string and out-pointer.
        if unsafe { ffi::oniDeviceOpen(c_uri.as_ptr(), &mut device) } != ffi::ONI_STATUS_OK {
            return Err(fail("cannot open device"));
        }
        let mut stream: *mut ffi::OniStream = std::ptr::null_mut();
        // SAFETY: `device` is open.
        if unsafe { ffi::oniDeviceCreateStream(device, ffi::ONI_SENSOR_DEPTH, &mut stream) }
            != ffi::ONI_STATUS_OK
        {
            let error = fail("no depth stream");
            // SAFETY: `device` is open and owned here.
            unsafe { ffi::oniDeviceClose(device) };
            return Err(error);
        }
        // From here on Drop releases the stream and device.
        let mut source = OpenNiDepthSource {
            device,
            stream,
            info: StreamInfo {
                role: StreamRole::Depth,
                width: 640,
                height: 480,
                pixel_format: PixelFormat::Depth16,
                nominal_fps: 30.0,
                intrinsics: Intrinsics::from_horizontal_fov(640, 480, 58f64.to_radians()),
                depth_scale_mm: Some(1.0),
                device: device_name.clone(),
            },
            next_index: 0,
        };
        let mode = ffi::OniVideoMode {
            pixel_format: ffi::ONI_PIXEL_FORMAT_DEPTH_1_MM,
            resolution_x: 640,
            resolution_y: 480,
            fps: 30,
        };
        // SAFETY: the property is an OniVideoMode of the given size.
        let status = unsafe {
            ffi::oniStreamSetProperty(
                stream,
                ffi::ONI_STREAM_PROPERTY_VIDEO_MODE,
                (&mode as *const ffi::OniVideoMode).cast::<c_void>(),
                std::mem::size_of::<ffi::OniVideoMode>() as c_int,
            )
        };
        if status != ffi::ONI_STATUS_OK {
            return Err(fail("sensor does not offer 640x480 @ 30 fps in 1 mm units"));
        }
        let hfov = source.float_property(ffi::ONI_STREAM_PROPERTY_HORIZONTAL_FOV);
        let vfov = source.float_property(ffi::ONI_STREAM_PROPERTY_VERTICAL_FOV);
        if let (Some(h), Some(v)) = (hfov, vfov) {
            let (w, ht) = (640.0, 480.0);
            source.info.intrinsics = Intrinsics {
                fx: w / 2.0 / (h / 2.0).tan(),
                fy: ht / 2.0 / (v / 2.0).tan(),
                cx: (w - 1.0) / 2.0,
                cy: (ht - 1.0) / 2.0,
            };
        }
        // SAFETY: stream was created above.
        if unsafe { ffi::oniStreamStart(stream) } != ffi::ONI_STATUS_OK {
            return Err(fail("cannot start depth stream"));
        }
        Ok(source)
    }

    fn float_property(&self, property: c_int) -> Option<f64> {
        let mut value: f32 = 0.0;
        let mut size = std::mem::size_of::<f32>() as c_int;
        // SAFETY: the FOV properties are single floats.
        let status = unsafe {
            ffi::oniStreamGetProperty(
                self.stream,
                property,
                (&mut value as *mut f32).cast::<c_void>(),
                &mut size,
            )
        };
        (status == ffi::ONI_STATUS_OK && value.is_finite() && value > 0.0)
            .then_some(f64::from(value))
    }
}

impl FrameSource for OpenNiDepthSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError> {
        let fail = |what: &str| CaptureError::Device {
            device: self.info.device.clone(),
            reason: format!("{what}: {}", last_error()),
        };
        let mut streams = [self.stream];
        let mut ready: c_int = -1;
        // SAFETY: one valid stream handle.
        let status = unsafe {
            ffi::oniWaitForAnyStream(streams.as_mut_ptr(), 1, &mut ready, ffi::READ_TIMEOUT_MS)
        };
        if status != ffi::ONI_STATUS_OK {
            return Err(fail("no depth frame within 2 s"));
        }
        let mut frame: *mut ffi::OniFrame = std::ptr::null_mut();
        // SAFETY: the stream has a frame ready; OpenNI allocates it and we release it below.
        if unsafe { ffi::oniStreamReadFrame(self.stream, &mut frame) } != ffi::ONI_STATUS_OK
            || frame.is_null()
        {
            return Err(fail("cannot read depth frame"));
        }
        // SAFETY: non-null frame from OpenNI, valid until oniFrameRelease.
        let result = unsafe { copy_depth(&*frame, &self.info) };
        // SAFETY: releases the frame read above.
        unsafe { ffi::oniFrameRelease(frame) };
        let values = result.map_err(|reason| CaptureError::Device {
            device: self.info.device.clone(),
            reason,
        })?;
        let index = self.next_index;
        self.next_index += 1;
        Ok(Some(Frame {
            index,
            timestamp_ns: capture_clock_ns(),
            width: self.info.width,
            height: self.info.height,
            data: FrameData::Depth16(values.into()),
        }))
    }
}

/// Copies the depth values out of an OpenNI frame, honouring its row stride.
///
/// # Safety
/// `frame.data` must point to `frame.data_size` readable bytes.
unsafe fn copy_depth(frame: &ffi::OniFrame, info: &StreamInfo) -> Result<Vec<u16>, String> {
    let (width, height) = (info.width as usize, info.height as usize);
    if frame.width as usize != width || frame.height as usize != height {
        return Err(format!(
            "frame is {}x{}, stream is {width}x{height}",
            frame.width, frame.height
        ));
    }
    let stride = usize::try_from(frame.stride).map_err(|_| "negative stride".to_string())?;
    let size = usize::try_from(frame.data_size).map_err(|_| "negative size".to_string())?;
    if stride < width * 2 || size < stride * height || frame.data.is_null() {
        return Err(format!(
            "frame buffer of {size} bytes, stride {stride}, is too small"
        ));
    }
    // SAFETY: checked above that `size` bytes cover `height` rows of `stride` bytes.
    let bytes = unsafe { std::slice::from_raw_parts(frame.data.cast::<u8>(), size) };
    let mut values = Vec::with_capacity(width * height);
    for row in bytes.chunks_exact(stride).take(height) {
        values.extend(
            row[..width * 2]
                .chunks_exact(2)
                .map(|b| u16::from_ne_bytes([b[0], b[1]])),
        );
    }
    Ok(values)
}

impl Drop for OpenNiDepthSource {
    fn drop(&mut self) {
        // SAFETY: stream and device were created in `open` and are released exactly once.
        unsafe {
            ffi::oniStreamStop(self.stream);
            ffi::oniStreamDestroy(self.stream);
            ffi::oniDeviceClose(self.device);
        }
    }
}
