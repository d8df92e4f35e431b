//! Mesh files: PLY (ASCII, binary little and big endian, with or without vertex colours) read
//! and written with `ply-rs-bw`, Wavefront OBJ read and written here, binary STL written here. Scans fused by the booth (thesis 5.3) and meshes made elsewhere (MeshLab,
//! 3D Slicer, a structured-light scanner) enter and leave the application through this module.
//!
//! Files come from outside the program, so every reader returns a [`MeshIoError`] naming the
//! file (and the line, element or face) instead of panicking, and never allocates from a count
//! in a header that the file's size cannot back: a PLY header declaring a billion faces in a
//! 300-byte file is refused before its payload is read. The mesh read is checked with
//! [`Mesh::validate`] (finite positions, indices in range, one colour per vertex).
//!
//! Positions are written as `f32` (the sensor's precision is millimetres; see `recon::mesh`).

use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Cursor, Write};
use std::path::{Path, PathBuf};

use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Header, Property, PropertyAccess, PropertyDef, PropertyType,
    ScalarType,
};
use ply_rs_bw::writer::Writer;
use thiserror::Error;

use super::mesh::{Mesh, MeshError};

/// A mesh file format, chosen from the file name's extension or the stored media type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    Ply,
    Obj,
    /// Binary STL; written only (it has no shared vertices and no colours to read back).
    Stl,
}

impl MeshFormat {
    /// The format named by `path`'s extension (case-insensitive).
    pub fn from_path(path: &Path) -> Result<MeshFormat, MeshIoError> {
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match extension.as_deref() {
            Some("ply") => Ok(MeshFormat::Ply),
            Some("obj") => Ok(MeshFormat::Obj),
            Some("stl") => Ok(MeshFormat::Stl),
            _ => Err(MeshIoError::UnknownFormat {
                path: path.to_path_buf(),
            }),
        }
    }

    /// The media type the store records for a mesh of this format.
    pub fn mime(self) -> &'static str {
        match self {
            MeshFormat::Ply => "model/x-ply",
            MeshFormat::Obj => "model/obj",
            MeshFormat::Stl => "model/stl",
        }
    }

    /// The format of a stored mesh from its media type.
    pub fn from_mime(mime: &str) -> Option<MeshFormat> {
        [MeshFormat::Ply, MeshFormat::Obj, MeshFormat::Stl]
            .into_iter()
            .find(|format| format.mime() == mime)
    }

    pub fn extension(self) -> &'static str {
        match self {
            MeshFormat::Ply => "ply",
            MeshFormat::Obj => "obj",
            MeshFormat::Stl => "stl",
        }
    }
}

/// How a PLY payload is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyEncoding {
    Ascii,
    #[default]
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// What to write besides positions and triangles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    /// Write the vertex colours when the mesh has them (PLY `red green blue`, OBJ `v x y z r g
    /// b`); STL has no colours and ignores this.
    pub colors: bool,
    pub ply_encoding: PlyEncoding,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            colors: true,
            ply_encoding: PlyEncoding::BinaryLittleEndian,
        }
    }
}

/// Why a mesh file cannot be read or written. Every variant names the file.
#[derive(Debug, Error)]
pub enum MeshIoError {
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        cause: io::Error,
    },
    #[error("{}: unknown mesh format (expected a .ply, .obj or .stl file name)", path.display())]
    UnknownFormat { path: PathBuf },
    #[error("{}: cannot read a mesh from {format:?} (only PLY and OBJ are read)", path.display())]
    Unreadable { path: PathBuf, format: MeshFormat },
    #[error("{} is not a readable PLY file: {reason}", path.display())]
    Ply { path: PathBuf, reason: String },
    #[error("{} is not a readable OBJ file: line {line}: {reason}", path.display())]
    Obj {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("{}: {cause}", path.display())]
    Invalid { path: PathBuf, cause: MeshError },
}

/// Reads a PLY or OBJ file, choosing the format from its extension.
pub fn read_mesh(path: &Path) -> Result<Mesh, MeshIoError> {
    let format = MeshFormat::from_path(path)?;
    let file = File::open(path).map_err(|cause| MeshIoError::Io {
        path: path.to_path_buf(),
        action: "open",
        cause,
    })?;
    let length = file
        .metadata()
        .map_err(|cause| MeshIoError::Io {
            path: path.to_path_buf(),
            action: "read the size of",
            cause,
        })?
        .len();
    read_mesh_from(BufReader::new(file), length, format, path)
}

/// Reads a mesh held in memory (stored media); `name` is the file name errors give.
pub fn read_mesh_bytes(bytes: &[u8], format: MeshFormat, name: &Path) -> Result<Mesh, MeshIoError> {
    read_mesh_from(Cursor::new(bytes), bytes.len() as u64, format, name)
}

