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
mod tests {
    use super::super::test_util::*;
    use super::*;

    const TETRA_ASCII: &str = "ply\nformat ascii 1.0\ncomment a tetrahedron\n\
        element vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
        element face 4\nproperty list uchar int vertex_indices\nend_header\n\
        0 0 0\n1 0 0\n0 1 0\n0 0 1\n\
        3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";

    #[test]
    fn ascii_tetra_loads() {
        let m = load_ok("t.ply", TETRA_ASCII.as_bytes());
        assert_eq!(m.positions.len(), 4);
        assert_eq!(m.triangles.len(), 4);
        assert!(m.stats().watertight);
        let crlf = TETRA_ASCII.replace('\n', "\r\n");
        assert_eq!(load_ok("crlf.ply", crlf.as_bytes()).triangles.len(), 4);
    }

    #[test]
    fn ascii_with_extra_properties_elements_and_quads() {
        let text = "ply\nformat ascii 1.0\nobj_info made by hand\n\
            element vertex 4\nproperty double x\nproperty uchar red\nproperty double y\n\
            property double z\nproperty float nx\n\
            element material 1\nproperty list uchar float weights\nproperty int id\n\
            element face 2\nproperty list uchar float texcoord\nproperty list ushort uint vertex_index\n\
            property uchar red\n\
            end_header\n\
            0 255 0 0 1\n1 0 0 0 1\n1 0 1 0 1\n0 0 1 0 1\n\
            3 0.5 0.5 0.5 7\n\
            2 0 0 4 0 1 2 3 9\n\
            0 1 0 1 2 4\n";
        let m = load_ok("q.ply", text.as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.positions[2], Vec3::new(1.0, 1.0, 0.0));
    }

    /// Builds a binary PLY with double positions, float normals, uchar colours, an `edge`
    /// element with a list between vertices and faces, and faces of `list uchar int` plus an
    /// extra uchar property.
    fn binary_ply(big_endian: bool, positions: &[[f64; 3]], faces: &[&[i32]]) -> Vec<u8> {
        let fmt = if big_endian {
            "binary_big_endian"
        } else {
            "binary_little_endian"
        };
        let mut out = format!(
            "ply\nformat {fmt} 1.0\nelement vertex {}\nproperty double x\nproperty double y\n\
             property double z\nproperty float nx\nproperty float ny\nproperty float nz\n\
             property uchar red\nproperty uchar green\nproperty uchar blue\n\
             element edge 1\nproperty list uchar short ends\nproperty float confidence\n\
             element face {}\nproperty list uchar int vertex_indices\nproperty uchar flags\n\
             element tail 2\nproperty short a\nproperty int8 b\nend_header\n",
            positions.len(),
            faces.len()
        )
        .into_bytes();
        macro_rules! put {
            ($v:expr) => {
                if big_endian {
                    out.extend_from_slice(&$v.to_be_bytes())
                } else {
                    out.extend_from_slice(&$v.to_le_bytes())
                }
            };
        }
        for p in positions {
            for c in p {
                put!(*c);
            }
            for n in [0.0f32, 0.0, 1.0] {
                put!(n);
            }
            out.extend_from_slice(&[10, 20, 30]);
        }
        out.push(2);
        put!(0i16);
        put!(1i16);
        put!(0.5f32);
        for f in faces {
            out.push(f.len() as u8);
            for &i in *f {
                put!(i);
            }
            out.push(0xff);
        }
        for _ in 0..2 {
            put!(-3i16);
            out.push(0x80);
        }
        out
    }

