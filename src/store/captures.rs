//! Media rows, captures and fused scans.
//!
//! A capture is one stored frame of one stream (frontal colour, profile colour, depth…) at one
//! step of the booth protocol (thesis section 4.2.1: neutral face, mouth open, tongue out,
//! head rotation and extension). The frame's bytes are media; the capture row adds where in
//! the protocol it was taken, its time on the session clock and the quality/gate metrics the
//! protocol evaluated when it accepted the frame.

use std::io::Cursor;
use std::path::Path;

use rusqlite::{params, Connection};
use serde::{Deserialize, Serialize};

use crate::domain::provenance::{CaptureSource, SourceKind, SourceSummary};

use super::consultations::get_consultation;
use super::ids::RowId;
use super::media::MediaHash;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError, Writer};

/// Longest protocol step, stream role, scheme, kind or method identifier accepted.
const MAX_IDENTIFIER_LEN: usize = 64;

/// Metadata of a stored media file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MediaInfo {
    pub sha256: MediaHash,
    pub mime: String,
    pub size_bytes: u64,
    /// Pixel size, for images and depth maps.
    pub dimensions: Option<(u32, u32)>,
    pub created_at: String,
}

/// A capture to store; the media must have been stored first ([`Writer::put_media`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewCapture {
    pub consultation_id: RowId,
    /// Protocol step identifier, e.g. `neutral_frontal` (lowercase, digits, underscores).
    pub protocol_step: String,
    /// Stream identifier, e.g. `frontal`, `profile`, `depth`.
    pub stream_role: String,
    pub media: MediaHash,
    /// Frame timestamp on the capture session clock, in microseconds.
    pub frame_time_us: u64,
    /// Quality and gate metrics evaluated when the frame was accepted.
    pub quality: serde_json::Map<String, serde_json::Value>,
    /// The protocol step outcome this frame was stored for ([`Writer::record_step_outcome`]);
    /// `None` outside a protocol session.
    pub step_outcome_id: Option<RowId>,
    /// Where the frame came from (migration 0005); [`CaptureSource::Unknown`] only on rows
    /// written before sources were recorded, and refused for new captures.
    pub source: CaptureSource,
}

/// A stored capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureRecord {
    pub id: RowId,
    pub capture: NewCapture,
    pub captured_at: String,
    pub captured_by: String,
}

/// A fused 3D scan to store (thesis section 5.3): the mesh as media plus its provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewScan {
    pub consultation_id: RowId,
    pub media: MediaHash,
    /// Reconstruction method identifier, e.g. `kinect_fusion`.
    pub method: String,
    pub parameters: serde_json::Map<String, serde_json::Value>,
    /// Depth captures (of the same consultation) the scan was fused from.
    pub source_captures: Vec<RowId>,
}

/// A stored scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanRecord {
    pub id: RowId,
    pub scan: NewScan,
    pub created_at: String,
    pub created_by: String,
}

/// Rejects identifiers that the schema's CHECK constraints would refuse, naming the field.
pub(crate) fn check_identifier(field: &str, value: &str) -> Result<(), StoreError> {
    let valid = !value.is_empty()
        && value.len() <= MAX_IDENTIFIER_LEN
        && value
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
    if valid {
        Ok(())
    } else {
        Err(StoreError::Invalid {
            field: field.to_owned(),
            reason: format!(
                "{:?} must be 1–{MAX_IDENTIFIER_LEN} characters of a–z, 0–9 and _",
                value.chars().take(80).collect::<String>()
            ),
        })
    }
}

fn check_mime(mime: &str) -> Result<(), StoreError> {
    let valid = mime.len() <= 127
        && mime
            .split_once('/')
            .is_some_and(|(kind, sub)| !kind.is_empty() && !sub.is_empty())
        && mime.bytes().all(|b| b.is_ascii_graphic());
    if valid {
        Ok(())
    } else {
        Err(StoreError::Invalid {
            field: "media.mime".into(),
            reason: format!("{mime:?} is not a MIME type"),
        })
    }
}

