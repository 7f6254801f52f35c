//! Tests of the `ply` module.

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
