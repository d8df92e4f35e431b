//! The provenance of a configured source ([`crate::domain::CaptureSource`]): a device keeps the
//! operator's device string and what the device reported (product name and bus path); a
//! recording keeps its path and a content hash of its files, so the same take is recognised
//! under another path; the demo recording shipped with the application is recognised by
//! path, whether it was configured as `demo` or typed as a folder.

use std::io::Read;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::devices::{demo_recording_dir, DeviceSpec};
use super::error::CaptureError;
use crate::domain::CaptureSource;

/// Deepest folder level read below a recording (`<role>/<index>.jpg` is level 2).
const MAX_DEPTH: usize = 4;

/// SHA-256 over every regular file below `dir`: for each, in byte order of its relative path,
/// the path, a NUL, its length as 8 little-endian bytes and its bytes. Read in 64 KiB blocks
/// (constant memory); symbolic links are not followed, so a link loop cannot make it spin.
pub fn recording_fingerprint(dir: &Path) -> Result<String, CaptureError> {
    let mut files = Vec::new();
    collect_files(dir, dir, 0, &mut files)?;
    files.sort();
    let mut hasher = Sha256::new();
    let mut buffer = vec![0u8; 64 * 1024];
    for relative in &files {
        let path = dir.join(relative);
        let mut file = std::fs::File::open(&path).map_err(|e| CaptureError::io(&path, e))?;
        let length = file
            .metadata()
            .map_err(|e| CaptureError::io(&path, e))?
            .len();
        hasher.update(relative.to_string_lossy().as_bytes());
        hasher.update([0u8]);
        hasher.update(length.to_le_bytes());
        loop {
            let read = file
                .read(&mut buffer)
                .map_err(|e| CaptureError::io(&path, e))?;
            if read == 0 {
                break;
            }
            hasher.update(&buffer[..read]);
        }
    }
    Ok(hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

fn collect_files(
    root: &Path,
    dir: &Path,
    depth: usize,
    files: &mut Vec<PathBuf>,
) -> Result<(), CaptureError> {
    if depth > MAX_DEPTH {
        return Ok(());
    }
    for entry in std::fs::read_dir(dir).map_err(|e| CaptureError::io(dir, e))? {
        let entry = entry.map_err(|e| CaptureError::io(dir, e))?;
        let path = entry.path();
        let kind = entry.file_type().map_err(|e| CaptureError::io(&path, e))?;
        if kind.is_dir() {
            collect_files(root, &path, depth + 1, files)?;
        } else if kind.is_file() {
            if let Ok(relative) = path.strip_prefix(root) {
                files.push(relative.to_path_buf());
            }
        }
    }
    Ok(())
}

/// Whether `dir` is the demo recording the booth replays for `demo` sources.
pub fn is_demo_recording(dir: &Path) -> bool {
    match (
        std::fs::canonicalize(dir),
        std::fs::canonicalize(demo_recording_dir(None)),
    ) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// The source of the demo recording.
pub fn demo_source() -> Result<CaptureSource, CaptureError> {
    let dir = demo_recording_dir(None);
    Ok(CaptureSource::Demo {
        sha256: recording_fingerprint(&dir)?,
        path: dir.display().to_string(),
    })
}

/// The source of a stream opened from the device string `spec_text`; `reported` is what the
/// open stream says about its device (`StreamInfo::device`). Reads a recording's files to hash
/// them, so call it off the UI thread.
pub fn describe_device(spec_text: &str, reported: &str) -> Result<CaptureSource, CaptureError> {
    Ok(match DeviceSpec::parse(spec_text) {
        DeviceSpec::Synthetic => CaptureSource::Synthetic {
            description: reported.to_string(),
        },
        DeviceSpec::Recording(dir) if is_demo_recording(&dir) => demo_source()?,
        DeviceSpec::Recording(dir) => CaptureSource::Recording {
            sha256: recording_fingerprint(&dir)?,
            path: dir.display().to_string(),
            description: reported.to_string(),
        },
        DeviceSpec::Webcam(_) | DeviceSpec::OpenNi(_) => CaptureSource::Device {
            spec: spec_text.to_string(),
            description: reported.to_string(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fingerprint_changes_with_a_byte_or_a_name_and_not_with_the_folder() {
        let a = tempfile::tempdir().unwrap();
        std::fs::create_dir(a.path().join("frontal")).unwrap();
        std::fs::write(a.path().join("manifest.json"), b"{}").unwrap();
        std::fs::write(a.path().join("frontal/000000.jpg"), b"\xff\xd8abc").unwrap();
        let first = recording_fingerprint(a.path()).unwrap();
        assert_eq!(first.len(), 64);
        // Hand computation of the definition for the same two files, in path order.
        let mut expected = Sha256::new();
        for (name, bytes) in [
            ("frontal/000000.jpg", &b"\xff\xd8abc"[..]),
            ("manifest.json", &b"{}"[..]),
        ] {
            expected.update(name.as_bytes());
            expected.update([0u8]);
            expected.update((bytes.len() as u64).to_le_bytes());
            expected.update(bytes);
        }
        let expected: String = expected
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(first, expected);
        let b = tempfile::tempdir().unwrap();
        std::fs::create_dir(b.path().join("frontal")).unwrap();
        std::fs::write(b.path().join("manifest.json"), b"{}").unwrap();
        std::fs::write(b.path().join("frontal/000000.jpg"), b"\xff\xd8abc").unwrap();
        assert_eq!(recording_fingerprint(b.path()).unwrap(), first);
        std::fs::write(b.path().join("frontal/000000.jpg"), b"\xff\xd8abd").unwrap();
        assert_ne!(recording_fingerprint(b.path()).unwrap(), first);
        std::fs::rename(
            b.path().join("frontal/000000.jpg"),
            b.path().join("frontal/000001.jpg"),
        )
        .unwrap();
        std::fs::write(b.path().join("frontal/000001.jpg"), b"\xff\xd8abc").unwrap();
        assert_ne!(recording_fingerprint(b.path()).unwrap(), first);
        let missing = recording_fingerprint(&b.path().join("nope")).unwrap_err();
        assert!(missing.to_string().contains("nope"), "{missing}");
    }

    #[test]
    fn the_demo_folder_typed_as_a_recording_is_still_the_demo() {
        let demo = demo_recording_dir(None);
        let typed = describe_device(&demo.display().to_string(), "whatever").unwrap();
        assert!(matches!(typed, CaptureSource::Demo { .. }), "{typed:?}");
        assert_eq!(typed, demo_source().unwrap());
        let camera =
            describe_device("/dev/video0", "HD Pro Webcam C920 (usb-0000:00:14.0-2)").unwrap();
        assert_eq!(
            camera,
            CaptureSource::Device {
                spec: "/dev/video0".into(),
                description: "HD Pro Webcam C920 (usb-0000:00:14.0-2)".into()
            }
        );
        assert!(matches!(
            describe_device("synthetic", "synthetic depth").unwrap(),
            CaptureSource::Synthetic { .. }
        ));
    }
}