    const QUAD: [[f64; 3]; 4] = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.5],
        [0.0, 1.0, 0.5],
    ];

    #[test]
    fn binary_little_and_big_endian_agree() {
        for big in [false, true] {
            let data = binary_ply(big, &QUAD, &[&[0, 1, 2, 3], &[0, 1, 2]]);
            let m = load_ok("b.ply", &data);
            assert_eq!(
                m.triangles,
                vec![[0, 1, 2], [0, 2, 3], [0, 1, 2]],
                "big={big}"
            );
            assert_eq!(m.positions[2], Vec3::new(1.0, 1.0, 0.5), "big={big}");
        }
    }

    #[test]
    fn every_scalar_type_decodes_in_both_byte_orders() {
        let cases: [(Scalar, Vec<u8>, f64); 8] = [
            (Scalar::I8, vec![0xfe], -2.0),
            (Scalar::U8, vec![0xfe], 254.0),
            (Scalar::I16, (-300i16).to_be_bytes().to_vec(), -300.0),
            (Scalar::U16, 60000u16.to_be_bytes().to_vec(), 60000.0),
            (Scalar::I32, (-70000i32).to_be_bytes().to_vec(), -70000.0),
            (Scalar::U32, 4_000_000_000u32.to_be_bytes().to_vec(), 4e9),
            (Scalar::F32, 1.5f32.to_be_bytes().to_vec(), 1.5),
            (Scalar::F64, (-2.25f64).to_be_bytes().to_vec(), -2.25),
        ];
        for (ty, be, value) in cases {
            assert_eq!(ty.size(), be.len());
            assert_eq!(ty.decode(&be, true), value, "{ty:?} BE");
            let le: Vec<u8> = be.iter().rev().copied().collect();
            assert_eq!(ty.decode(&le, false), value, "{ty:?} LE");
        }
    }

    #[test]
    fn integer_and_int8_vertex_types() {
        let mut data = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n\
            property int8 x\nproperty uint16 y\nproperty int z\n\
            element face 1\nproperty list uint8 uint32 vertex_indices\nend_header\n"
            .to_vec();
        for (x, y, z) in [(-1i8, 0u16, 0i32), (1, 0, 0), (0, 2, -5)] {
            data.push(x as u8);
            data.extend_from_slice(&y.to_le_bytes());
            data.extend_from_slice(&z.to_le_bytes());
        }
        data.push(3);
        for i in [0u32, 1, 2] {
            data.extend_from_slice(&i.to_le_bytes());
        }
        let m = load_ok("i.ply", &data);
        assert_eq!(m.positions[0], Vec3::new(-1.0, 0.0, 0.0));
        assert_eq!(m.positions[2], Vec3::new(0.0, 2.0, -5.0));
    }

    #[test]
    fn truncated_binary_ply_is_an_error() {
        let data = binary_ply(true, &QUAD, &[&[0, 1, 2, 3]]);
        // Cut inside the faces, inside the vertices, and inside the trailing element.
        for (cut, what) in [(12, "face"), (100, "vertex"), (2, "tail")] {
            let msg = load_err("cut.ply", &data[..data.len() - cut]);
            assert!(
                msg.contains("ends early") && msg.contains(what),
                "{cut}: {msg}"
            );
        }
    }

    #[test]
    fn bad_headers_are_errors_with_line_numbers() {
        let msg = load_err("magic.ply", b"plx\nformat ascii 1.0\nend_header\n");
        assert!(msg.contains("line 1") && msg.contains("not a PLY"), "{msg}");
        let bad_type = TETRA_ASCII.replace("property float y", "property real y");
        let msg = load_err("type.ply", bad_type.as_bytes());
        assert!(msg.contains("line 6") && msg.contains("real"), "{msg}");
        let bad_kw = TETRA_ASCII.replace("comment", "remark");
        let msg = load_err("kw.ply", bad_kw.as_bytes());
        assert!(msg.contains("line 3") && msg.contains("remark"), "{msg}");
        let bad_count = TETRA_ASCII.replace("element vertex 4", "element vertex four");
        let msg = load_err("count.ply", bad_count.as_bytes());
        assert!(msg.contains("line 4"), "{msg}");
        let bad_fmt = TETRA_ASCII.replace("format ascii", "format utf16");
        let msg = load_err("fmt.ply", bad_fmt.as_bytes());
        assert!(msg.contains("line 2") && msg.contains("utf16"), "{msg}");
        let no_end = &TETRA_ASCII[..TETRA_ASCII.find("end_header").unwrap_or(0)];
        let msg = load_err("noend.ply", no_end.as_bytes());
        assert!(msg.contains("end_header"), "{msg}");
        let no_z = TETRA_ASCII.replace("property float z\n", "");
        let msg = load_err("noz.ply", no_z.as_bytes());
        assert!(msg.contains("'z'"), "{msg}");
        let no_fmt = TETRA_ASCII.replace("format ascii 1.0\n", "");
        let msg = load_err("nofmt.ply", no_fmt.as_bytes());
        assert!(msg.contains("format"), "{msg}");
        let prop_first = "ply\nformat ascii 1.0\nproperty float x\nend_header\n";
        let msg = load_err("prop.ply", prop_first.as_bytes());
        assert!(msg.contains("line 3"), "{msg}");
    }

    #[test]
    fn ascii_body_errors() {
        let nan = TETRA_ASCII.replace("\n1 0 0\n", "\n1 nan 0\n");
        let msg = load_err("nan.ply", nan.as_bytes());
        assert!(
            msg.contains("vertex 1") && msg.contains("non-finite"),
            "{msg}"
        );
        let range = TETRA_ASCII.replace("3 1 2 3", "3 1 2 4");
        let msg = load_err("range.ply", range.as_bytes());
        assert!(msg.contains("face 3") && msg.contains("vertex 4"), "{msg}");
        let word = TETRA_ASCII.replace("\n0 0 1\n", "\n0 zero 1\n");
        let msg = load_err("word.ply", word.as_bytes());
        assert!(msg.contains("line 14") && msg.contains("zero"), "{msg}");
        let cut = &TETRA_ASCII[..TETRA_ASCII.len() - 6];
        let msg = load_err("cut.ply", cut.as_bytes());
        assert!(msg.contains("ends early") && msg.contains("face"), "{msg}");
        let frac = TETRA_ASCII.replace("3 1 2 3", "3 1 2.5 3");
        let msg = load_err("frac.ply", frac.as_bytes());
        assert!(msg.contains("face 3"), "{msg}");
        let negative_len = TETRA_ASCII.replace("3 1 2 3", "-3 1 2 3");
        let msg = load_err("len.ply", negative_len.as_bytes());
        assert!(msg.contains("list length"), "{msg}");
        let points = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n\
            property float y\nproperty float z\nend_header\n0 0 0\n";
        let msg = load_err("points.ply", points.as_bytes());
        assert!(msg.contains("no face element"), "{msg}");
    }

    #[test]
    fn binary_index_out_of_range_and_nan() {
        let msg = load_err(
            "r.ply",
            &binary_ply(false, &QUAD, &[&[0, 1, 2], &[0, 7, 2]]),
        );
        assert!(msg.contains("face 1") && msg.contains("vertex 7"), "{msg}");
        let msg = load_err("n.ply", &binary_ply(false, &QUAD, &[&[0, 1, -1]]));
        assert!(msg.contains("face 0"), "{msg}");
        let mut p = QUAD;
        p[3][2] = f64::INFINITY;
        let msg = load_err("inf.ply", &binary_ply(true, &p, &[&[0, 1, 2]]));
        assert!(
            msg.contains("vertex 3") && msg.contains("non-finite"),
            "{msg}"
        );
    }

    #[test]
    fn huge_announced_counts_fail_without_allocating() {
        let text = "ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\n\
            property float x\nproperty float y\nproperty float z\n\
            element face 1\nproperty list uchar int vertex_indices\nend_header\n";
        let msg = load_err("huge.ply", text.as_bytes());
        assert!(msg.contains("ends early"), "{msg}");
    }

    #[test]
    fn elements_without_properties_take_no_space() {
        let text = TETRA_ASCII.replace(
            "element face 4",
            "element nothing 18446744073709551615\nelement face 4",
        );
        assert_eq!(load_ok("np.ply", text.as_bytes()).triangles.len(), 4);
    }

    #[test]
    fn million_face_binary_ply_is_fast() {
        let (nv, nf) = (500_000usize, 1_000_000usize);
        let mut data = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex {nv}\nproperty float x\n\
             property float y\nproperty float z\nproperty uchar red\n\
             element face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
        )
        .into_bytes();
        data.reserve(nv * 13 + nf * 13);
        for v in 0..nv {
            for c in [v as f32, (v % 7) as f32, 0.0] {
                data.extend_from_slice(&c.to_le_bytes());
            }
            data.push(1);
        }
        for f in 0..nf {
            data.push(3);
            for k in 0..3 {
                data.extend_from_slice(&(((f + k) % nv) as i32).to_le_bytes());
            }
        }
        let (_dir, path) = write_temp("big.ply", &data);
        let start = std::time::Instant::now();
        let m = match crate::geometry::import::load_mesh(&path) {
            Ok(m) => m,
            Err(e) => panic!("{e}"),
        };
        let secs = start.elapsed().as_secs_f64();
        println!("1M-face binary PLY: {secs:.3} s");
        assert_eq!(m.triangles.len(), nf);
        assert!(secs < 3.0, "took {secs} s");
    }
}
