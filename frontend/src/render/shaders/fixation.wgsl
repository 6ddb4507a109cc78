// Solid axis-aligned rectangles given in device pixels: the fixation cross's two bars.
// Drawn with 12 vertices and no vertex buffer: vertex i belongs to rectangle i / 6.

struct Uniforms {
    // xy: render target size in device pixels.
    viewport_px: vec4<f32>,
    // Each: x, y (top-left corner), width, height in device pixels.
    rects_px: array<vec4<f32>, 2>,
    // In the render target's encoding (linear for an sRGB target).
    color: vec4<f32>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;

@vertex
fn vs_main(@builtin(vertex_index) index: u32) -> @builtin(position) vec4<f32> {
    // Two triangles per rectangle.
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(0.0, 0.0), vec2<f32>(1.0, 0.0), vec2<f32>(0.0, 1.0),
        vec2<f32>(0.0, 1.0), vec2<f32>(1.0, 0.0), vec2<f32>(1.0, 1.0),
    );
    let rect = u.rects_px[index / 6u];
    let px = rect.xy + corners[index % 6u] * rect.zw;
    let ndc = vec2<f32>(px.x / u.viewport_px.x * 2.0 - 1.0, 1.0 - px.y / u.viewport_px.y * 2.0);
    return vec4<f32>(ndc, 0.0, 1.0);
}

@fragment
fn fs_main() -> @location(0) vec4<f32> {
    return u.color;
}
