//! PLY (Stanford polygon file) reader: `ascii`, `binary_little_endian` and
//! `binary_big_endian`.
//!
//! Positions come from the `x`, `y`, `z` properties of the `vertex` element, which may have any
//! PLY scalar type (`char`/`int8` .. `double`/`float64`); other vertex properties (normals,
//! colours, ...) are read past and ignored. Faces come from the `vertex_indices` (or
//! `vertex_index`) list of the `face` element, with any count and index types; polygons are
//! fan-triangulated and faces with fewer than three vertices are skipped. Every other element
//! and property is skipped, in binary too (fixed-size elements in one step, elements with
//! lists item by item).

use std::path::Path;

use glam::Vec3;

use super::{fan, finish};
use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Decodes one value from the first `size()` bytes of `b` (which must be that long).
    #[inline]
    fn decode(self, b: &[u8], big_endian: bool) -> f64 {
        fn bytes<const N: usize>(b: &[u8]) -> [u8; N] {
            let mut a = [0u8; N];
            a.copy_from_slice(&b[..N]);
            a
        }
        macro_rules! num {
            ($t:ty, $n:literal) => {{
                let a = bytes::<$n>(b);
                f64::from(if big_endian {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                })
            }};
        }
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => num!(i16, 2),
            Self::U16 => num!(u16, 2),
            Self::I32 => num!(i32, 4),
            Self::U32 => num!(u32, 4),
            Self::F32 => num!(f32, 4),
            Self::F64 => num!(f64, 8),
        }
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar {
        name: String,
        ty: Scalar,
    },
    List {
        name: String,
        count: Scalar,
        item: Scalar,
    },
}

impl Property {
    fn name(&self) -> &str {
        match self {
            Self::Scalar { name, .. } | Self::List { name, .. } => name,
        }
    }
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

impl Element {
    /// The byte size of one item when every property is a scalar.
    fn fixed_stride(&self) -> Option<usize> {
        self.props
            .iter()
            .map(|p| match p {
                Property::Scalar { ty, .. } => Some(ty.size()),
                Property::List { .. } => None,
            })
            .sum()
    }