/// For PNG and JPEG the pixel size is read from the file header, so it cannot disagree with
/// the file; other types (depth maps, meshes) state theirs.
fn image_dimensions(
    bytes: &[u8],
    mime: &str,
    stated: Option<(u32, u32)>,
) -> Result<Option<(u32, u32)>, StoreError> {
    let format = match mime {
        "image/png" => image::ImageFormat::Png,
        "image/jpeg" => image::ImageFormat::Jpeg,
        _ => {
            if let Some((width, height)) = stated {
                if width == 0 || height == 0 {
                    return Err(StoreError::Invalid {
                        field: "media.dimensions".into(),
                        reason: format!("{width}×{height} has a zero side"),
                    });
                }
            }
            return Ok(stated);
        }
    };
    let mut reader = image::ImageReader::new(Cursor::new(bytes));
    reader.set_format(format);
    let actual = reader
        .into_dimensions()
        .map_err(|error| StoreError::Invalid {
            field: "media".into(),
            reason: format!("not a readable {mime} file: {error}"),
        })?;
    if let Some(stated) = stated {
        if stated != actual {
            return Err(StoreError::Invalid {
                field: "media.dimensions".into(),
                reason: format!(
                    "stated {}×{} but the {mime} header says {}×{}",
                    stated.0, stated.1, actual.0, actual.1
                ),
            });
        }
    }
    Ok(Some(actual))
}

/// A media file already written durably to the media folder whose row is not committed yet
/// ([`Store::stage_media`], then [`Writer::put_staged_media`]). The slow part of storing a
/// frame — writing and fsyncing its file and the directory entry — then happens before the
/// write transaction begins, so a clip of a thousand frames holds the database's write lock
/// for milliseconds, not seconds, and the window's own saves never wait on it (issue 12). A
/// crash in between leaves an orphan file, exactly as a crash inside the transaction would,
/// which `db check` reports and removes.
#[derive(Debug, Clone, PartialEq)]
pub struct StagedMedia {
    hash: MediaHash,
    mime: String,
    size: u64,
    /// The file's length on disk: `size` in a plain store, more in a sealed one (the AEAD
    /// stream's header and tags).
    file_size: u64,
    dimensions: Option<(u32, u32)>,
}

impl StagedMedia {
    pub fn hash(&self) -> MediaHash {
        self.hash
    }
}

impl Store {
    /// Checks `bytes` as [`Writer::put_media`] does and writes them durably to the media
    /// folder, without touching the database.
    pub fn stage_media(
        &self,
        bytes: &[u8],
        mime: &str,
        dimensions: Option<(u32, u32)>,
    ) -> Result<StagedMedia, StoreError> {
        self.authorize(Action::Capture)?;
        check_mime(mime)?;
        let dimensions = image_dimensions(bytes, mime, dimensions)?;
        let hash = self.media.put(bytes)?;
        let path = self.media.path_of(&hash);
        let file_size = std::fs::metadata(&path)
            .map_err(|source| StoreError::io(&path, "find staged media file", source))?
            .len();
        Ok(StagedMedia {
            hash,
            mime: mime.to_owned(),
            size: bytes.len() as u64,
            file_size,
            dimensions,
        })
    }
}

