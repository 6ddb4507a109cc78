//! The wgpu side: adapter and surface on a canvas, one pipeline, one draw per frame: a
//! full-screen triangle whose fragment shader composes the whole frame (see
//! `shaders/stimulus.wgsl`). The scene image and its mask labels are textures replaced only
//! when the scene changes; per frame only the 256-byte uniform block is written.

use std::sync::Arc;

use wasm_bindgen::JsCast;
use web_sys::HtmlCanvasElement;

use super::scene::{self, Scene};

const STIMULUS_WGSL: &str = include_str!("shaders/stimulus.wgsl");

/// Which browser graphics API the renderer ended up on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    WebGpu,
    WebGl2,
}

impl Backend {
    /// `"webgpu"` or `"webgl2"`, as the protocol's `RendererInfo` and the DOM hooks spell it.
    pub fn name(self) -> &'static str {
        match self {
            Backend::WebGpu => "webgpu",
            Backend::WebGl2 => "webgl2",
        }
    }
}

/// Why the renderer could not start or draw.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("no {backend} adapter: {reason}")]
    NoAdapter {
        backend: &'static str,
        reason: String,
    },
    #[error("cannot create a {backend} surface on the canvas: {reason}")]
    Surface {
        backend: &'static str,
        reason: String,
    },
    #[error("cannot open the {backend} device: {reason}")]
    Device {
        backend: &'static str,
        reason: String,
    },
    #[error("the surface does not fit the adapter (no supported configuration)")]
    NoSurfaceConfig,
    #[error("cannot replace the canvas for the WebGL2 fallback: {reason}")]
    Canvas { reason: String },
    #[error("the surface reported a validation error")]
    Validation,
    #[error(
        "scene image is {image:?} px and has {n_labels} mask labels, but the scene says {expected:?}"
    )]
    SceneSize {
        image: (u32, u32),
        expected: (u32, u32),
        n_labels: usize,
    },
}

/// What happened to one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameOutcome {
    /// Drawn and handed to the compositor.
    Presented,
    /// Not drawn (surface busy, occluded or just reconfigured); try again next frame.
    Skipped,
}

/// Draws [`Scene`]s on one canvas.
#[derive(Debug)]
pub struct Renderer {
    backend: Backend,
    adapter_name: String,
    canvas: HtmlCanvasElement,
    surface: wgpu::Surface<'static>,
    device: wgpu::Device,
    queue: wgpu::Queue,
    config: wgpu::SurfaceConfiguration,
    max_dimension_px: u32,
    /// Pixel budget of the backing store: small on a software rasterizer.
    max_backing_px: f64,
    pipeline: wgpu::RenderPipeline,
    uniforms: wgpu::Buffer,
    bind_group_layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    image: wgpu::Texture,
    labels: wgpu::Texture,
    bind_group: wgpu::BindGroup,
    device_pixel_ratio: f64,
    /// Set by the device-lost callback. Once lost, nothing drawn reaches the screen, and the
    /// browser raises no error on use, so the page must check this and start over.
    lost: Arc<std::sync::Mutex<Option<String>>>,
}

impl Renderer {
    /// Start on `canvas`: WebGPU if the browser offers an adapter, else WebGL2. If WebGPU fails
    /// after taking the canvas, the canvas is replaced by a fresh copy (a canvas keeps its first
    /// context type) and WebGL2 is tried on that; [`Renderer::canvas`] is the one in use.
    pub async fn new(canvas: HtmlCanvasElement) -> Result<Renderer, RenderError> {
        if wgpu::util::is_browser_webgpu_supported().await {
            match Self::with_backend(canvas.clone(), Backend::WebGpu).await {
                Ok(renderer) => return Ok(renderer),
                Err(e) => {
                    crate::browser::warn(&format!(
                        "WebGPU unavailable, falling back to WebGL2: {e}"
                    ));
                    let fresh = replace_canvas(&canvas)?;
                    return Self::with_backend(fresh, Backend::WebGl2).await;
                }
            }
        }
        Self::with_backend(canvas, Backend::WebGl2).await
    }

