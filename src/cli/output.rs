//! Standard output of the headless commands: written through one locked handle by the caller,
//! and a reader that stops early (`airway-booth worklist ground-truth | head`) is a normal end,
//! not an error: Rust ignores SIGPIPE, so the closed pipe arrives as an `EPIPE` write error.

/// `Ok` when `result` failed only because standard output was closed by its reader.
pub fn ignore_broken_pipe(result: anyhow::Result<()>) -> anyhow::Result<()> {
    match result {
        Err(error) if is_broken_pipe(&error) => Ok(()),
        other => other,
    }
}

fn is_broken_pipe(error: &anyhow::Error) -> bool {
    error.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// Reads a file the user named, refusing one larger than `limit` bytes before reading it.
pub fn read_limited(path: &std::path::Path, limit: u64) -> anyhow::Result<Vec<u8>> {
    use anyhow::Context;
    let size = std::fs::metadata(path)
        .with_context(|| format!("cannot read {}", path.display()))?
        .len();
    if size > limit {
        anyhow::bail!(
            "{} is {size} bytes, more than the {limit} bytes this command accepts",
            path.display()
        );
    }
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_broken_pipe_is_ignored() {
        let pipe = anyhow::Error::from(std::io::Error::from(std::io::ErrorKind::BrokenPipe))
            .context("cannot write the worklist");
        assert!(ignore_broken_pipe(Err(pipe)).is_ok());
        let full = anyhow::Error::from(std::io::Error::from(std::io::ErrorKind::StorageFull));
        assert!(ignore_broken_pipe(Err(full)).is_err());
    }
}