impl Writer<'_> {
    /// Writes `bytes` to the media directory (durably, before this transaction commits) and
    /// records its metadata. Storing the same bytes twice yields the same hash and one row.
    pub fn put_media(
        &mut self,
        bytes: &[u8],
        mime: &str,
        dimensions: Option<(u32, u32)>,
    ) -> Result<MediaHash, StoreError> {
        self.authorize(Action::Capture)?;
        check_mime(mime)?;
        let dimensions = image_dimensions(bytes, mime, dimensions)?;
        let hash = self.media.put(bytes)?;
        self.insert_media_row(hash, mime, bytes.len() as u64, dimensions)?;
        Ok(hash)
    }

    /// Records the row of a file staged by [`Store::stage_media`]. The file must still be
    /// there with its size (a `db check --remove-orphans` in between would have removed it):
    /// a row never names a missing file.
    pub fn put_staged_media(&mut self, staged: &StagedMedia) -> Result<MediaHash, StoreError> {
        self.authorize(Action::Capture)?;
        let path = self.media.path_of(&staged.hash);
        let on_disk = std::fs::metadata(&path)
            .map_err(|source| StoreError::io(&path, "find staged media file", source))?;
        if on_disk.len() != staged.file_size {
            return Err(StoreError::Invalid {
                field: "media".into(),
                reason: format!(
                    "staged file {} is {} bytes, {} were written",
                    path.display(),
                    on_disk.len(),
                    staged.file_size
                ),
            });
        }
        self.insert_media_row(staged.hash, &staged.mime, staged.size, staged.dimensions)?;
        Ok(staged.hash)
    }

    /// Like [`Writer::put_media`] for a file on disk, copied in constant memory (large depth
    /// recordings and meshes). Image dimensions must be stated for non-PNG/JPEG types.
    pub fn put_media_file(
        &mut self,
        path: &Path,
        mime: &str,
        dimensions: Option<(u32, u32)>,
    ) -> Result<MediaHash, StoreError> {
        self.authorize(Action::Capture)?;
        check_mime(mime)?;
        let (hash, size) = self.media.put_file(path)?;
        let dimensions = if matches!(mime, "image/png" | "image/jpeg") {
            // The source holds the same bytes as the (possibly sealed) stored file.
            let file = std::fs::File::open(path)
                .map_err(|source| StoreError::io(path, "open media file", source))?;
            let mut reader = image::ImageReader::new(std::io::BufReader::new(file));
            reader.set_format(if mime == "image/png" {
                image::ImageFormat::Png
            } else {
                image::ImageFormat::Jpeg
            });
            let actual = reader
                .into_dimensions()
                .map_err(|error| StoreError::Invalid {
                    field: "media".into(),
                    reason: format!("{} is not a readable {mime} file: {error}", path.display()),
                })?;
            Some(actual)
        } else {
            dimensions
        };
        self.insert_media_row(hash, mime, size, dimensions)?;
        Ok(hash)
    }

    pub(super) fn insert_media_row(
        &self,
        hash: MediaHash,
        mime: &str,
        size: u64,
        dimensions: Option<(u32, u32)>,
    ) -> Result<(), StoreError> {
        let size = i64::try_from(size).map_err(|_| StoreError::Invalid {
            field: "media.size".into(),
            reason: format!("{size} bytes"),
        })?;
        let inserted = self
            .tx
            .execute(
                "INSERT INTO media (sha256, mime, size_bytes, width, height, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6)
                 ON CONFLICT (sha256) DO NOTHING",
                params![hash, mime, size, dimensions.map(|d| d.0), dimensions.map(|d| d.1), self.now],
            )
            .map_err(self.sqlite_error("insert media"))?;
        if inserted == 1 {
            let info = MediaInfo {
                sha256: hash,
                mime: mime.to_owned(),
                size_bytes: size as u64,
                dimensions,
                created_at: self.now.clone(),
            };
            self.audit_insert("media", &hash.to_string(), &info)?;
        }
        Ok(())
    }

    /// Stores a capture of already stored media.
    pub fn add_capture(&mut self, capture: &NewCapture) -> Result<RowId, StoreError> {
        self.authorize(Action::Capture)?;
        check_identifier("capture.protocol_step", &capture.protocol_step)?;
        check_identifier("capture.stream_role", &capture.stream_role)?;
        let frame_time = i64::try_from(capture.frame_time_us).map_err(|_| StoreError::Invalid {
            field: "capture.frame_time_us".into(),
            reason: format!(
                "{} is beyond the 64-bit signed range",
                capture.frame_time_us
            ),
        })?;
        if capture.source == CaptureSource::Unknown {
            return Err(StoreError::Invalid {
                field: "capture.source".into(),
                reason: "a new capture must say which device, recording or demo it came from"
                    .into(),
            });
        }
        self.require_consultation(capture.consultation_id)?;
        self.require_media(&capture.media, "capture.media")?;
        if let Some(outcome_id) = capture.step_outcome_id {
            self.require_capturing_outcome(outcome_id, capture)?;
        }
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO captures (id, consultation_id, protocol_step, stream_role, media_sha256, frame_time_us,
                    captured_at, captured_by, quality, step_outcome_id, source_kind, source)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
                params![
                    id,
                    capture.consultation_id,
                    capture.protocol_step,
                    capture.stream_role,
                    capture.media,
                    frame_time,
                    self.now,
                    self.actor,
                    sql::to_json("capture.quality", &capture.quality)?,
                    capture.step_outcome_id,
                    capture.source.kind().as_str(),
                    sql::to_json("capture.source", &capture.source)?
                ],
            )
            .map_err(self.sqlite_error("insert capture"))?;
        self.audit_insert("captures", &id.to_string(), capture)?;
        Ok(id)
    }

    /// Stores a fused scan whose mesh is already stored media.
    pub fn add_scan(&mut self, scan: &NewScan) -> Result<RowId, StoreError> {
        self.authorize(Action::Capture)?;
        check_identifier("scan.method", &scan.method)?;
        self.require_consultation(scan.consultation_id)?;
        self.require_media(&scan.media, "scan.media")?;
        for source in &scan.source_captures {
            let capture = get_capture(&self.tx, *source)
                .map_err(self.sqlite_error("read capture"))?
                .ok_or_else(|| StoreError::NotFound {
                    entity: "capture",
                    id: source.to_string(),
                })?;
            if capture.capture.consultation_id != scan.consultation_id {
                return Err(StoreError::Invalid {
                    field: "scan.source_captures".into(),
                    reason: format!("capture {source} belongs to another consultation"),
                });
            }
        }
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO scans (id, consultation_id, media_sha256, method, parameters, source_captures, created_at, created_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    id,
                    scan.consultation_id,
                    scan.media,
                    scan.method,
                    sql::to_json("scan.parameters", &scan.parameters)?,
                    sql::to_json("scan.source_captures", &scan.source_captures)?,
                    self.now,
                    self.actor
                ],
            )
            .map_err(self.sqlite_error("insert scan"))?;
        self.audit_insert("scans", &id.to_string(), scan)?;
        Ok(id)
    }

    pub(crate) fn require_consultation(&self, id: RowId) -> Result<(), StoreError> {
        match get_consultation(&self.tx, id).map_err(self.sqlite_error("read consultation"))? {
            Some(_) => Ok(()),
            None => Err(StoreError::NotFound {
                entity: "consultation",
                id: id.to_string(),
            }),
        }
    }

    fn require_media(&self, hash: &MediaHash, field: &str) -> Result<(), StoreError> {
        match get_media(&self.tx, hash).map_err(self.sqlite_error("read media"))? {
            Some(_) => Ok(()),
            None => Err(StoreError::Invalid {
                field: field.to_owned(),
                reason: format!("media {hash} is not stored; store it with put_media first"),
            }),
        }
    }
}