/// Reads a mesh of `length` bytes from `reader`; `name` is the file name errors give.
pub fn read_mesh_from<R: BufRead>(
    reader: R,
    length: u64,
    format: MeshFormat,
    name: &Path,
) -> Result<Mesh, MeshIoError> {
    let mesh = match format {
        MeshFormat::Ply => read_ply(reader, length, name)?,
        MeshFormat::Obj => read_obj(reader, name)?,
        MeshFormat::Stl => {
            return Err(MeshIoError::Unreadable {
                path: name.to_path_buf(),
                format,
            })
        }
    };
    mesh.validate().map_err(|cause| MeshIoError::Invalid {
        path: name.to_path_buf(),
        cause,
    })?;
    Ok(mesh)
}

/// Writes `mesh` to `path` in `format` (the file is replaced only once it is complete).
pub fn write_mesh(
    mesh: &Mesh,
    path: &Path,
    format: MeshFormat,
    options: WriteOptions,
) -> Result<(), MeshIoError> {
    let io_error = |action: &'static str| {
        move |cause| MeshIoError::Io {
            path: path.to_path_buf(),
            action,
            cause,
        }
    };
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    let file = File::create(&partial).map_err(io_error("create"))?;
    let mut out = BufWriter::new(file);
    let written = write_mesh_to(mesh, &mut out, format, options, path)
        .and_then(|()| {
            out.flush().map_err(io_error("write"))?;
            let file = out
                .into_inner()
                .map_err(|e| io_error("write")(e.into_error()))?;
            file.sync_all().map_err(io_error("write"))
        })
        .and_then(|()| std::fs::rename(&partial, path).map_err(io_error("rename onto")));
    if written.is_err() {
        // Best effort: the partial file is garbage whatever happens next.
        let _ = std::fs::remove_file(&partial);
    }
    written
}

/// Writes `mesh` to `out` in `format`; `name` is the file name errors give.
pub fn write_mesh_to<W: Write>(
    mesh: &Mesh,
    out: &mut W,
    format: MeshFormat,
    options: WriteOptions,
    name: &Path,
) -> Result<(), MeshIoError> {
    mesh.validate().map_err(|cause| MeshIoError::Invalid {
        path: name.to_path_buf(),
        cause,
    })?;
    let colors = if options.colors {
        mesh.colors.as_deref()
    } else {
        None
    };
    let result = match format {
        MeshFormat::Ply => write_ply(mesh, colors, options.ply_encoding, out),
        MeshFormat::Obj => write_obj(mesh, colors, out),
        MeshFormat::Stl => write_stl(mesh, out),
    };
    result.map_err(|cause| MeshIoError::Io {
        path: name.to_path_buf(),
        action: "write",
        cause,
    })
}

// ---------------------------------------------------------------------------------------------
// PLY

/// Names of the colour channels accepted, in the order red, green, blue.
const COLOR_NAMES: [[&str; 3]; 3] = [
    ["red", "green", "blue"],
    ["r", "g", "b"],
    ["diffuse_red", "diffuse_green", "diffuse_blue"],
];

/// One PLY vertex as the parser fills it.
#[derive(Debug, Clone, Copy, Default)]
struct PlyVertex {
    position: [f64; 3],
    color: [u8; 3],
}

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        PlyVertex::default()
    }

    fn set_property(&mut self, name: &str, property: Property) {
        match name {
            "x" => self.position[0] = scalar(&property),
            "y" => self.position[1] = scalar(&property),
            "z" => self.position[2] = scalar(&property),
            _ => {
                if let Some(channel) = COLOR_NAMES
                    .iter()
                    .find_map(|names| names.iter().position(|n| *n == name))
                {
                    self.color[channel] = color_channel(&property);
                }
            }
        }
    }

    fn get_float(&self, name: &str) -> Option<f32> {
        let axis = ["x", "y", "z"].iter().position(|n| *n == name)?;
        Some(self.position[axis] as f32)
    }

    fn get_uchar(&self, name: &str) -> Option<u8> {
        let channel = COLOR_NAMES[0].iter().position(|n| *n == name)?;
        Some(self.color[channel])
    }
}

/// One PLY face: its vertex indices, kept signed so a negative index can be reported.
#[derive(Debug, Clone, Default)]
struct PlyFace {
    indices: Vec<i64>,
    /// The same indices for writing.
    written: [i32; 3],
}

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        PlyFace::default()
    }

    fn set_property(&mut self, name: &str, property: Property) {
        if FACE_INDEX_NAMES.contains(&name) {
            self.indices = index_list(property);
        }
    }

    fn get_list_int(&self, name: &str) -> Option<&[i32]> {
        (name == FACE_INDEX_NAMES[0]).then_some(&self.written[..])
    }
}

/// Names of the face's index list accepted (`vertex_indices` is the one written).
const FACE_INDEX_NAMES: [&str; 2] = ["vertex_indices", "vertex_index"];

/// An element this reader does not use (edges, materials, normals elements…): parsed to stay
/// in step with the payload, then dropped.
#[derive(Debug, Clone, Copy, Default)]
struct Skipped;

impl PropertyAccess for Skipped {
    fn new() -> Self {
        Skipped
    }
}