    fn find(&self, name: &str) -> Option<usize> {
        self.props.iter().position(|p| p.name() == name)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    Binary { big_endian: bool },
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the first body byte.
    body_start: usize,
    /// Number of lines the header takes (the body's first line is this + 1).
    lines: usize,
}

/// What an element contributes.
#[derive(Clone, Copy, Debug)]
enum Role {
    /// Positions from the scalar properties at these indices.
    Vertex([usize; 3]),
    /// Polygons from the list property at this index.
    Face(usize),
    /// Read past.
    Skip,
}

fn parse_header(path: &Path, data: &[u8]) -> Result<Header> {
    let err = |line: usize, reason: String| Error::import(path, format!("line {line}: {reason}"));
    let mut pos = 0;
    let mut line_no = 0;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        if pos >= data.len() {
            return Err(Error::import(
                path,
                "PLY header has no 'end_header' line (the file is truncated or not a PLY file)",
            ));
        }
        let end = data[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(data.len(), |i| pos + i);
        let raw = &data[pos..end];
        pos = (end + 1).min(data.len());
        line_no += 1;
        let line = String::from_utf8_lossy(raw);
        let line = line.trim();
        if line_no == 1 {
            if line != "ply" {
                return Err(err(
                    1,
                    "not a PLY file (the first line must be 'ply')".into(),
                ));
            }
            continue;
        }
        let mut words = line.split_ascii_whitespace();
        let Some(keyword) = words.next() else {
            continue;
        };
        match keyword {
            "comment" | "obj_info" => {}
            "format" => {
                encoding = Some(match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::Binary { big_endian: false },
                    Some("binary_big_endian") => Encoding::Binary { big_endian: true },
                    other => {
                        return Err(err(
                            line_no,
                            format!("unknown PLY format '{}'", other.unwrap_or("")),
                        ));
                    }
                });
            }
            "element" => {
                let (Some(name), Some(count), None) = (words.next(), words.next(), words.next())
                else {
                    return Err(err(
                        line_no,
                        format!("expected 'element <name> <count>', found '{line}'"),
                    ));
                };
                let count = count.parse::<usize>().map_err(|_| {
                    err(
                        line_no,
                        format!("element '{name}' has an invalid count '{count}'"),
                    )
                })?;
                elements.push(Element {
                    name: name.to_owned(),
                    count,
                    props: Vec::new(),
                });
            }
            "property" => {
                let Some(element) = elements.last_mut() else {
                    return Err(err(line_no, "'property' before any 'element'".into()));
                };
                let words: Vec<&str> = words.collect();
                let ty = |name: &str| {
                    Scalar::from_name(name)
                        .ok_or_else(|| err(line_no, format!("unknown property type '{name}'")))
                };
                let prop = match words.as_slice() {
                    ["list", count, item, name] => Property::List {
                        name: (*name).to_owned(),
                        count: ty(count)?,
                        item: ty(item)?,
                    },
                    [t, name] if *t != "list" => Property::Scalar {
                        name: (*name).to_owned(),
                        ty: ty(t)?,
                    },
                    _ => {
                        return Err(err(
                            line_no,
                            format!(
                                "expected 'property <type> <name>' or 'property list <count \
                                 type> <index type> <name>', found '{line}'"
                            ),
                        ));
                    }
                };
                element.props.push(prop);
            }
            "end_header" => break,
            other => {
                return Err(err(
                    line_no,
                    format!("unknown PLY header keyword '{other}'"),
                ));
            }
        }
    }
    let Some(encoding) = encoding else {
        return Err(Error::import(path, "PLY header has no 'format' line"));
    };
    Ok(Header {
        encoding,
        elements,
        body_start: pos,
        lines: line_no,
    })
}

/// Why a value could not be read.
enum ReadFail {
    /// The data ended.
    Eof,
    /// A token is not a number (ASCII only).
    Bad(String),
}

/// A stream of property values, ASCII or binary.
trait Source {
    fn scalar(&mut self, ty: Scalar) -> std::result::Result<f64, ReadFail>;
    /// Where the stream is, for messages ("line 12", "byte 345").
    fn location(&self) -> String;
}

struct BinarySource<'a> {
    data: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl BinarySource<'_> {
    fn skip(&mut self, bytes: usize) -> bool {
        match self.pos.checked_add(bytes) {
            Some(end) if end <= self.data.len() => {
                self.pos = end;
                true
            }
            _ => false,
        }
    }
}

impl Source for BinarySource<'_> {
    #[inline]
    fn scalar(&mut self, ty: Scalar) -> std::result::Result<f64, ReadFail> {
        let size = ty.size();
        let bytes = self
            .data
            .get(self.pos..self.pos + size)
            .ok_or(ReadFail::Eof)?;
        self.pos += size;
        Ok(ty.decode(bytes, self.big_endian))
    }

    fn location(&self) -> String {
        format!("byte {}", self.pos)
    }
}

struct AsciiSource<'a> {
    lines: std::str::Split<'a, char>,
    words: std::str::SplitAsciiWhitespace<'a>,
    line: usize,
}

impl<'a> AsciiSource<'a> {
    fn word(&mut self) -> Option<&'a str> {
        loop {
            if let Some(w) = self.words.next() {
                return Some(w);
            }
            self.words = self.lines.next()?.split_ascii_whitespace();
            self.line += 1;
        }
    }
}

impl Source for AsciiSource<'_> {
    #[inline]
    fn scalar(&mut self, _ty: Scalar) -> std::result::Result<f64, ReadFail> {
        let word = self.word().ok_or(ReadFail::Eof)?;
        word.parse::<f64>()
            .map_err(|_| ReadFail::Bad(word.to_owned()))
    }

    fn location(&self) -> String {
        format!("line {}", self.line)
    }
}

