//! The manifold harmonics basis cached per template (issue 16): computing 500 harmonics of a
//! face template takes seconds and every scan registered to it uses the same basis. The file
//! is named by a SHA-256 over the template's geometry, the harmonic count and the band
//! settings, so a changed template or setting can never pick up a stale basis; its size is
//! checked against the header before anything is allocated.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::error::RegisterError;
use super::harmonics::{manifold_harmonics, BandSettings, ManifoldHarmonics};
use super::laplacian::LaplaceOperators;
use crate::recon::mesh::Mesh;

const MAGIC: &[u8; 8] = b"ABMHB01\n";

/// The cache file of `mesh`'s first `count` harmonics in `dir`.
pub fn cache_path(dir: &Path, mesh: &Mesh, count: usize, settings: BandSettings) -> PathBuf {
    let mut h = Sha256::new();
    for p in &mesh.positions {
        for c in p {
            h.update(c.to_le_bytes());
        }
    }
    for t in &mesh.triangles {
        for v in t {
            h.update(v.to_le_bytes());
        }
    }
    h.update((count as u64).to_le_bytes());
    h.update((settings.band as u64).to_le_bytes());
    h.update((settings.margin as u64).to_le_bytes());
    h.update(settings.advance.to_le_bytes());
    h.update(settings.residual.to_le_bytes());
    let digest = h.finalize();
    let name: String = digest.iter().take(16).map(|b| format!("{b:02x}")).collect();
    dir.join(format!("{name}.mhb"))
}

fn encode(mh: &ManifoldHarmonics) -> Vec<u8> {
    let mut out = Vec::with_capacity(40 + 8 * (mh.len() + mh.vertex_count() * (mh.len() + 1)));
    out.extend_from_slice(MAGIC);
    for v in [mh.vertex_count(), mh.len(), mh.bands, mh.retries] {
        out.extend_from_slice(&(v as u64).to_le_bytes());
    }
    for v in mh.eigenvalues.iter().chain(&mh.mass).chain(&mh.basis) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn decode(
    bytes: &[u8],
    vertices: usize,
    count: usize,
    path: &Path,
) -> Result<ManifoldHarmonics, RegisterError> {
    let bad = |reason: String| RegisterError::Input {
        what: path.display().to_string(),
        reason,
    };
    if bytes.len() < 40 || &bytes[..8] != MAGIC {
        return Err(bad("not a harmonics cache file".into()));
    }
    let word = |k: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[8 + 8 * k..16 + 8 * k]);
        u64::from_le_bytes(b) as usize
    };
    let (n, m, bands, retries) = (word(0), word(1), word(2), word(3));
    if n != vertices || m != count {
        return Err(bad(format!(
            "holds {m} harmonics of {n} vertices, expected {count} of {vertices}"
        )));
    }
    let expected = 40 + 8 * (m + n + n * m);
    if bytes.len() != expected {
        return Err(bad(format!(
            "{} bytes, the header implies {expected}",
            bytes.len()
        )));
    }
    let floats: Vec<f64> = bytes[40..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
        .collect();
    if floats.iter().any(|v| !v.is_finite()) {
        return Err(bad("non-finite value".into()));
    }
    Ok(ManifoldHarmonics {
        eigenvalues: floats[..m].to_vec(),
        mass: floats[m..m + n].to_vec(),
        basis: floats[m + n..].to_vec(),
        bands,
        retries,
    })
}

/// The basis from the cache in `dir` when present and valid, else computed and stored there.
/// Returns whether it came from the cache.
pub fn cached_harmonics(
    dir: &Path,
    mesh: &Mesh,
    count: usize,
    settings: BandSettings,
) -> Result<(ManifoldHarmonics, bool), RegisterError> {
    let path = cache_path(dir, mesh, count, settings);
    if let Ok(bytes) = std::fs::read(&path) {
        if let Ok(mh) = decode(&bytes, mesh.positions.len(), count, &path) {
            return Ok((mh, true));
        }
    }
    let ops = LaplaceOperators::new(mesh)?;
    let mh = manifold_harmonics(&ops, count, settings)?;
    let io = |e: std::io::Error| RegisterError::Input {
        what: path.display().to_string(),
        reason: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(io)?;
    crate::store::atomic::write_atomically(
        &path,
        &encode(&mh),
        crate::store::atomic::Existing::Replace,
    )
    .map_err(io)?;
    Ok((mh, false))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::register::harmonics::tests::icosphere;

    #[test]
    fn second_call_reads_the_same_basis_and_a_corrupt_file_is_recomputed() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = icosphere(10.0, 2);
        let settings = BandSettings {
            band: 10,
            margin: 6,
            ..Default::default()
        };
        let (a, cached) = cached_harmonics(dir.path(), &mesh, 12, settings).unwrap();
        assert!(!cached);
        let (b, cached) = cached_harmonics(dir.path(), &mesh, 12, settings).unwrap();
        assert!(cached);
        assert_eq!(a, b);
        let path = cache_path(dir.path(), &mesh, 12, settings);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.truncate(bytes.len() - 3);
        assert!(matches!(
            decode(&bytes, 162, 12, &path),
            Err(RegisterError::Input { .. })
        ));
        std::fs::write(&path, &bytes).unwrap();
        let (c, cached) = cached_harmonics(dir.path(), &mesh, 12, settings).unwrap();
        assert!(!cached);
        assert_eq!(a.eigenvalues, c.eigenvalues);
        // Another count is another file.
        assert_ne!(path, cache_path(dir.path(), &mesh, 13, settings));
    }
}