fn scalar(property: &Property) -> f64 {
    match *property {
        Property::Char(v) => v.into(),
        Property::UChar(v) => v.into(),
        Property::Short(v) => v.into(),
        Property::UShort(v) => v.into(),
        Property::Int(v) => v.into(),
        Property::UInt(v) => v.into(),
        Property::Float(v) => v.into(),
        Property::Double(v) => v,
        // A list where a coordinate is expected is refused by `check_ply_header`.
        _ => f64::NAN,
    }
}

/// A colour channel: `uchar` as is, floating point in [0, 1] scaled to 0–255, other integer
/// types clamped.
fn color_channel(property: &Property) -> u8 {
    match *property {
        Property::UChar(v) => v,
        Property::Float(v) => (f64::from(v) * 255.0).round().clamp(0.0, 255.0) as u8,
        Property::Double(v) => (v * 255.0).round().clamp(0.0, 255.0) as u8,
        ref other => scalar(other).clamp(0.0, 255.0) as u8,
    }
}

fn index_list(property: Property) -> Vec<i64> {
    match property {
        Property::ListChar(v) => v.into_iter().map(i64::from).collect(),
        Property::ListUChar(v) => v.into_iter().map(i64::from).collect(),
        Property::ListShort(v) => v.into_iter().map(i64::from).collect(),
        Property::ListUShort(v) => v.into_iter().map(i64::from).collect(),
        Property::ListInt(v) => v.into_iter().map(i64::from).collect(),
        Property::ListUInt(v) => v.into_iter().map(i64::from).collect(),
        // Floating-point index lists are refused by `check_ply_header`.
        _ => Vec::new(),
    }
}

fn scalar_size(scalar: &ScalarType) -> u64 {
    match scalar {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

fn is_integer(scalar: &ScalarType) -> bool {
    !matches!(scalar, ScalarType::Float | ScalarType::Double)
}

/// The fewest bytes one element of `element` can take in the payload: a binary element is at
/// least its scalars and list lengths; an ASCII one at least one character and one separator
/// per property.
fn min_element_bytes(element: &ElementDef, encoding: Encoding) -> u64 {
    element
        .properties
        .values()
        .map(|property| match (&encoding, &property.data_type) {
            (Encoding::Ascii, _) => 2,
            (_, PropertyType::Scalar(scalar)) => scalar_size(scalar),
            (_, PropertyType::List(length, _)) => scalar_size(length),
        })
        .sum()
}

/// What the reader needs from the header, checked before any payload is read.
struct PlyLayout {
    colors: bool,
}

fn check_ply_header(header: &Header, length: u64) -> Result<PlyLayout, String> {
    let mut minimum: u64 = 0;
    for element in header.elements.values() {
        if element.count > 0 && element.properties.is_empty() {
            return Err(format!(
                "element '{}' declares {} entries but no property",
                element.name, element.count
            ));
        }
        let bytes = min_element_bytes(element, header.encoding);
        minimum = minimum.saturating_add((element.count as u64).saturating_mul(bytes));
        if minimum > length {
            return Err(format!(
                "the header declares {} '{}' elements (at least {bytes} bytes each), more than \
                 the file's {length} bytes can hold",
                element.count, element.name
            ));
        }
    }
    let vertex = header
        .elements
        .get("vertex")
        .ok_or("the header declares no 'vertex' element")?;
    if vertex.count > u32::MAX as usize {
        return Err(format!(
            "{} vertices cannot be indexed with 32 bits",
            vertex.count
        ));
    }
    let scalar_property = |name: &str| match vertex.properties.get(name) {
        Some(PropertyDef {
            data_type: PropertyType::Scalar(_),
            ..
        }) => Ok(true),
        Some(_) => Err(format!("vertex property '{name}' is a list, not a number")),
        None => Ok(false),
    };
    for axis in ["x", "y", "z"] {
        if !scalar_property(axis)? {
            return Err(format!("the vertex element has no '{axis}' property"));
        }
    }
    let mut colors = false;
    for names in COLOR_NAMES {
        let present = names
            .iter()
            .map(|name| scalar_property(name))
            .collect::<Result<Vec<bool>, String>>()?;
        colors |= present.iter().all(|&p| p);
    }
    if let Some(face) = header.elements.get("face") {
        let list = FACE_INDEX_NAMES
            .iter()
            .find_map(|name| face.properties.get(*name));
        match list {
            Some(PropertyDef {
                data_type: PropertyType::List(_, item),
                ..
            }) if is_integer(item) => {}
            Some(_) => return Err("the face's vertex index list is not a list of integers".into()),
            None if face.count > 0 => {
                return Err("the face element has no 'vertex_indices' list".into())
            }
            None => {}
        }
    }
    Ok(PlyLayout { colors })
}

fn read_ply<R: BufRead>(mut reader: R, length: u64, name: &Path) -> Result<Mesh, MeshIoError> {
    let fail = |reason: String| MeshIoError::Ply {
        path: name.to_path_buf(),
        reason,
    };
    let header = Parser::<Skipped>::new()
        .read_header(&mut reader)
        .map_err(|e| fail(format!("header: {e}")))?;
    let layout = check_ply_header(&header, length).map_err(fail)?;
    let mut vertices: Vec<PlyVertex> = Vec::new();
    let mut faces: Vec<PlyFace> = Vec::new();
    let payload_error = |element: &ElementDef| {
        let element = element.name.clone();
        move |e: io::Error| fail(format!("element '{element}': {e}"))
    };
    for element in header.elements.values() {
        match element.name.as_str() {
            "vertex" => {
                vertices = Parser::<PlyVertex>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(payload_error(element))?
            }
            "face" => {
                faces = Parser::<PlyFace>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(payload_error(element))?
            }
            _ => {
                Parser::<Skipped>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(payload_error(element))?;
            }
        }
    }
    let count = vertices.len();
    let mut triangles = Vec::with_capacity(faces.len());
    for (index, face) in faces.iter().enumerate() {
        if face.indices.len() < 3 {
            return Err(fail(format!(
                "face {index} has {} vertices; a face needs at least 3",
                face.indices.len()
            )));
        }
        let vertex = |i: i64| {
            u32::try_from(i)
                .ok()
                .filter(|&v| (v as usize) < count)
                .ok_or_else(|| {
                    fail(format!(
                        "face {index} refers to vertex {i}, but the file has {count} vertices"
                    ))
                })
        };
        // A polygon becomes a fan around its first corner.
        let first = vertex(face.indices[0])?;
        for pair in face.indices[1..].windows(2) {
            triangles.push([first, vertex(pair[0])?, vertex(pair[1])?]);
        }
    }
    Ok(Mesh {
        positions: vertices.iter().map(|v| v.position).collect(),
        colors: layout
            .colors
            .then(|| vertices.iter().map(|v| v.color).collect()),
        triangles,
    })
}

/// Makes every `write` of the PLY writer a `write_all`, so a short write cannot silently cut
/// a header line.
struct WriteAll<'a, W: Write>(&'a mut W);

impl<W: Write> Write for WriteAll<'_, W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.write_all(buf)?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.0.flush()
    }
}