/// Parses a PLY file's bytes.
pub(super) fn parse(path: &Path, data: &[u8]) -> Result<TriMesh> {
    let header = parse_header(path, data)?;
    let mut vertex_count = None;
    let mut roles = Vec::with_capacity(header.elements.len());
    let mut has_faces = false;
    for element in &header.elements {
        let role = match element.name.as_str() {
            "vertex" if vertex_count.is_none() => {
                let mut idx = [0usize; 3];
                for (slot, axis) in idx.iter_mut().zip(["x", "y", "z"]) {
                    *slot = element.find(axis).ok_or_else(|| {
                        Error::import(path, format!("vertex element has no '{axis}' property"))
                    })?;
                    if matches!(element.props[*slot], Property::List { .. }) {
                        return Err(Error::import(
                            path,
                            format!("vertex property '{axis}' is a list, expected a number"),
                        ));
                    }
                }
                vertex_count = Some(element.count);
                Role::Vertex(idx)
            }
            "face" if !has_faces => {
                let list = element
                    .find("vertex_indices")
                    .or_else(|| element.find("vertex_index"))
                    .ok_or_else(|| {
                        Error::import(path, "face element has no 'vertex_indices' list property")
                    })?;
                if !matches!(element.props[list], Property::List { .. }) {
                    return Err(Error::import(
                        path,
                        format!(
                            "face property '{}' is not a list",
                            element.props[list].name()
                        ),
                    ));
                }
                has_faces = true;
                Role::Face(list)
            }
            _ => Role::Skip,
        };
        roles.push(role);
    }
    let Some(vertex_count) = vertex_count else {
        return Err(Error::import(path, "PLY file has no vertex element"));
    };
    if !has_faces {
        return Err(Error::import(
            path,
            "PLY file has no face element (a point cloud has no triangles)",
        ));
    }

    let body = data.get(header.body_start..).unwrap_or_default();
    let cap = body.len() / 4 + 1;
    let mut out = Output {
        positions: Vec::with_capacity(vertex_count.min(cap)),
        triangles: Vec::new(),
        vertex_count,
        polygon: Vec::new(),
        skipped: 0,
    };
    match header.encoding {
        Encoding::Binary { big_endian } => {
            let mut src = BinarySource {
                data: body,
                pos: 0,
                big_endian,
            };
            for (element, &role) in header.elements.iter().zip(&roles) {
                match element.fixed_stride() {
                    Some(stride) if !matches!(role, Role::Face(_)) => {
                        read_fixed(path, &mut src, element, stride, role, &mut out)?;
                    }
                    _ => read_items(path, &mut src, element, role, &mut out)?,
                }
            }
            if src.pos < body.len() {
                tracing::debug!(path = %path.display(), extra = body.len() - src.pos, "PLY trailing bytes ignored");
            }
        }
        Encoding::Ascii => {
            let text = String::from_utf8_lossy(body);
            let mut src = AsciiSource {
                lines: text.split('\n'),
                words: "".split_ascii_whitespace(),
                line: header.lines,
            };
            for (element, &role) in header.elements.iter().zip(&roles) {
                read_items(path, &mut src, element, role, &mut out)?;
            }
        }
    }
    if out.skipped > 0 {
        tracing::warn!(path = %path.display(), skipped = out.skipped, "skipped PLY faces with fewer than 3 vertices");
    }
    finish(path, out.positions, out.triangles)
}

struct Output {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    /// The vertex count the header announces (faces are checked against it).
    vertex_count: usize,
    polygon: Vec<u32>,
    skipped: usize,
}

