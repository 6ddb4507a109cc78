//! The simulator's camera: renders the workspace from a fixed viewpoint into an RGB image and,
//! in the same pass, a per-pixel object id (the ground-truth mask of every object) and a metric
//! depth image (what an RGB-D camera gives). [`View::intrinsics`] and [`View::camera_to_world`]
//! are its CameraInfo and extrinsics, so a consumer of a frame can do what a ROS camera consumer
//! does (`crate::perception::tabletop` does).
//!
//! Native wgpu (Vulkan). A machine without a GPU uses a software adapter: Mesa's lavapipe, which
//! `scripts/setup` installs. The scene is a list of shaded items (a unit primitive or a
//! triangle mesh, a pose, a scale, a colour, a mask id); a robot or simulator turns its state
//! into that list, so the camera knows nothing of physics.

pub mod mesh;
pub mod robot_view;

use std::collections::HashMap;
use std::sync::Arc;

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion,
    Vector3,
};
use thiserror::Error;

use crate::perception::geometry::Intrinsics;
use crate::stimulus::scene::{RawObject, RawScene};
use mesh::{TriMesh, VERTEX_FLOATS};

const SHADER: &str = include_str!("camera.wgsl");

/// Most items one frame draws (one uniform slot each).
pub const MAX_ITEMS: usize = 512;

/// Bytes per item uniform slot: the struct is 160 bytes, slots are 256-aligned.
const ITEM_STRIDE: u64 = 256;

/// What an item is drawn with.
#[derive(Debug, Clone)]
pub enum Shape {
    /// A box with these half extents, m.
    Box {
        half_extents_m: [f32; 3],
    },
    /// A cylinder along its local z.
    Cylinder {
        radius_m: f32,
        half_height_m: f32,
    },
    Sphere {
        radius_m: f32,
    },
    /// A triangle mesh in its own frame (m), scaled by `scale`; `key` names it for the GPU cache.
    Mesh {
        key: String,
        mesh: Arc<TriMesh>,
        scale: [f32; 3],
    },
}

/// One thing in view.
#[derive(Debug, Clone)]
pub struct Item {
    pub shape: Shape,
    /// World position, m.
    pub translation_m: [f32; 3],
    /// World orientation as a unit quaternion (x, y, z, w).
    pub rotation_xyzw: [f32; 4],
    /// Linear RGB in [0, 1] (written to the image as is).
    pub color_rgb: [f32; 3],
    /// The object's mask id: 0 for the background and anything not selectable.
    pub mask_id: u32,
}

/// Where the camera is and what it sees.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    pub eye_m: [f32; 3],
    pub target_m: [f32; 3],
    pub up: [f32; 3],
    pub fov_y_rad: f32,
    pub near_m: f32,
    pub far_m: f32,
}

impl Default for View {
    /// Looking down at a table top in front of the robot, from the participant's side.
    fn default() -> Self {
        Self {
            eye_m: [1.35, 0.0, 1.05],
            target_m: [0.45, 0.0, 0.25],
            up: [0.0, 0.0, 1.0],
            fov_y_rad: 50f32.to_radians(),
            near_m: 0.05,
            far_m: 10.0,
        }
    }
}

/// A scene to render.
#[derive(Debug, Clone)]
pub struct CameraScene {
    pub view: View,
    /// Direction the light travels, world frame.
    pub light_dir: [f32; 3],
    /// Fraction of light that is ambient, [0, 1].
    pub ambient: f32,
    pub background_rgb: [f32; 3],
    pub items: Vec<Item>,
}

/// A rendered frame.
#[derive(Debug, Clone)]
pub struct CameraFrame {
    pub width_px: u32,
    pub height_px: u32,
    /// `width_px * height_px * 3` bytes, row-major RGB.
    pub rgb: Vec<u8>,
    /// `width_px * height_px` mask ids, row-major (0: background).
    pub ids: Vec<u32>,
    /// `width_px * height_px` depths, row-major, m: the distance of the nearest surface along the
    /// optical axis (z in the camera's optical frame, as in a ROS `32FC1` depth image), exact.
    /// NaN where nothing was drawn (the background, or beyond the view's far plane).
    pub depth_m: Vec<f32>,
}