fn write_ply<W: Write>(
    mesh: &Mesh,
    colors: Option<&[[u8; 3]]>,
    encoding: PlyEncoding,
    out: &mut W,
) -> io::Result<()> {
    let mut out = WriteAll(out);
    let mut header = Header::new();
    header.encoding = match encoding {
        PlyEncoding::Ascii => Encoding::Ascii,
        PlyEncoding::BinaryLittleEndian => Encoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian => Encoding::BinaryBigEndian,
    };
    header.comments.push(format!(
        "written by airway-booth {}; millimetres",
        env!("CARGO_PKG_VERSION")
    ));
    let mut vertex = ElementDef::new("vertex".into());
    vertex.count = mesh.positions.len();
    let mut properties = vec![
        ("x", ScalarType::Float),
        ("y", ScalarType::Float),
        ("z", ScalarType::Float),
    ];
    if colors.is_some() {
        properties.extend(COLOR_NAMES[0].map(|name| (name, ScalarType::UChar)));
    }
    for (name, scalar) in properties {
        vertex
            .properties
            .add(PropertyDef::new(name.into(), PropertyType::Scalar(scalar)));
    }
    let mut face = ElementDef::new("face".into());
    face.count = mesh.triangles.len();
    face.properties.add(PropertyDef::new(
        FACE_INDEX_NAMES[0].into(),
        PropertyType::List(ScalarType::UChar, ScalarType::Int),
    ));
    header.elements.add(vertex.clone());
    header.elements.add(face.clone());

    let vertex_writer = Writer::<PlyVertex>::new();
    vertex_writer.write_header(&mut out, &header)?;
    for (index, position) in mesh.positions.iter().enumerate() {
        let element = PlyVertex {
            position: *position,
            color: colors.map_or([0; 3], |c| c[index]),
        };
        match encoding {
            PlyEncoding::Ascii => vertex_writer.write_ascii_element(&mut out, &element, &vertex)?,
            PlyEncoding::BinaryLittleEndian => {
                vertex_writer.write_little_endian_element(&mut out, &element, &vertex)?
            }
            PlyEncoding::BinaryBigEndian => {
                vertex_writer.write_big_endian_element(&mut out, &element, &vertex)?
            }
        };
    }
    let face_writer = Writer::<PlyFace>::new();
    for triangle in &mesh.triangles {
        // `validate` bounded the indices by the vertex count, itself below 2³¹ for any file
        // this writes; the conversion cannot fail for a mesh that fits in memory as `f64`s.
        let written = triangle.map(|v| i32::try_from(v).unwrap_or(i32::MAX));
        let element = PlyFace {
            indices: Vec::new(),
            written,
        };
        match encoding {
            PlyEncoding::Ascii => face_writer.write_ascii_element(&mut out, &element, &face)?,
            PlyEncoding::BinaryLittleEndian => {
                face_writer.write_little_endian_element(&mut out, &element, &face)?
            }
            PlyEncoding::BinaryBigEndian => {
                face_writer.write_big_endian_element(&mut out, &element, &face)?
            }
        };
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// OBJ

/// Reads the geometry of a Wavefront OBJ file: `v x y z [w]` or `v x y z r g b` (colours in
/// [0, 1]) and `f` lines (polygons become fans around their first corner; only the position
/// index of a `v/vt/vn` corner is used). Normals, texture coordinates, groups and materials are
/// skipped. Vertices keep the file's order and numbering, so a mesh written and read back is
/// the same mesh (a reader that renumbers vertices by first use, as `tobj` does, would lose the
/// correspondence landmarks and per-vertex distances rely on).
fn read_obj<R: BufRead>(mut reader: R, name: &Path) -> Result<Mesh, MeshIoError> {
    let mut line_number = 0usize;
    let fail = |line: usize, reason: String| MeshIoError::Obj {
        path: name.to_path_buf(),
        line,
        reason,
    };
    let mut positions: Vec<[f64; 3]> = Vec::new();
    let mut colors: Vec<[u8; 3]> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    // The largest 1-based index and its line: forward references are allowed by some writers,
    // so positive indices are checked against the vertex count at the end.
    let mut max_index: Option<(u64, usize)> = None;
    let mut corners: Vec<u32> = Vec::new();
    let mut line = String::new();
    loop {
        line.clear();
        let read = reader
            .read_line(&mut line)
            .map_err(|e| fail(line_number + 1, format!("cannot read: {e}")))?;
        if read == 0 {
            break;
        }
        line_number += 1;
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let values = words
                    .map(|word| {
                        word.parse::<f64>().map_err(|_| {
                            fail(
                                line_number,
                                format!("vertex value {word:?} is not a number"),
                            )
                        })
                    })
                    .collect::<Result<Vec<f64>, MeshIoError>>()?;
                let position = match values.len() {
                    3 | 6 => [values[0], values[1], values[2]],
                    4 if values[3] != 0.0 => {
                        [values[0], values[1], values[2]].map(|c| c / values[3])
                    }
                    4 => return Err(fail(line_number, "vertex weight w is 0".into())),
                    n => {
                        return Err(fail(
                            line_number,
                            format!("a vertex has 3, 4 or 6 values (x y z [w | r g b]), not {n}"),
                        ))
                    }
                };
                let colored = values.len() == 6;
                if !positions.is_empty() && colored != (colors.len() == positions.len()) {
                    return Err(fail(
                        line_number,
                        "some vertices have a colour and others do not".into(),
                    ));
                }
                if colored {
                    colors.push([values[3], values[4], values[5]].map(|c| {
                        if c.is_finite() {
                            (c * 255.0).round().clamp(0.0, 255.0) as u8
                        } else {
                            0
                        }
                    }));
                }
                positions.push(position);
            }
            Some("f") => {
                corners.clear();
                for word in words {
                    let position = word.split('/').next().unwrap_or("");
                    let index: i64 = position
                        .parse()
                        .map_err(|_| fail(line_number, format!("{word:?} is not a face corner")))?;
                    let count = positions.len() as u64;
                    let zero_based = match index {
                        0 => return Err(fail(line_number, "vertex index 0 (OBJ indices start at 1)".into())),
                        i if i < 0 => count.checked_sub(i.unsigned_abs()).ok_or_else(|| {
                            fail(
                                line_number,
                                format!("relative index {i} reaches before the first vertex ({count} so far)"),
                            )
                        })?,
                        i => {
                            let i = i as u64;
                            if max_index.is_none_or(|(max, _)| i > max) {
                                max_index = Some((i, line_number));
                            }
                            i - 1
                        }
                    };
                    let zero_based = u32::try_from(zero_based).map_err(|_| {
                        fail(
                            line_number,
                            format!("vertex index {index} cannot be indexed with 32 bits"),
                        )
                    })?;
                    corners.push(zero_based);
                }
                if corners.len() < 3 {
                    return Err(fail(
                        line_number,
                        format!("a face has {} corners; it needs at least 3", corners.len()),
                    ));
                }
                for pair in corners[1..].windows(2) {
                    triangles.push([corners[0], pair[0], pair[1]]);
                }
            }
            _ => {}
        }
    }
    if let Some((index, line)) = max_index {
        if index > positions.len() as u64 {
            return Err(fail(
                line,
                format!(
                    "vertex index {index}, but the file has {} vertices",
                    positions.len()
                ),
            ));
        }
    }
    let colors = (!colors.is_empty()).then_some(colors);
    Ok(Mesh {
        positions,
        colors,
        triangles,
    })
}

