// The simulator camera: Lambert-shaded primitives, in a second target the object id of the
// nearest surface per pixel (the ground-truth mask), and in a third its metric depth along the
// optical axis (what an RGB-D camera's depth image holds; computed from the world position, so it
// is linear and exact, not the non-linear depth buffer).

struct Globals {
    view_proj: mat4x4<f32>,
    // Direction the light travels (world), w unused.
    light_dir: vec4<f32>,
    // x: ambient fraction.
    ambient: vec4<f32>,
    // The camera's centre (world, m), w unused.
    eye: vec4<f32>,
    // The unit optical axis (world), w unused.
    forward: vec4<f32>,
};

struct Item {
    model: mat4x4<f32>,
    // Inverse transpose of the model's linear part (normals under non-uniform scale).
    normal: mat4x4<f32>,
    color: vec4<f32>,
    id: vec4<u32>,
};

@group(0) @binding(0) var<uniform> g: Globals;
@group(1) @binding(0) var<uniform> item: Item;

struct VsOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) normal: vec3<f32>,
    @location(1) world: vec3<f32>,
};

@vertex
fn vs_main(@location(0) position: vec3<f32>, @location(1) normal: vec3<f32>) -> VsOut {
    var out: VsOut;
    let world = item.model * vec4<f32>(position, 1.0);
    out.pos = g.view_proj * world;
    out.world = world.xyz;
    out.normal = (item.normal * vec4<f32>(normal, 0.0)).xyz;
    return out;
}

struct FsOut {
    @location(0) color: vec4<f32>,
    @location(1) id: u32,
    @location(2) depth_m: f32,
};

@fragment
fn fs_main(in: VsOut) -> FsOut {
    let n = normalize(in.normal);
    let lambert = max(dot(n, -g.light_dir.xyz), 0.0);
    let a = g.ambient.x;
    var out: FsOut;
    out.color = vec4<f32>(item.color.rgb * (a + (1.0 - a) * lambert), 1.0);
    out.id = item.id.x;
    out.depth_m = dot(in.world - g.eye.xyz, g.forward.xyz);
    return out;
}