impl PartialEq for CameraFrame {
    // Bit for bit: a missing depth (NaN) equals itself, so one scene rendered twice is equal.
    fn eq(&self, other: &Self) -> bool {
        self.width_px == other.width_px
            && self.height_px == other.height_px
            && self.rgb == other.rgb
            && self.ids == other.ids
            && self.depth_m.len() == other.depth_m.len()
            && self
                .depth_m
                .iter()
                .zip(&other.depth_m)
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

impl CameraFrame {
    /// The frame as a scene for the participant page: one object per `(mask_id, object_id,
    /// label)`, its mask the pixels with that id. Objects out of view get an empty mask.
    pub fn to_raw_scene(&self, objects: &[(u32, String, String)]) -> RawScene {
        RawScene {
            width_px: self.width_px,
            height_px: self.height_px,
            rgb: self.rgb.clone(),
            objects: objects
                .iter()
                .map(|(id, object_id, label)| RawObject {
                    object_id: object_id.clone(),
                    label: label.clone(),
                    inside: self.ids.iter().map(|v| v == id).collect(),
                })
                .collect(),
        }
    }

    /// Pixels of each mask id, for checks and logs.
    pub fn area_px(&self, mask_id: u32) -> usize {
        self.ids.iter().filter(|&&v| v == mask_id).count()
    }
}

/// Why the camera cannot start or render.
#[derive(Debug, Error)]
pub enum CameraError {
    #[error(
        "no Vulkan adapter (install a GPU driver or Mesa's lavapipe: scripts/setup installs \
         mesa-vulkan-drivers): {reason}"
    )]
    NoAdapter { reason: String },
    #[error("cannot open the {adapter} device: {reason}")]
    Device { adapter: String, reason: String },
    #[error("{n_items} items in one frame; the camera draws at most {MAX_ITEMS}")]
    TooManyItems { n_items: usize },
    #[error("item {index} has a non-finite pose, scale or colour")]
    BadItem { index: usize },
    #[error("reading the frame back failed: {reason}")]
    Readback { reason: String },
    #[error("image size {width_px}×{height_px} is not supported (1..=4096 px per side)")]
    BadSize { width_px: u32, height_px: u32 },
}

/// Mesh on the GPU.
#[derive(Debug)]
struct GpuMesh {
    buffer: wgpu::Buffer,
    n_vertices: u32,
}

/// The camera's GPU state; create once, render many.
#[derive(Debug)]
pub struct Camera {
    width_px: u32,
    height_px: u32,
    adapter_name: String,
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::RenderPipeline,
    globals: wgpu::Buffer,
    globals_group: wgpu::BindGroup,
    items: wgpu::Buffer,
    items_group: wgpu::BindGroup,
    color: wgpu::Texture,
    ids: wgpu::Texture,
    depth_m: wgpu::Texture,
    depth: wgpu::Texture,
    readback: wgpu::Buffer,
    meshes: HashMap<String, GpuMesh>,
}

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const ID_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
const DEPTH_M_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Colour targets read back: RGB, ids, depth in metres.
const N_PLANES: u64 = 3;

