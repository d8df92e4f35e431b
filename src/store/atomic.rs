//! Whole-file writes that a reader or a crash never sees half done: the file is written under a
//! temporary name unique to this process and call, fsynced, moved over (or, for a backup,
//! beside) the target, and the directory is fsynced so that the move itself survives a power
//! cut (POSIX makes a rename durable only once its directory is synced). The settings file, the
//! cohort export and the database backup are all written this way.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// What to do when the target already exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Existing {
    /// Replace it (settings, exports): readers see the old file or the new one.
    Replace,
    /// Refuse with [`io::ErrorKind::AlreadyExists`] (backups: an older one is never
    /// overwritten), atomically — a target created meanwhile by anyone is kept too.
    Refuse,
}

/// Attempts at a fresh temporary name before giving up (each collision means a leftover of an
/// earlier process with the same id).
const NAME_ATTEMPTS: u32 = 64;

/// Creates a new, empty temporary file in `target`'s directory, named after the target, this
/// process and a per-process counter (`.<name>.partial-<pid>-<n>`); a name already taken (a
/// leftover of a crashed process) is skipped, never reused.
pub fn create_temp_beside(target: &Path) -> io::Result<(PathBuf, File)> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = target.file_name().ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} has no file name", target.display()),
        )
    })?;
    let mut last_error = None;
    for _ in 0..NAME_ATTEMPTS {
        let temp = target.with_file_name(format!(
            ".{}.partial-{}-{}",
            name.to_string_lossy(),
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        match OpenOptions::new().write(true).create_new(true).open(&temp) {
            Ok(file) => return Ok((temp, file)),
            Err(error) if error.kind() == io::ErrorKind::AlreadyExists => last_error = Some(error),
            Err(error) => return Err(error),
        }
    }
    Err(last_error.unwrap_or_else(|| io::Error::other("no free temporary name")))
}

/// The directory a path's entry lives in (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    }
}

/// fsyncs a directory, making the entries created, renamed or removed in it durable.
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

/// Moves `temp` to `target` without replacing an existing target: `renameat2` with
/// `RENAME_NOREPLACE` where the kernel and filesystem have it, otherwise a hard link (which
/// fails if the target exists) and removal of the temporary name.
fn move_no_replace(temp: &Path, target: &Path) -> io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        use std::ffi::CString;
        use std::os::unix::ffi::OsStrExt;
        let c = |p: &Path| {
            CString::new(p.as_os_str().as_bytes())
                .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))
        };
        let (from, to) = (c(temp)?, c(target)?);
        // SAFETY: both pointers are NUL-terminated strings that outlive the call.
        let result = unsafe {
            libc::renameat2(
                libc::AT_FDCWD,
                from.as_ptr(),
                libc::AT_FDCWD,
                to.as_ptr(),
                libc::RENAME_NOREPLACE,
            )
        };
        if result == 0 {
            return Ok(());
        }
        let error = io::Error::last_os_error();
        match error.raw_os_error() {
            // Not supported by this kernel or filesystem: fall back to a hard link.
            Some(libc::EINVAL) | Some(libc::ENOSYS) | Some(libc::EOPNOTSUPP) => {}
            _ => return Err(error),
        }
    }
    std::fs::hard_link(temp, target)?;
    std::fs::remove_file(temp)
}

/// fsyncs the finished temporary file `temp` and moves it to `target` as `existing` says, then
/// fsyncs the directory. `temp` must be in `target`'s directory (a rename across filesystems
/// is not atomic); it is removed if the move fails.
pub fn commit(temp: &Path, target: &Path, existing: Existing) -> io::Result<()> {
    let moved = File::open(temp)
        .and_then(|file| file.sync_all())
        .and_then(|()| match existing {
            Existing::Replace => std::fs::rename(temp, target),
            Existing::Refuse => move_no_replace(temp, target),
        });
    if let Err(error) = moved {
        let _ = std::fs::remove_file(temp);
        return Err(error);
    }
    sync_dir(parent_dir(target))
}

/// Writes `bytes` as the whole content of `target`, atomically and durably (module docs).
pub fn write_atomically(target: &Path, bytes: &[u8], existing: Existing) -> io::Result<()> {
    let (temp, mut file) = create_temp_beside(target)?;
    let written = file.write_all(bytes).and_then(|()| file.sync_all());
    drop(file);
    if let Err(error) = written {
        let _ = std::fs::remove_file(&temp);
        return Err(error);
    }
    commit(&temp, target, existing)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn writes_replace_or_refuse_and_leave_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out.json");
        write_atomically(&target, b"one", Existing::Replace).unwrap();
        write_atomically(&target, b"two", Existing::Replace).unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"two");
        let refused = write_atomically(&target, b"three", Existing::Refuse).unwrap_err();
        assert_eq!(refused.kind(), io::ErrorKind::AlreadyExists);
        assert_eq!(std::fs::read(&target).unwrap(), b"two");
        let fresh = dir.path().join("backup.sqlite");
        write_atomically(&fresh, b"copy", Existing::Refuse).unwrap();
        assert_eq!(std::fs::read(&fresh).unwrap(), b"copy");
        assert_eq!(entries(dir.path()), ["backup.sqlite", "out.json"]);
    }

    #[test]
    fn temporary_names_are_unique_and_skip_leftovers() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("settings.json");
        let (a, _) = create_temp_beside(&target).unwrap();
        let (b, _) = create_temp_beside(&target).unwrap();
        assert_ne!(a, b);
        assert_eq!(a.parent(), Some(dir.path()));
        // Concurrent writers of one file each get their own temporary file: every write
        // lands whole, none fails.
        let threads: Vec<_> = (0..8u8)
            .map(|i| {
                let target = target.clone();
                std::thread::spawn(move || {
                    for _ in 0..20 {
                        write_atomically(&target, &[i; 4096], Existing::Replace).unwrap();
                    }
                })
            })
            .collect();
        threads.into_iter().for_each(|t| t.join().unwrap());
        let content = std::fs::read(&target).unwrap();
        assert_eq!(content.len(), 4096);
        assert!(content.iter().all(|&b| b == content[0]));
    }
}