impl Store {
    pub fn media_info(&self, hash: &MediaHash) -> Result<Option<MediaInfo>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        get_media(&self.conn, hash)
            .map_err(|source| StoreError::sqlite(&self.path, "read media", source))
    }

    /// Reads and verifies a media file's bytes.
    pub fn read_media(&self, hash: &MediaHash) -> Result<Vec<u8>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        self.media.read(hash)
    }

    pub fn capture(&self, id: RowId) -> Result<Option<CaptureRecord>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        get_capture(&self.conn, id)
            .map_err(|source| StoreError::sqlite(&self.path, "read capture", source))
    }

    /// All captures of a consultation, retaken ones included, ordered by frame time
    /// ([`Store::current_captures`] keeps only those of the step outcomes in force).
    pub fn captures_of(&self, consultation_id: RowId) -> Result<Vec<CaptureRecord>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        let read = |source| StoreError::sqlite(&self.path, "list captures", source);
        let mut statement = self
            .conn
            .prepare(&format!(
                "{SELECT_CAPTURE} WHERE consultation_id = ?1 ORDER BY frame_time_us, rowid"
            ))
            .map_err(read)?;
        let rows = statement
            .query_map(params![consultation_id], read_capture)
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }

    /// The kinds of source of the captures in force of each consultation (those of its step
    /// outcomes not superseded by a retake), in one query: the patient list, the export and
    /// training read it for every consultation. Consultations without captures are absent.
    pub fn consultation_sources(
        &self,
    ) -> Result<std::collections::HashMap<RowId, SourceSummary>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        self.sources_where("c.consultation_id", "1 = 1", [])
    }

    /// The kinds of source of the captures in force of each patient's consultations, by
    /// patient (the patient list's mark). Patients without captures are absent.
    pub fn patient_sources(
        &self,
    ) -> Result<std::collections::HashMap<RowId, SourceSummary>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        self.sources_where("k.patient_id", "1 = 1", [])
    }

    /// [`Store::consultation_sources`] of one consultation (empty without captures).
    pub fn consultation_source(&self, consultation_id: RowId) -> Result<SourceSummary, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        Ok(self
            .sources_where(
                "c.consultation_id",
                "c.consultation_id = ?1",
                [consultation_id],
            )?
            .remove(&consultation_id)
            .unwrap_or_default())
    }

    fn sources_where<P: rusqlite::Params>(
        &self,
        group: &str,
        condition: &str,
        parameters: P,
    ) -> Result<std::collections::HashMap<RowId, SourceSummary>, StoreError> {
        let read = |source| StoreError::sqlite(&self.path, "read capture sources", source);
        let mut statement = self
            .conn
            .prepare(&format!(
                "SELECT {group}, c.source_kind, count(*) FROM captures c
                 JOIN protocol_step_outcomes o ON o.id = c.step_outcome_id
                 JOIN consultations k ON k.id = c.consultation_id
                 WHERE {condition}
                   AND NOT EXISTS (SELECT 1 FROM protocol_step_outcomes n WHERE n.supersedes = o.id)
                 GROUP BY {group}, c.source_kind"
            ))
            .map_err(read)?;
        let rows = statement
            .query_map(parameters, |row| {
                Ok((
                    row.get::<_, RowId>(0)?,
                    row.get::<_, Option<String>>(1)?,
                    row.get::<_, i64>(2)?,
                ))
            })
            .map_err(read)?;
        let mut sources: std::collections::HashMap<RowId, SourceSummary> = Default::default();
        for row in rows {
            let (consultation, kind, count) = row.map_err(read)?;
            let kind = match kind.as_deref() {
                None => SourceKind::Unknown,
                Some(text) => SourceKind::parse(text).ok_or_else(|| StoreError::Invalid {
                    field: format!("captures.source_kind ({consultation})"),
                    reason: format!(
                        "unknown source kind {text:?} (written by a newer airway-booth?)"
                    ),
                })?,
            };
            sources
                .entry(consultation)
                .or_default()
                .add(kind, u64::try_from(count).unwrap_or(0));
        }
        Ok(sources)
    }

    pub fn scans_of(&self, consultation_id: RowId) -> Result<Vec<ScanRecord>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        let read = |source| StoreError::sqlite(&self.path, "list scans", source);
        let mut statement = self
            .conn
            .prepare(
                "SELECT id, consultation_id, media_sha256, method, parameters, source_captures, created_at, created_by
                 FROM scans WHERE consultation_id = ?1 ORDER BY rowid",
            )
            .map_err(read)?;
        let rows = statement
            .query_map(params![consultation_id], |row| {
                Ok(ScanRecord {
                    id: row.get(0)?,
                    scan: NewScan {
                        consultation_id: row.get(1)?,
                        media: row.get(2)?,
                        method: row.get(3)?,
                        parameters: sql::json_column(row, 4, "scans.parameters")?,
                        source_captures: sql::json_column(row, 5, "scans.source_captures")?,
                    },
                    created_at: row.get(6)?,
                    created_by: row.get(7)?,
                })
            })
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }
}