impl Camera {
    /// Open a Vulkan adapter (a software one is fine) and prepare `width_px` × `height_px`.
    pub fn new(width_px: u32, height_px: u32) -> Result<Camera, CameraError> {
        if !(1..=4096).contains(&width_px) || !(1..=4096).contains(&height_px) {
            return Err(CameraError::BadSize {
                width_px,
                height_px,
            });
        }
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN;
        let instance = wgpu::Instance::new(desc);
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            compatible_surface: None,
            force_fallback_adapter: false,
            ..Default::default()
        }))
        .map_err(|e| CameraError::NoAdapter {
            reason: e.to_string(),
        })?;
        let adapter_name = adapter.get_info().name;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("noir camera"),
            ..Default::default()
        }))
        .map_err(|e| CameraError::Device {
            adapter: adapter_name.clone(),
            reason: e.to_string(),
        })?;

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("camera.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let uniform_layout = |dynamic: bool, size: u64| {
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: None,
                entries: &[wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: dynamic,
                        min_binding_size: wgpu::BufferSize::new(size),
                    },
                    count: None,
                }],
            })
        };
        let globals_layout = uniform_layout(false, GLOBALS_BYTES as u64);
        let items_layout = uniform_layout(true, ITEM_BYTES as u64);
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("camera"),
            bind_group_layouts: &[Some(&globals_layout), Some(&items_layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("camera"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: (VERTEX_FLOATS * 4) as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
                })],
            },
            // No culling: meshes from URDFs and hand-made primitives need not agree on winding.
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: wgpu::StencilState::default(),
                bias: wgpu::DepthBiasState::default(),
            }),
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[
                    Some(wgpu::ColorTargetState {
                        format: COLOR_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    }),
                    Some(wgpu::ColorTargetState {
                        format: ID_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    }),
                    Some(wgpu::ColorTargetState {
                        format: DEPTH_M_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    }),
                ],
            }),
            multiview_mask: None,
            cache: None,
        });
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera globals"),
            size: GLOBALS_BYTES as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let items = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera items"),
            size: ITEM_STRIDE * MAX_ITEMS as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let globals_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &globals_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: globals.as_entire_binding(),
            }],
        });
        let items_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &items_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &items,
                    offset: 0,
                    size: wgpu::BufferSize::new(ITEM_BYTES as u64),
                }),
            }],
        });
        let target = |format, label| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width: width_px,
                    height: height_px,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            })
        };
        let color = target(COLOR_FORMAT, "camera colour");
        let ids = target(ID_FORMAT, "camera ids");
        let depth_m = target(DEPTH_M_FORMAT, "camera depth m");
        let depth = target(DEPTH_FORMAT, "camera depth");
        // Every target is 4 bytes per pixel; rows padded to wgpu's 256-byte copy alignment.
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera readback"),
            size: N_PLANES * padded_row_bytes(width_px) * u64::from(height_px),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        tracing::info!("camera {width_px}x{height_px} on {adapter_name:?}");
        Ok(Camera {
            width_px,
            height_px,
            adapter_name,
            device,
            queue,
            pipeline,
            globals,
            globals_group,
            items,
            items_group,
            color,
            ids,
            depth_m,
            depth,
            readback,
            meshes: HashMap::new(),
        })
    }

    /// The adapter's name ("llvmpipe (LLVM 15.0.6, 256 bits)" for lavapipe).
    pub fn adapter_name(&self) -> &str {
        &self.adapter_name
    }

    /// Render `scene` and read the image and the id buffer back.
    pub fn render(&mut self, scene: &CameraScene) -> Result<CameraFrame, CameraError> {
        if scene.items.len() > MAX_ITEMS {
            return Err(CameraError::TooManyItems {
                n_items: scene.items.len(),
            });
        }
        let aspect = self.width_px as f32 / self.height_px as f32;
        self.queue
            .write_buffer(&self.globals, 0, &globals_bytes(scene, aspect));
        let mut item_bytes = vec![0u8; ITEM_STRIDE as usize * scene.items.len()];
        let mut draws = Vec::with_capacity(scene.items.len());
        for (index, item) in scene.items.iter().enumerate() {
            let (key, scale) = self.mesh_for(&item.shape);
            let bytes = item_uniform(item, scale).ok_or(CameraError::BadItem { index })?;
            let at = index * ITEM_STRIDE as usize;
            item_bytes[at..at + ITEM_BYTES].copy_from_slice(&bytes);
            draws.push((key, (index as u64 * ITEM_STRIDE) as u32));
        }
        if !item_bytes.is_empty() {
            self.queue.write_buffer(&self.items, 0, &item_bytes);
        }
        let color_view = self.color.create_view(&Default::default());
        let ids_view = self.ids.create_view(&Default::default());
        let depth_m_view = self.depth_m.create_view(&Default::default());
        let depth_view = self.depth.create_view(&Default::default());
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("camera frame"),
            });
        {
            let [r, g, b] = scene.background_rgb.map(f64::from);
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("camera"),
                color_attachments: &[
                    Some(wgpu::RenderPassColorAttachment {
                        view: &color_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color { r, g, b, a: 1.0 }),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                    Some(wgpu::RenderPassColorAttachment {
                        view: &ids_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                    // Cleared to 0 (no surface: nothing drawn is in front of the near plane);
                    // read back as NaN.
                    Some(wgpu::RenderPassColorAttachment {
                        view: &depth_m_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                            store: wgpu::StoreOp::Store,
                        },
                    }),
                ],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.globals_group, &[]);
            for (key, offset) in &draws {
                if let Some(mesh) = self.meshes.get(key) {
                    pass.set_bind_group(1, &self.items_group, &[*offset]);
                    pass.set_vertex_buffer(0, mesh.buffer.slice(..));
                    pass.draw(0..mesh.n_vertices, 0..1);
                }
            }
        }
        let row = padded_row_bytes(self.width_px);
        let plane = row * u64::from(self.height_px);
        for (texture, offset) in [
            (&self.color, 0),
            (&self.ids, plane),
            (&self.depth_m, 2 * plane),
        ] {
            encoder.copy_texture_to_buffer(
                texture.as_image_copy(),
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset,
                        bytes_per_row: Some(row as u32),
                        rows_per_image: Some(self.height_px),
                    },
                },
                texture.size(),
            );
        }
        self.queue.submit([encoder.finish()]);
        self.read_back(row, plane)
    }

    fn read_back(&self, row: u64, plane: u64) -> Result<CameraFrame, CameraError> {
        let slice = self.readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            // The receiver outlives this callback: poll below waits for it.
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: Some(std::time::Duration::from_secs(10)),
            })
            .map_err(|e| CameraError::Readback {
                reason: e.to_string(),
            })?;
        rx.recv()
            .map_err(|e| CameraError::Readback {
                reason: e.to_string(),
            })?
            .map_err(|e| CameraError::Readback {
                reason: e.to_string(),
            })?;
        let (w, h) = (self.width_px as usize, self.height_px as usize);
        let mut rgb = Vec::with_capacity(w * h * 3);
        let mut ids = Vec::with_capacity(w * h);
        let mut depth_m = Vec::with_capacity(w * h);
        {
            let data = slice
                .get_mapped_range()
                .map_err(|e| CameraError::Readback {
                    reason: e.to_string(),
                })?;
            for y in 0..h {
                let start = y * row as usize;
                for px in data[start..start + 4 * w].chunks_exact(4) {
                    rgb.extend_from_slice(&px[..3]);
                }
                let start = plane as usize + y * row as usize;
                for px in data[start..start + 4 * w].chunks_exact(4) {
                    ids.push(u32::from_le_bytes([px[0], px[1], px[2], px[3]]));
                }
                let start = 2 * plane as usize + y * row as usize;
                for px in data[start..start + 4 * w].chunks_exact(4) {
                    let z = f32::from_le_bytes([px[0], px[1], px[2], px[3]]);
                    depth_m.push(if z > 0.0 { z } else { f32::NAN });
                }
            }
        }
        self.readback.unmap();
        Ok(CameraFrame {
            width_px: self.width_px,
            height_px: self.height_px,
            rgb,
            ids,
            depth_m,
        })
    }

    /// The GPU mesh for a shape (uploaded on first use) and the scale to draw it with.
    fn mesh_for(&mut self, shape: &Shape) -> (String, [f32; 3]) {
        let (key, scale) = match shape {
            Shape::Box { half_extents_m } => ("box".to_owned(), *half_extents_m),
            Shape::Cylinder {
                radius_m,
                half_height_m,
            } => (
                "cylinder".to_owned(),
                [*radius_m, *radius_m, *half_height_m],
            ),
            Shape::Sphere { radius_m } => ("sphere".to_owned(), [*radius_m; 3]),
            Shape::Mesh { key, scale, .. } => (format!("mesh:{key}"), *scale),
        };
        if !self.meshes.contains_key(&key) {
            let unit;
            let mesh = match shape {
                Shape::Box { .. } => {
                    unit = TriMesh::unit_box();
                    &unit
                }
                Shape::Cylinder { .. } => {
                    unit = TriMesh::unit_cylinder(32);
                    &unit
                }
                Shape::Sphere { .. } => {
                    unit = TriMesh::unit_sphere(16, 32);
                    &unit
                }
                Shape::Mesh { mesh, .. } => mesh.as_ref(),
            };
            let bytes: Vec<u8> = mesh.vertices.iter().flat_map(|v| v.to_le_bytes()).collect();
            let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("camera mesh"),
                size: (bytes.len() as u64).max(4),
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.queue.write_buffer(&buffer, 0, &bytes);
            let n_vertices = mesh.n_vertices();
            self.meshes
                .insert(key.clone(), GpuMesh { buffer, n_vertices });
        }
        (key, scale)
    }
}