/// Binary fast path for elements made of scalars only.
fn read_fixed(
    path: &Path,
    src: &mut BinarySource<'_>,
    element: &Element,
    stride: usize,
    role: Role,
    out: &mut Output,
) -> Result<()> {
    let available = (src.data.len() - src.pos) / stride.max(1);
    let bytes = element.count.checked_mul(stride);
    let start = src.pos;
    if bytes.is_none() || !src.skip(bytes.unwrap_or(usize::MAX)) {
        return Err(Error::import(
            path,
            format!(
                "file ends early in element '{}': {} items announced, only {available} present",
                element.name, element.count
            ),
        ));
    }
    if let Role::Vertex(idx) = role {
        let mut offsets = [0usize; 3];
        let mut types = [Scalar::F32; 3];
        for k in 0..3 {
            offsets[k] = element.props[..idx[k]]
                .iter()
                .map(|p| match p {
                    Property::Scalar { ty, .. } => ty.size(),
                    Property::List { .. } => 0,
                })
                .sum();
            if let Property::Scalar { ty, .. } = element.props[idx[k]] {
                types[k] = ty;
            }
        }
        let big = src.big_endian;
        let items = &src.data[start..src.pos];
        if stride == 0 {
            return Ok(());
        }
        out.positions.extend(items.chunks_exact(stride).map(|item| {
            let c = |k: usize| types[k].decode(&item[offsets[k]..], big) as f32;
            Vec3::new(c(0), c(1), c(2))
        }));
    }
    Ok(())
}

/// Reads an element item by item (ASCII, binary elements with lists, faces).
fn read_items<S: Source>(
    path: &Path,
    src: &mut S,
    element: &Element,
    role: Role,
    out: &mut Output,
) -> Result<()> {
    let fail = |src: &S, item: usize, prop: &Property, why: ReadFail| match why {
        ReadFail::Eof => Error::import(
            path,
            format!(
                "file ends early in element '{}' (item {item} of {}, property '{}', {})",
                element.name,
                element.count,
                prop.name(),
                src.location()
            ),
        ),
        ReadFail::Bad(token) => Error::import(
            path,
            format!(
                "{}: expected a number for property '{}' of {} {item}, found '{token}'",
                src.location(),
                prop.name(),
                element.name
            ),
        ),
    };
    if element.props.is_empty() {
        return Ok(()); // Items without properties take no space, however many there are.
    }
    for item in 0..element.count {
        let mut xyz = [0f32; 3];
        for (k, prop) in element.props.iter().enumerate() {
            match *prop {
                Property::Scalar { ty, .. } => {
                    let v = src.scalar(ty).map_err(|e| fail(src, item, prop, e))?;
                    if let Role::Vertex(idx) = role {
                        for axis in 0..3 {
                            if idx[axis] == k {
                                xyz[axis] = v as f32;
                            }
                        }
                    }
                }
                Property::List {
                    count, item: ty, ..
                } => {
                    let n = src.scalar(count).map_err(|e| fail(src, item, prop, e))?;
                    if !(n >= 0.0 && n.fract() == 0.0 && n <= u32::MAX as f64) {
                        return Err(Error::import(
                            path,
                            format!(
                                "{}: {} {item} has an invalid list length {n} for '{}'",
                                src.location(),
                                element.name,
                                prop.name()
                            ),
                        ));
                    }
                    let n = n as usize;
                    let is_polygon = matches!(role, Role::Face(list) if list == k);
                    if is_polygon {
                        out.polygon.clear();
                    }
                    for _ in 0..n {
                        let v = src.scalar(ty).map_err(|e| fail(src, item, prop, e))?;
                        if is_polygon {
                            if !(v >= 0.0 && v.fract() == 0.0 && v < out.vertex_count as f64) {
                                return Err(Error::import(
                                    path,
                                    format!(
                                        "face {item} refers to vertex {v}, out of range (the \
                                         file has {} vertices; {})",
                                        out.vertex_count,
                                        src.location()
                                    ),
                                ));
                            }
                            out.polygon.push(v as u32);
                        }
                    }
                    if is_polygon {
                        if n < 3 {
                            out.skipped += 1;
                        } else {
                            fan(&out.polygon, &mut out.triangles);
                        }
                    }
                }
            }
        }
        if matches!(role, Role::Vertex(_)) {
            out.positions.push(Vec3::from(xyz));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