    async fn with_backend(
        canvas: HtmlCanvasElement,
        backend: Backend,
    ) -> Result<Renderer, RenderError> {
        let name = backend.name();
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = match backend {
            Backend::WebGpu => wgpu::Backends::BROWSER_WEBGPU,
            Backend::WebGl2 => wgpu::Backends::GL,
        };
        let instance = wgpu::Instance::new(desc);
        let surface = instance
            .create_surface(wgpu::SurfaceTarget::Canvas(canvas.clone()))
            .map_err(|e| RenderError::Surface {
                backend: name,
                reason: e.to_string(),
            })?;
        let adapter = instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                compatible_surface: Some(&surface),
                ..Default::default()
            })
            .await
            .map_err(|e| RenderError::NoAdapter {
                backend: name,
                reason: e.to_string(),
            })?;
        let info = adapter.get_info();
        // Browsers may hide the adapter's identity (WebGPU's description is often empty).
        let adapter_name = [
            info.name.as_str(),
            info.driver.as_str(),
            info.driver_info.as_str(),
        ]
        .into_iter()
        .find(|s| !s.is_empty())
        .map_or_else(
            || match info.device_type {
                wgpu::DeviceType::Cpu => "unnamed software adapter".to_owned(),
                _ => "unnamed adapter".to_owned(),
            },
            str::to_owned,
        );
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("noir stimulus"),
                required_limits: wgpu::Limits::downlevel_webgl2_defaults()
                    .using_resolution(adapter.limits()),
                ..Default::default()
            })
            .await
            .map_err(|e| RenderError::Device {
                backend: name,
                reason: e.to_string(),
            })?;
        device.on_uncaptured_error(Arc::new(|e: wgpu::Error| {
            crate::browser::error(&format!("wgpu: {e}"));
        }));
        let lost = Arc::new(std::sync::Mutex::new(None));
        {
            // We never destroy the device ourselves, so any loss, even one the browser calls
            // "destroyed" (headless Chromium's software WebGPU does so right after creation),
            // means frames no longer reach the screen.
            let lost = Arc::clone(&lost);
            device.set_device_lost_callback(move |reason, message| {
                let what = format!("{reason:?}: {message}");
                crate::browser::error(&format!("graphics device lost ({what})"));
                if let Ok(mut slot) = lost.lock() {
                    *slot = Some(what);
                }
            });
        }

        let (width_px, height_px) = (canvas.width().max(1), canvas.height().max(1));
        let mut config = surface
            .get_default_config(&adapter, width_px, height_px)
            .ok_or(RenderError::NoSurfaceConfig)?;
        let caps = surface.get_capabilities(&adapter);
        // A plain UNORM target: colours are given in sRGB already, and on WebGL2 an sRGB target
        // costs wgpu an extra full-screen pass per frame to present.
        if let Some(format) = caps.formats.iter().copied().find(|f| !f.is_srgb()) {
            config.format = format;
        }
        if caps.alpha_modes.contains(&wgpu::CompositeAlphaMode::Opaque) {
            config.alpha_mode = wgpu::CompositeAlphaMode::Opaque;
        }
        config.present_mode = wgpu::PresentMode::Fifo;
        surface.configure(&device, &config);

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("stimulus.wgsl"),
            source: wgpu::ShaderSource::Wgsl(STIMULUS_WGSL.into()),
        });
        let texture_entry = |binding, sample_type| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Texture {
                sample_type,
                view_dimension: wgpu::TextureViewDimension::D2,
                multisampled: false,
            },
            count: None,
        };
        let bind_group_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("stimulus bindings"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                texture_entry(1, wgpu::TextureSampleType::Float { filterable: true }),
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
                texture_entry(3, wgpu::TextureSampleType::Uint),
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("stimulus"),
            bind_group_layouts: &[Some(&bind_group_layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("stimulus"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: config.format,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("stimulus uniforms"),
            size: scene::UNIFORM_BYTES as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("scene image"),
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        let image = image_texture(&device, 1, 1);
        let labels = label_texture(&device, 1, 1);
        queue.write_texture(
            labels.as_image_copy(),
            &[0],
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(1),
                rows_per_image: None,
            },
            labels.size(),
        );
        let bind_group = make_bind_group(
            &device,
            &bind_group_layout,
            &uniforms,
            &image,
            &sampler,
            &labels,
        );
        let max_dimension_px = device.limits().max_texture_dimension_2d;
        let software = info.device_type == wgpu::DeviceType::Cpu
            || ["swiftshader", "llvmpipe", "software"]
                .iter()
                .any(|k| adapter_name.to_lowercase().contains(k));
        let max_backing_px = if software {
            scene::SOFTWARE_MAX_BACKING_PX
        } else {
            scene::HARDWARE_MAX_BACKING_PX
        };
        crate::browser::log(&format!(
            "renderer up: {name} on {adapter_name:?}{}, surface format {:?}",
            if software {
                " (software: backing store capped)"
            } else {
                ""
            },
            config.format
        ));
        Ok(Renderer {
            backend,
            adapter_name,
            canvas,
            surface,
            device,
            queue,
            config,
            max_dimension_px,
            max_backing_px,
            pipeline,
            uniforms,
            bind_group_layout,
            sampler,
            image,
            labels,
            bind_group,
            device_pixel_ratio: 1.0,
            lost,
        })
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Why the device was lost, once it has been.
    pub fn device_lost(&self) -> Option<String> {
        self.lost.lock().ok().and_then(|slot| slot.clone())
    }

    /// A WebGL2 renderer on a fresh copy of this renderer's canvas, for when its device is lost.
    pub async fn replace_with_webgl2(&self) -> Result<Renderer, RenderError> {
        let fresh = replace_canvas(&self.canvas)?;
        Self::with_backend(fresh, Backend::WebGl2).await
    }

    /// The adapter's name as the browser reports it.
    pub fn adapter_name(&self) -> &str {
        &self.adapter_name
    }

    /// The canvas being drawn on (a replacement of the original after a WebGPU fallback).
    pub fn canvas(&self) -> &HtmlCanvasElement {
        &self.canvas
    }

    /// Backing size in device pixels.
    pub fn size_px(&self) -> (u32, u32) {
        (self.config.width, self.config.height)
    }

    pub fn device_pixel_ratio(&self) -> f64 {
        self.device_pixel_ratio
    }

    /// Follow the canvas's CSS size: backing store = CSS size × `device_pixel_ratio`, scaled
    /// down to the adapter's pixel budget ([`scene::SOFTWARE_MAX_BACKING_PX`] on a software
    /// rasterizer) and clamped to what the device supports;
    /// the browser scales the canvas up to its CSS size. Cheap when nothing changed.
    pub fn fit(&mut self, css_width: f64, css_height: f64, device_pixel_ratio: f64) {
        let ratio = scene::backing_ratio(
            css_width,
            css_height,
            device_pixel_ratio,
            self.max_backing_px,
        );
        let to_px = |css: f64| -> u32 {
            let px = (css * ratio).round();
            if px.is_finite() && px >= 1.0 {
                (px as u32).min(self.max_dimension_px)
            } else {
                1
            }
        };
        let (width_px, height_px) = (to_px(css_width), to_px(css_height));
        self.device_pixel_ratio = ratio;
        if (width_px, height_px) == (self.config.width, self.config.height) {
            return;
        }
        self.canvas.set_width(width_px);
        self.canvas.set_height(height_px);
        self.config.width = width_px;
        self.config.height = height_px;
        self.surface.configure(&self.device, &self.config);
    }

    /// Replace the scene image (decoded by the browser) and its mask labels (row-major, one
    /// byte per image pixel: 0 outside every mask, k + 1 inside target k's mask).
    pub fn set_scene(
        &mut self,
        bitmap: web_sys::ImageBitmap,
        labels: &[u8],
        width_px: u32,
        height_px: u32,
    ) -> Result<(), RenderError> {
        let expected = width_px as usize * height_px as usize;
        if labels.len() != expected || bitmap.width() != width_px || bitmap.height() != height_px {
            return Err(RenderError::SceneSize {
                image: (bitmap.width(), bitmap.height()),
                expected: (width_px, height_px),
                n_labels: labels.len(),
            });
        }
        let image = image_texture(&self.device, width_px, height_px);
        self.queue.copy_external_image_to_texture(
            &wgpu::CopyExternalImageSourceInfo {
                source: wgpu::ExternalImageSource::ImageBitmap(bitmap),
                origin: wgpu::Origin2d::ZERO,
                flip_y: false,
            },
            wgpu::CopyExternalImageDestInfo {
                texture: &image,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
                color_space: wgpu::PredefinedColorSpace::Srgb,
                premultiplied_alpha: false,
            },
            image.size(),
        );
        let label_tex = label_texture(&self.device, width_px, height_px);
        self.queue.write_texture(
            label_tex.as_image_copy(),
            labels,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(width_px),
                rows_per_image: None,
            },
            label_tex.size(),
        );
        self.bind_group = make_bind_group(
            &self.device,
            &self.bind_group_layout,
            &self.uniforms,
            &image,
            &self.sampler,
            &label_tex,
        );
        self.image = image;
        self.labels = label_tex;
        Ok(())
    }

    /// Draw one frame of `scene`.
    pub fn render(&mut self, scene: &Scene<'_>) -> Result<FrameOutcome, RenderError> {
        let frame = match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(frame)
            | wgpu::CurrentSurfaceTexture::Suboptimal(frame) => frame,
            wgpu::CurrentSurfaceTexture::Timeout | wgpu::CurrentSurfaceTexture::Occluded => {
                return Ok(FrameOutcome::Skipped);
            }
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                self.surface.configure(&self.device, &self.config);
                return Ok(FrameOutcome::Skipped);
            }
            wgpu::CurrentSurfaceTexture::Validation => return Err(RenderError::Validation),
        };
        let target_is_srgb = self.config.format.is_srgb();
        let view = frame
            .texture
            .create_view(&wgpu::TextureViewDescriptor::default());
        let (width_px, height_px) = (self.config.width, self.config.height);
        let bytes = scene::uniform_bytes(
            scene,
            width_px,
            height_px,
            self.device_pixel_ratio,
            target_is_srgb,
        );
        self.queue.write_buffer(&self.uniforms, 0, &bytes);
        let [r, g, b] = scene.background.for_target(target_is_srgb);
        let clear = wgpu::Color { r, g, b, a: 1.0 };
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("stimulus"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(clear),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            // A plain background is the clear colour alone: no fragment work at all.
            if !scene.is_plain() {
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &self.bind_group, &[]);
                // Only the pixels that can differ from the background are shaded.
                let [x, y, w, h] =
                    scene::drawn_rect(scene, width_px, height_px, self.device_pixel_ratio);
                if w > 0 && h > 0 {
                    pass.set_scissor_rect(x, y, w, h);
                    pass.draw(0..3, 0..1);
                }
            }
        }
        self.queue.submit([encoder.finish()]);
        self.queue.present(frame);
        Ok(FrameOutcome::Presented)
    }
}