fn padded_row_bytes(width_px: u32) -> u64 {
    let align = u64::from(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
    (u64::from(width_px) * 4).div_ceil(align) * align
}

const GLOBALS_BYTES: usize = 128;
const ITEM_BYTES: usize = 160;

impl View {
    /// The pinhole intrinsics of an image `width_px` × `height_px` from this view (what a
    /// `sensor_msgs/CameraInfo` K holds): square pixels, the principal point at the image centre,
    /// pixel centres at integer coordinates as in OpenCV and ROS.
    pub fn intrinsics(&self, width_px: u32, height_px: u32) -> Intrinsics {
        let f_px = f64::from(height_px) / 2.0 / (f64::from(self.fov_y_rad) / 2.0).tan();
        Intrinsics {
            fx_px: f_px,
            fy_px: f_px,
            cx_px: (f64::from(width_px) - 1.0) / 2.0,
            cy_px: (f64::from(height_px) - 1.0) / 2.0,
        }
    }

    /// The camera's optical frame (x right, y down, z along the view: ROS's `*_optical_frame`)
    /// in the world frame: maps a point in the optical frame to the world. The Franka's base is
    /// the world's origin, so for it this is camera-to-base. `None` when the view has no
    /// direction (eye at the target, or `up` along the view).
    pub fn camera_to_world(&self) -> Option<Isometry3<f64>> {
        let f = |v: [f32; 3]| Vector3::from(v.map(f64::from));
        let (eye, target, up) = (f(self.eye_m), f(self.target_m), f(self.up));
        let z = (target - eye).try_normalize(1e-12)?;
        let x = z.cross(&up).try_normalize(1e-12)?;
        let y = z.cross(&x);
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        Some(Isometry3::from_parts(
            Translation3::from(eye),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ))
    }

    /// Where world point `p_m` appears in the image, as fractions of its width and height from
    /// the top-left corner; `None` behind the camera.
    pub fn project(&self, aspect: f32, p_m: [f64; 3]) -> Option<[f64; 2]> {
        let clip = view_proj(self, aspect)
            * nalgebra::Vector4::new(p_m[0] as f32, p_m[1] as f32, p_m[2] as f32, 1.0);
        if clip.w <= 0.0 {
            return None;
        }
        let (x, y) = (clip.x / clip.w, clip.y / clip.w);
        Some([f64::from(x + 1.0) * 0.5, f64::from(1.0 - y) * 0.5])
    }

    /// The world point at height `z_m` seen at image fractions `frac` (the inverse of
    /// [`View::project`] on a horizontal plane); `None` when that ray never reaches the plane.
    pub fn unproject_at_height(&self, aspect: f32, frac: [f64; 2], z_m: f64) -> Option<[f64; 3]> {
        let inv = view_proj(self, aspect).try_inverse()?;
        let ndc_x = (frac[0] * 2.0 - 1.0) as f32;
        let ndc_y = (1.0 - frac[1] * 2.0) as f32;
        let point = |depth: f32| {
            let h = inv * nalgebra::Vector4::new(ndc_x, ndc_y, depth, 1.0);
            Vector3::new(
                f64::from(h.x / h.w),
                f64::from(h.y / h.w),
                f64::from(h.z / h.w),
            )
        };
        let (a, b) = (point(0.0), point(1.0));
        let dz = b.z - a.z;
        if dz.abs() < 1e-12 {
            return None;
        }
        let t = (z_m - a.z) / dz;
        if t < 0.0 {
            return None;
        }
        let p = a + (b - a) * t;
        Some([p.x, p.y, z_m])
    }
}

fn view_proj(view: &View, aspect: f32) -> Matrix4<f32> {
    let eye = Point3::from(view.eye_m);
    let target = Point3::from(view.target_m);
    let look = Matrix4::look_at_rh(&eye, &target, &Vector3::from(view.up));
    // nalgebra's projection maps depth to [-1, 1]; wgpu wants [0, 1].
    let proj = Matrix4::new_perspective(aspect, view.fov_y_rad, view.near_m, view.far_m);
    #[rustfmt::skip]
    let depth_01 = Matrix4::new(
        1.0, 0.0, 0.0, 0.0,
        0.0, 1.0, 0.0, 0.0,
        0.0, 0.0, 0.5, 0.5,
        0.0, 0.0, 0.0, 1.0,
    );
    depth_01 * proj * look
}

fn globals_bytes(scene: &CameraScene, aspect: f32) -> [u8; GLOBALS_BYTES] {
    let mut v = [0f32; GLOBALS_BYTES / 4];
    v[..16].copy_from_slice(view_proj(&scene.view, aspect).as_slice());
    let l = Vector3::from(scene.light_dir);
    let l = if l.norm() > 0.0 {
        l.normalize()
    } else {
        Vector3::new(0.0, 0.0, -1.0)
    };
    v[16..19].copy_from_slice(l.as_slice());
    v[20] = scene.ambient.clamp(0.0, 1.0);
    v[24..27].copy_from_slice(&scene.view.eye_m);
    let forward = Vector3::from(scene.view.target_m) - Vector3::from(scene.view.eye_m);
    let forward = forward.try_normalize(1e-12).unwrap_or(Vector3::z());
    v[28..31].copy_from_slice(forward.as_slice());
    let mut bytes = [0u8; GLOBALS_BYTES];
    for (chunk, x) in bytes.chunks_exact_mut(4).zip(v) {
        chunk.copy_from_slice(&x.to_le_bytes());
    }
    bytes
}

/// The item's uniform block, or `None` when something in it is not finite.
fn item_uniform(item: &Item, scale: [f32; 3]) -> Option<[u8; ITEM_BYTES]> {
    let [x, y, z, w] = item.rotation_xyzw;
    let finite = item
        .translation_m
        .iter()
        .chain(&item.rotation_xyzw)
        .chain(&scale)
        .chain(&item.color_rgb)
        .all(|v| v.is_finite());
    if !finite || scale.contains(&0.0) {
        return None;
    }
    let rotation = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    let model = Matrix4::new_translation(&Vector3::from(item.translation_m))
        * rotation.to_homogeneous()
        * Matrix4::new_nonuniform_scaling(&Vector3::from(scale));
    if !model.iter().all(|v| v.is_finite()) {
        return None; // e.g. a zero quaternion
    }
    let normal = model.fixed_view::<3, 3>(0, 0).try_inverse()?.transpose();
    let mut v = [0f32; 36];
    v[..16].copy_from_slice(model.as_slice());
    let mut n4 = Matrix4::identity();
    n4.fixed_view_mut::<3, 3>(0, 0).copy_from(&normal);
    v[16..32].copy_from_slice(n4.as_slice());
    v[32..35].copy_from_slice(&item.color_rgb);
    v[35] = 1.0;
    let mut bytes = [0u8; ITEM_BYTES];
    for (chunk, x) in bytes[..144].chunks_exact_mut(4).zip(v) {
        chunk.copy_from_slice(&x.to_le_bytes());
    }
    bytes[144..148].copy_from_slice(&item.mask_id.to_le_bytes());
    Some(bytes)
}