pub(crate) fn get_media(
    conn: &Connection,
    hash: &MediaHash,
) -> rusqlite::Result<Option<MediaInfo>> {
    sql::optional(conn.query_row(
        "SELECT sha256, mime, size_bytes, width, height, created_at FROM media WHERE sha256 = ?1",
        params![hash],
        |row| {
            let width: Option<u32> = row.get(3)?;
            let height: Option<u32> = row.get(4)?;
            Ok(MediaInfo {
                sha256: row.get(0)?,
                mime: row.get(1)?,
                size_bytes: row.get(2)?,
                dimensions: width.zip(height),
                created_at: row.get(5)?,
            })
        },
    ))
}

const SELECT_CAPTURE: &str =
    "SELECT id, consultation_id, protocol_step, stream_role, media_sha256, frame_time_us,
        captured_at, captured_by, quality, step_outcome_id, source FROM captures";

pub(crate) fn get_capture(conn: &Connection, id: RowId) -> rusqlite::Result<Option<CaptureRecord>> {
    sql::optional(conn.query_row(
        &format!("{SELECT_CAPTURE} WHERE id = ?1"),
        params![id],
        read_capture,
    ))
}

fn read_capture(row: &rusqlite::Row<'_>) -> rusqlite::Result<CaptureRecord> {
    Ok(CaptureRecord {
        id: row.get(0)?,
        capture: NewCapture {
            consultation_id: row.get(1)?,
            protocol_step: row.get(2)?,
            stream_role: row.get(3)?,
            media: row.get(4)?,
            frame_time_us: row.get(5)?,
            quality: sql::json_column(row, 8, "captures.quality")?,
            step_outcome_id: row.get(9)?,
            source: sql::opt_json_column(row, 10, "captures.source")?
                .unwrap_or(CaptureSource::Unknown),
        },
        captured_at: row.get(6)?,
        captured_by: row.get(7)?,
    })
}