fn image_texture(device: &wgpu::Device, width_px: u32, height_px: u32) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some("scene image"),
        size: wgpu::Extent3d {
            width: width_px,
            height: height_px,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        // Sampled as stored: the image's sRGB values, blended in that space like CSS does.
        format: wgpu::TextureFormat::Rgba8Unorm,
        // copyExternalImageToTexture needs RENDER_ATTACHMENT on its destination.
        usage: wgpu::TextureUsages::TEXTURE_BINDING
            | wgpu::TextureUsages::COPY_DST
            | wgpu::TextureUsages::RENDER_ATTACHMENT,
        view_formats: &[],
    })
}

fn label_texture(device: &wgpu::Device, width_px: u32, height_px: u32) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some("mask labels"),
        size: wgpu::Extent3d {
            width: width_px,
            height: height_px,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::R8Uint,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    })
}

fn make_bind_group(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    uniforms: &wgpu::Buffer,
    image: &wgpu::Texture,
    sampler: &wgpu::Sampler,
    labels: &wgpu::Texture,
) -> wgpu::BindGroup {
    let image_view = image.create_view(&wgpu::TextureViewDescriptor::default());
    let label_view = labels.create_view(&wgpu::TextureViewDescriptor::default());
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("stimulus bindings"),
        layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: uniforms.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::TextureView(&image_view),
            },
            wgpu::BindGroupEntry {
                binding: 2,
                resource: wgpu::BindingResource::Sampler(sampler),
            },
            wgpu::BindGroupEntry {
                binding: 3,
                resource: wgpu::BindingResource::TextureView(&label_view),
            },
        ],
    })
}

/// Put a fresh copy of `canvas` (same id, classes, style) in its place and return it.
fn replace_canvas(canvas: &HtmlCanvasElement) -> Result<HtmlCanvasElement, RenderError> {
    let fail = |e: wasm_bindgen::JsValue| RenderError::Canvas {
        reason: crate::browser::describe(&e),
    };
    let fresh = canvas
        .clone_node()
        .map_err(fail)?
        .dyn_into::<HtmlCanvasElement>()
        .map_err(|_| RenderError::Canvas {
            reason: "clone is not a canvas".into(),
        })?;
    canvas.replace_with_with_node_1(&fresh).map_err(fail)?;
    Ok(fresh)
}
