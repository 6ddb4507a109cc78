//! NOIR browser pages: the participant's stimulus canvas and the experimenter's dashboard, one
//! leptos CSR app over one typed websocket client.
//!
//! Layers, lowest first: pure modules ([`backoff`], [`frames`], [`format`], [`route`],
//! [`state`], [`link`], [`present`], [`render::scene`]) compile and are tested natively; `ws` wraps
//! [`link::Link`] around a browser `WebSocket`; `render` draws with wgpu and knows nothing of
//! leptos; `pages` are the leptos components. Browser-only code is behind
//! `cfg(target_arch = "wasm32")`.

pub mod backoff;
pub mod format;
pub mod frames;
pub mod link;
pub mod present;
pub mod render;
pub mod route;
pub mod state;

#[cfg(target_arch = "wasm32")]
mod browser;
#[cfg(target_arch = "wasm32")]
pub mod pages;
#[cfg(target_arch = "wasm32")]
pub mod ws;

/// Entry point, run by wasm-bindgen when the module is instantiated: mount the page that
/// `window.location.pathname` names.
#[cfg(target_arch = "wasm32")]
#[wasm_bindgen::prelude::wasm_bindgen(start)]
pub fn start() {
    console_error_panic_hook::set_once();
    let pathname = browser::window()
        .and_then(|w| w.location().pathname().ok())
        .unwrap_or_default();
    match route::Page::from_pathname(&pathname) {
        Some(page) => {
            browser::set_body_data("page", page.dataset_value());
            match page {
                route::Page::Participant => {
                    leptos::mount::mount_to_body(pages::participant::ParticipantPage)
                }
                route::Page::Experimenter => {
                    leptos::mount::mount_to_body(pages::experimenter::ExperimenterPage)
                }
            }
        }
        None => {
            browser::warn(&format!(
                "no NOIR page at {pathname:?}; try / or /experimenter"
            ));
            leptos::mount::mount_to_body(pages::NotFound);
        }
    }
}
