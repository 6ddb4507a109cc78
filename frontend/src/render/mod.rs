//! The stimulus renderer: wgpu on a `<canvas>`, WebGPU when the browser gives an adapter, else
//! WebGL2. It knows nothing of leptos, the websocket or the protocol: the page hands it a
//! [`scene::Scene`] and a size once per animation frame and it draws that frame.
//!
//! [`scene`] is pure (geometry in device pixels, colour maths, the uniform layout) and tested
//! natively; the GPU side is browser-only.

pub mod scene;

#[cfg(target_arch = "wasm32")]
mod gpu;

#[cfg(target_arch = "wasm32")]
pub use gpu::{Backend, FrameOutcome, RenderError, Renderer};