fn write_obj<W: Write>(mesh: &Mesh, colors: Option<&[[u8; 3]]>, out: &mut W) -> io::Result<()> {
    writeln!(
        out,
        "# written by airway-booth {}; millimetres",
        env!("CARGO_PKG_VERSION")
    )?;
    for (index, p) in mesh.positions.iter().enumerate() {
        let [x, y, z] = p.map(|c| c as f32);
        match colors {
            Some(colors) => {
                let [r, g, b] = colors[index].map(|c| f32::from(c) / 255.0);
                writeln!(out, "v {x} {y} {z} {r} {g} {b}")?
            }
            None => writeln!(out, "v {x} {y} {z}")?,
        }
    }
    for [a, b, c] in &mesh.triangles {
        writeln!(out, "f {} {} {}", a + 1, b + 1, c + 1)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// STL

/// Binary STL: an 80-byte header, the triangle count, then per triangle its unit normal, three
/// corners and a zero attribute word (all little endian).
fn write_stl<W: Write>(mesh: &Mesh, out: &mut W) -> io::Result<()> {
    let mut header = [b' '; 80];
    let text = b"airway-booth mesh, millimetres";
    header[..text.len()].copy_from_slice(text);
    out.write_all(&header)?;
    let count = u32::try_from(mesh.triangles.len()).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "{} triangles do not fit in STL's 32-bit count",
                mesh.triangles.len()
            ),
        )
    })?;
    out.write_all(&count.to_le_bytes())?;
    for triangle in &mesh.triangles {
        let [a, b, c] = triangle.map(|v| mesh.positions[v as usize]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        let norm = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        let normal = if norm > 0.0 {
            n.map(|c| c / norm)
        } else {
            [0.0; 3]
        };
        for value in normal
            .iter()
            .chain(a.iter())
            .chain(b.iter())
            .chain(c.iter())
        {
            out.write_all(&(*value as f32).to_le_bytes())?;
        }
        out.write_all(&[0, 0])?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn name() -> &'static Path {
        Path::new("scan-42.ply")
    }

    /// A unit cube of 8 vertices and 12 triangles with a colour per vertex.
    fn cube() -> Mesh {
        let positions: Vec<[f64; 3]> = (0..8)
            .map(|i| {
                [
                    (i & 1) as f64 * 10.0,
                    ((i >> 1) & 1) as f64 * 10.0,
                    (i >> 2) as f64 * 10.0,
                ]
            })
            .collect();
        let triangles = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        let colors = (0..8u8).map(|i| [i * 30, 255 - i * 30, i]).collect();
        Mesh {
            positions,
            colors: Some(colors),
            triangles,
        }
    }

    fn encoded(mesh: &Mesh, format: MeshFormat, options: WriteOptions) -> Vec<u8> {
        let mut bytes = Vec::new();
        write_mesh_to(mesh, &mut bytes, format, options, name()).unwrap();
        bytes
    }

    const ENCODINGS: [PlyEncoding; 3] = [
        PlyEncoding::Ascii,
        PlyEncoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian,
    ];

    #[test]
    fn ply_round_trips_in_every_encoding_with_and_without_colours() {
        let mesh = cube();
        for encoding in ENCODINGS {
            for colors in [true, false] {
                let options = WriteOptions {
                    colors,
                    ply_encoding: encoding,
                };
                let bytes = encoded(&mesh, MeshFormat::Ply, options);
                let read = read_mesh_bytes(&bytes, MeshFormat::Ply, name()).unwrap();
                let mut expected = mesh.clone();
                if !colors {
                    expected.colors = None;
                }
                assert_eq!(read, expected, "{encoding:?}, colours {colors}");
            }
        }
    }

    #[test]
    fn binary_ply_has_the_size_its_header_implies() {
        let mesh = cube();
        let bytes = encoded(&mesh, MeshFormat::Ply, WriteOptions::default());
        let end = b"end_header\n";
        let header = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
        // 8 × (3 floats + 3 bytes) + 12 × (1 length byte + 3 ints), by hand.
        assert_eq!(bytes.len() - header, 8 * 15 + 12 * 13);
    }

    #[test]
    fn obj_round_trips_with_colours_quantised_to_bytes() {
        let mesh = cube();
        let bytes = encoded(&mesh, MeshFormat::Obj, WriteOptions::default());
        let read = read_mesh_bytes(&bytes, MeshFormat::Obj, Path::new("cube.obj")).unwrap();
        assert_eq!(read, mesh);
        let plain = WriteOptions {
            colors: false,
            ..Default::default()
        };
        let bytes = encoded(&mesh, MeshFormat::Obj, plain);
        let read = read_mesh_bytes(&bytes, MeshFormat::Obj, Path::new("cube.obj")).unwrap();
        assert_eq!(read.colors, None);
        assert_eq!(read.triangles, mesh.triangles);
    }

    #[test]
    fn obj_from_elsewhere_with_normals_groups_quads_and_relative_indices() {
        let text = "# a quad and a triangle in two groups, sharing vertices 2 and 3\n\
                    mtllib skin.mtl\n\
                    v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0.5 0\n\
                    vt 0 0\nvn 0 0 1\n\
                    g first\nusemtl skin\nf 1/1/1 2/1/1 3/1/1 4/1/1\n\
                    g second\nf -4//1 -1//1 -3//1\n";
        let mesh = read_mesh_bytes(text.as_bytes(), MeshFormat::Obj, Path::new("x.obj")).unwrap();
        assert_eq!(mesh.positions.len(), 5, "shared vertices stay shared");
        assert_eq!(mesh.triangles.len(), 3);
        let corners: Vec<[[f64; 3]; 3]> = mesh
            .triangles
            .iter()
            .map(|t| t.map(|v| mesh.positions[v as usize]))
            .collect();
        assert!(corners.contains(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]]));
        assert!(corners.contains(&[[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]));
        assert!(corners.contains(&[[1.0, 0.0, 0.0], [2.0, 0.5, 0.0], [1.0, 1.0, 0.0]]));
    }

    #[test]
    fn stl_is_binary_with_unit_normals() {
        let mesh = cube();
        let bytes = encoded(&mesh, MeshFormat::Stl, WriteOptions::default());
        assert_eq!(bytes.len(), 84 + 50 * 12);
        assert_eq!(u32::from_le_bytes(bytes[80..84].try_into().unwrap()), 12);
        // First triangle [0, 2, 1] lies in z = 0 and winds clockwise seen from +z: normal -z.
        let normal: Vec<f32> = (0..3)
            .map(|i| f32::from_le_bytes(bytes[84 + 4 * i..88 + 4 * i].try_into().unwrap()))
            .collect();
        assert_eq!(normal, vec![0.0, 0.0, -1.0]);
    }

    fn message(result: Result<Mesh, MeshIoError>) -> String {
        result.expect_err("should be refused").to_string()
    }

    #[test]
    fn a_billion_face_header_is_refused_before_reading_the_payload() {
        let text = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                    property float y\nproperty float z\nelement face 1000000000\n\
                    property list uchar int vertex_indices\nend_header\n";
        let mut bytes = text.as_bytes().to_vec();
        bytes.extend(std::iter::repeat_n(0u8, 36 + 13));
        let error = message(read_mesh_bytes(&bytes, MeshFormat::Ply, name()));
        assert!(error.contains("scan-42.ply"), "{error}");
        assert!(error.contains("1000000000 'face'"), "{error}");
    }

    #[test]
    fn out_of_range_negative_and_short_faces_are_named() {
        let ply = |face: &str| {
            format!(
                "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                 property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
                 end_header\n0 0 0\n1 0 0\n0 1 0\n{face}\n"
            )
        };
        let read = |face: &str| {
            message(read_mesh_bytes(
                ply(face).as_bytes(),
                MeshFormat::Ply,
                name(),
            ))
        };
        let error = read("3 0 1 7");
        assert!(
            error.contains("face 0 refers to vertex 7") && error.contains("3 vertices"),
            "{error}"
        );
        let error = read("3 0 -1 2");
        assert!(error.contains("vertex -1"), "{error}");
        let error = read("2 0 1");
        assert!(error.contains("face 0 has 2 vertices"), "{error}");
        let obj = |text: &str| {
            message(read_mesh_bytes(
                text.as_bytes(),
                MeshFormat::Obj,
                Path::new("bad.obj"),
            ))
        };
        let error = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n");
        assert!(
            error.contains("bad.obj") && error.contains("line 5") && error.contains("index 9"),
            "{error}"
        );
        let error = obj("v 0 0 0\nv 1 0 0\nf 1 2 -3\n");
        assert!(error.contains("line 3") && error.contains("-3"), "{error}");
        let error = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n");
        assert!(
            error.contains("line 4") && error.contains("index 0"),
            "{error}"
        );
        let error = obj("v 0 0 0 1 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
        assert!(
            error.contains("line 2") && error.contains("colour"),
            "{error}"
        );
        let error = obj("v 0 0 0\nv 1 x 0\n");
        assert!(
            error.contains("line 2") && error.contains("\"x\" is not a number"),
            "{error}"
        );
    }

    #[test]
    fn non_finite_vertices_are_named() {
        // Binary: a NaN or infinite coordinate reaches the mesh check, which names the vertex.
        for value in [f32::NAN, f32::INFINITY] {
            let mut bytes = encoded(&cube(), MeshFormat::Ply, WriteOptions::default());
            let end = b"end_header\n";
            let header = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
            // Vertex 1's y: after vertex 0 (3 floats, 3 colour bytes) and vertex 1's x.
            let at = header + 15 + 4;
            bytes[at..at + 4].copy_from_slice(&value.to_le_bytes());
            let error = message(read_mesh_bytes(&bytes, MeshFormat::Ply, name()));
            assert!(
                error.contains("scan-42.ply: vertex 1 has a non-finite coordinate"),
                "{error}"
            );
        }
        // ASCII: ply-rs-bw's grammar refuses the word itself, naming the line.
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                    property float z\nend_header\n0 0 0\n1 nan 0\n0 1 0\n";
        let error = message(read_mesh_bytes(text.as_bytes(), MeshFormat::Ply, name()));
        assert!(
            error.contains("scan-42.ply") && error.contains("1 nan 0"),
            "{error}"
        );
        let error = message(read_mesh_bytes(
            b"v 0 0 0\nv NaN 0 0\nv 0 1 0\nf 1 2 3\n",
            MeshFormat::Obj,
            Path::new("n.obj"),
        ));
        assert!(
            error.contains("n.obj: vertex 1 has a non-finite coordinate"),
            "{error}"
        );
    }

    #[test]
    fn every_truncation_of_every_encoding_is_an_error_naming_the_file() {
        let mesh = cube();
        for encoding in ENCODINGS {
            let options = WriteOptions {
                colors: true,
                ply_encoding: encoding,
            };
            let bytes = encoded(&mesh, MeshFormat::Ply, options);
            // The last byte of an ASCII file is its final newline, which may be missing.
            let keep = if encoding == PlyEncoding::Ascii { 1 } else { 0 };
            for cut in 0..bytes.len() - keep {
                let error = message(read_mesh_bytes(&bytes[..cut], MeshFormat::Ply, name()));
                assert!(
                    error.contains("scan-42.ply"),
                    "{encoding:?} cut at {cut}: {error}"
                );
            }
        }
    }

    #[test]
    fn writing_an_invalid_mesh_is_refused() {
        let mut mesh = cube();
        mesh.triangles.push([0, 1, 8]);
        let mut out = Vec::new();
        let error = write_mesh_to(
            &mesh,
            &mut out,
            MeshFormat::Ply,
            WriteOptions::default(),
            name(),
        )
        .unwrap_err()
        .to_string();
        assert!(error.contains("triangle 12 refers to vertex 8"), "{error}");
        assert!(out.is_empty());
    }

    #[test]
    fn files_round_trip_through_disk_and_the_format_follows_the_extension() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = cube();
        for extension in ["ply", "OBJ"] {
            let path = dir.path().join(format!("cube.{extension}"));
            let format = MeshFormat::from_path(&path).unwrap();
            write_mesh(&mesh, &path, format, WriteOptions::default()).unwrap();
            assert_eq!(read_mesh(&path).unwrap(), mesh);
        }
        let error = read_mesh(&dir.path().join("cube.stl"))
            .unwrap_err()
            .to_string();
        assert!(error.contains("cube.stl"), "{error}");
        let error = read_mesh(&dir.path().join("missing.ply"))
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("cannot open") && error.contains("missing.ply"),
            "{error}"
        );
        let error = MeshFormat::from_path(Path::new("scan.vtk"))
            .unwrap_err()
            .to_string();
        assert!(error.contains("scan.vtk"), "{error}");
    }

    /// Valid files of every kind, to be damaged by the fuzzer.
    fn seeds() -> Vec<(MeshFormat, Vec<u8>)> {
        let mesh = cube();
        let mut seeds: Vec<(MeshFormat, Vec<u8>)> = ENCODINGS
            .iter()
            .map(|&ply_encoding| {
                let options = WriteOptions {
                    colors: true,
                    ply_encoding,
                };
                (MeshFormat::Ply, encoded(&mesh, MeshFormat::Ply, options))
            })
            .collect();
        seeds.push((
            MeshFormat::Obj,
            encoded(&mesh, MeshFormat::Obj, WriteOptions::default()),
        ));
        seeds.push((
            MeshFormat::Obj,
            b"v 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvn 0 0 1\ng a\nf 1/1/1 2/1/1 3/1/1\nf -1 -2 -3\n"
                .to_vec(),
        ));
        seeds
    }

    /// One damage to a file: overwrite a byte, insert bytes (digits make counts and indices
    /// huge), or cut the file.
    #[derive(Debug, Clone)]
    enum Damage {
        Overwrite(usize, u8),
        Insert(usize, Vec<u8>),
        Truncate(usize),
    }

    fn damage() -> impl Strategy<Value = Damage> {
        prop_oneof![
            (any::<usize>(), any::<u8>()).prop_map(|(at, byte)| Damage::Overwrite(at, byte)),
            (
                any::<usize>(),
                prop::collection::vec(prop::sample::select(b"0123456789-/ \n.e".to_vec()), 1..12)
            )
                .prop_map(|(at, bytes)| Damage::Insert(at, bytes)),
            any::<usize>().prop_map(Damage::Truncate),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

        /// Damaged files never panic; a refusal names the file, and whatever is accepted
        /// passes `Mesh::validate`.
        #[test]
        fn damaged_files_never_panic(seed in 0usize..5, damages in prop::collection::vec(damage(), 1..4)) {
            let (format, mut bytes) = seeds().swap_remove(seed);
            for damage in damages {
                match damage {
                    Damage::Overwrite(at, byte) => {
                        let at = at % bytes.len().max(1);
                        if let Some(b) = bytes.get_mut(at) { *b = byte; }
                    }
                    Damage::Insert(at, inserted) => {
                        let at = at % (bytes.len() + 1);
                        bytes.splice(at..at, inserted);
                    }
                    Damage::Truncate(at) => bytes.truncate(at % (bytes.len() + 1)),
                }
            }
            let path = Path::new("fuzzed.mesh");
            match read_mesh_bytes(&bytes, format, path) {
                Ok(mesh) => prop_assert!(mesh.validate().is_ok()),
                Err(error) => prop_assert!(error.to_string().contains("fuzzed.mesh"), "{}", error),
            }
        }
    }
}
