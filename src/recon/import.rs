//! Importing a mesh made elsewhere (MeshLab, 3D Slicer, another scanner) as a scan of a
//! consultation: the file is read once, checked as a mesh, and its exact bytes are stored as
//! media with a `scans` row whose method is `import` and whose parameters say where it came
//! from (file name, format, sizes, whether it is demo data). Nothing is stored if the file is
//! not a valid mesh.

use std::path::Path;

use serde_json::json;
use thiserror::Error;

use super::mesh::Mesh;
use super::mesh_io::{read_mesh_bytes, MeshFormat, MeshIoError};
use crate::store::captures::NewScan;
use crate::store::{RowId, Store, StoreError};

/// The method recorded for imported scans.
pub const IMPORT_METHOD: &str = "import";

#[derive(Debug, Error)]
pub enum ImportError {
    #[error(transparent)]
    Mesh(#[from] MeshIoError),
    #[error("cannot store the scan: {0}")]
    Store(#[from] StoreError),
}

/// A stored imported scan.
#[derive(Debug, Clone)]
pub struct Imported {
    pub scan: RowId,
    pub mesh: Mesh,
}

/// Imports the PLY or OBJ file at `path` as a scan of `consultation`, on behalf of `actor`.
/// `demo` marks synthetic or demonstration meshes, which the review shows with a DEMO mark.
pub fn import_scan(
    store: &mut Store,
    actor: &str,
    consultation: RowId,
    path: &Path,
    demo: bool,
) -> Result<Imported, ImportError> {
    let format = MeshFormat::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|cause| MeshIoError::Io {
        path: path.to_path_buf(),
        action: "read",
        cause,
    })?;
    let mesh = read_mesh_bytes(&bytes, format, path)?;
    let file_name = path
        .file_name()
        .map(|name| name.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut parameters = serde_json::Map::new();
    for (key, value) in [
        ("file_name", json!(file_name)),
        ("format", json!(format.extension())),
        ("vertices", json!(mesh.positions.len())),
        ("triangles", json!(mesh.triangles.len())),
        ("vertex_colors", json!(mesh.colors.is_some())),
        ("units", json!("mm")),
        ("demo", json!(demo)),
    ] {
        parameters.insert(key.to_owned(), value);
    }
    let scan = store.write(actor, |writer| {
        let media = writer.put_media(&bytes, format.mime(), None)?;
        writer.add_scan(&NewScan {
            consultation_id: consultation,
            media,
            method: IMPORT_METHOD.into(),
            parameters,
            source_captures: Vec::new(),
        })
    })?;
    Ok(Imported { scan, mesh })
}

/// Whether a stored scan's parameters mark it as demo data.
pub fn is_demo(parameters: &serde_json::Map<String, serde_json::Value>) -> bool {
    parameters
        .get("demo")
        .and_then(serde_json::Value::as_bool)
        .unwrap_or(false)
}
