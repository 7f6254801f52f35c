// One triangle covering the viewport, and the clip box of the viewport as 12 triangles, with
// clip-space positions for the fragments (ndc = clip.xy / clip.w).

struct ScreenVertex {
    @builtin(position) position: vec4<f32>,
    // Clip-space position, interpolated perspective-correctly: clip.xy / clip.w is the
    // fragment's normalised device coordinates.
    @location(0) clip: vec4<f32>,
}

// Vertex `index` of (-1, -1), (3, -1), (-1, 3).
fn fullscreen_vertex(index: u32) -> ScreenVertex {
    let xy = vec2<f32>(f32((index << 1u) & 2u), f32(index & 2u)) * 2.0 - vec2<f32>(1.0);
    var out: ScreenVertex;
    out.position = vec4<f32>(xy, 0.0, 1.0);
    out.clip = out.position;
    return out;
}

// Vertex `index` (0..36) of the box [lo, hi] under `clip_from_world`: 12 triangles wound
// counter-clockwise seen from outside. Corner codes: bit 0 = x, bit 1 = y, bit 2 = z (1 = hi).
fn box_vertex(index: u32, lo: vec3<f32>, hi: vec3<f32>, clip_from_world: mat4x4<f32>) -> ScreenVertex {
    var corners = array<u32, 36>(
        0u, 4u, 6u, 0u, 6u, 2u, // -x
        1u, 3u, 7u, 1u, 7u, 5u, // +x
        0u, 1u, 5u, 0u, 5u, 4u, // -y
        2u, 6u, 7u, 2u, 7u, 3u, // +y
        0u, 2u, 3u, 0u, 3u, 1u, // -z
        4u, 5u, 7u, 4u, 7u, 6u, // +z
    );
    let code = corners[min(index, 35u)];
    let pick = vec3<f32>(f32(code & 1u), f32((code >> 1u) & 1u), f32((code >> 2u) & 1u));
    var out: ScreenVertex;
    out.position = clip_from_world * vec4<f32>(mix(lo, hi, pick), 1.0);
    out.clip = out.position;
    return out;
}

// Normalised device coordinates of a fragment.
fn fragment_ndc(v: ScreenVertex) -> vec2<f32> {
    return v.clip.xy / v.clip.w;
}
