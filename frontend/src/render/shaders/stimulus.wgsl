// The whole participant frame in one full-screen triangle: background, the scene image with its
// object masks modulated by per-target intensity (or a test-pattern grid), the fixation cross,
// the cursor and its z gauge. Layout of `Uniforms` is written by `scene::uniform_bytes`.

struct Uniforms {
    // w, h (device px), mode (0 plain, 1 scene, 2 pattern grid), number of targets.
    viewport: vec4<f32>,
    // Where the scene image is drawn: x, y, w, h in device px.
    image_rect: vec4<f32>,
    // rgb, contrast of the mask modulation.
    background: vec4<f32>,
    flicker: vec4<f32>,
    // x, y, radius (device px), visible.
    cursor: vec4<f32>,
    cursor_color: vec4<f32>,
    // The z gauge beside the image: x, y, w, h (device px).
    gauge_rect: vec4<f32>,
    // z in [0, 1], visible.
    gauge: vec4<f32>,
    // The fixation cross's bars (x, y, w, h) and colour (rgb, visible).
    fix_h: vec4<f32>,
    fix_v: vec4<f32>,
    fix_color: vec4<f32>,
    // Pattern grid columns, rows.
    grid: vec4<f32>,
    // Intensity of target k in intensities[k / 4][k % 4].
    intensities: array<vec4<f32>, 4>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;
@group(0) @binding(1) var image: texture_2d<f32>;
@group(0) @binding(2) var image_sampler: sampler; // bound for a filtered path; unused now
@group(0) @binding(3) var labels: texture_2d<u32>;

@vertex
fn vs_main(@builtin(vertex_index) index: u32) -> @builtin(position) vec4<f32> {
    // One triangle covering the viewport.
    let xy = vec2<f32>(f32((index << 1u) & 2u), f32(index & 2u));
    return vec4<f32>(xy * 2.0 - 1.0, 0.0, 1.0);
}

fn intensity(k: u32) -> f32 {
    return u.intensities[k / 4u][k % 4u];
}

fn inside(p: vec2<f32>, r: vec4<f32>) -> bool {
    return p.x >= r.x && p.y >= r.y && p.x < r.x + r.z && p.y < r.y + r.w;
}

@fragment
fn fs_main(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    let p = pos.xy;
    let mode = u32(u.viewport.z);
    let n_targets = u32(u.viewport.w);
    var c = u.background.rgb;
    if mode == 2u {
        let cell = vec2<u32>(floor(p / (u.viewport.xy / u.grid.xy)));
        let k = cell.y * u32(u.grid.x) + cell.x;
        if k < n_targets {
            c = mix(u.background.rgb, u.flicker.rgb, intensity(k));
        }
    } else if mode == 1u && inside(p, u.image_rect) {
        let uv = (p - u.image_rect.xy) / u.image_rect.zw;
        let dims = vec2<f32>(textureDimensions(labels));
        let texel = vec2<i32>(min(uv * dims, dims - 1.0));
        // Nearest texel: the image is drawn near 1:1 (the backing store is capped), and an
        // unfiltered load is several times cheaper than a filtered sample on a software GPU.
        c = textureLoad(image, texel, 0).rgb;
        let label = textureLoad(labels, texel, 0).r;
        if label > 0u && label <= n_targets {
            c = mix(c, u.flicker.rgb * intensity(label - 1u), u.background.w);
        }
    }
    if u.gauge.y > 0.5 && inside(p, u.gauge_rect) {
        let level = u.gauge_rect.y + u.gauge_rect.w * (1.0 - u.gauge.x);
        let edge = p.x < u.gauge_rect.x + 2.0 || p.x > u.gauge_rect.x + u.gauge_rect.z - 2.0
            || p.y < u.gauge_rect.y + 2.0 || p.y > u.gauge_rect.y + u.gauge_rect.w - 2.0;
        if edge || p.y >= level {
            c = u.cursor_color.rgb;
        } else {
            c = u.background.rgb;
        }
    }
    if u.cursor.w > 0.5 {
        let d = distance(p, u.cursor.xy);
        let r = u.cursor.z;
        if d < r {
            // A disc with a dark rim, visible on any image.
            c = select(u.cursor_color.rgb, vec3<f32>(0.0), d > r * 0.7);
        }
    }
    if u.fix_color.w > 0.5 && (inside(p, u.fix_h) || inside(p, u.fix_v)) {
        c = u.fix_color.rgb;
    }
    return vec4<f32>(c, 1.0);
}
