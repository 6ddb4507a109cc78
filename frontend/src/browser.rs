//! Small browser helpers: the clock, the console, `document.body.dataset`.

use wasm_bindgen::JsValue;

pub fn window() -> Option<web_sys::Window> {
    web_sys::window()
}

pub fn body() -> Option<web_sys::HtmlElement> {
    window()?.document()?.body()
}

/// `performance.now()` in whole µs: the client clock every report is stamped with.
pub fn now_us() -> i64 {
    window()
        .and_then(|w| w.performance())
        .map_or(0, |p| ms_to_us(p.now()))
}

/// A `DOMHighResTimeStamp` (ms, same origin as `performance.now()`) in whole µs.
pub fn ms_to_us(t_ms: f64) -> i64 {
    (t_ms * 1_000.0).round() as i64
}

/// Resolution of [`now_us`]: browsers coarsen `performance.now()` to 5 µs on a cross-origin
/// isolated page (the server sends COOP/COEP headers for that), to 100 µs otherwise.
pub fn clock_resolution_us() -> i64 {
    if cross_origin_isolated() { 5 } else { 100 }
}

/// Whether the page is cross-origin isolated.
pub fn cross_origin_isolated() -> bool {
    window()
        .and_then(|w| js_sys::Reflect::get(&w, &JsValue::from_str("crossOriginIsolated")).ok())
        .and_then(|v| v.as_bool())
        .unwrap_or(false)
}

/// Set `document.body.dataset[key] = value` (the hooks the e2e tests read).
pub fn set_body_data(key: &str, value: &str) {
    if let Some(body) = body()
        && body.dataset().set(key, value).is_err()
    {
        warn(&format!("could not set body data-{key}"));
    }
}

/// A uniform random number in [0, 1).
pub fn unit_random() -> f64 {
    js_sys::Math::random()
}

pub fn log(text: &str) {
    web_sys::console::log_1(&JsValue::from_str(&format!("[noir] {text}")));
}

pub fn warn(text: &str) {
    web_sys::console::warn_1(&JsValue::from_str(&format!("[noir] {text}")));
}

pub fn error(text: &str) {
    web_sys::console::error_1(&JsValue::from_str(&format!("[noir] {text}")));
}

/// A JS exception or value as text for the console.
pub fn describe(value: &JsValue) -> String {
    value.as_string().unwrap_or_else(|| format!("{value:?}"))
}

/// Listen to `event` on `target` for the rest of the page's life.
pub fn listen(
    target: &web_sys::EventTarget,
    event: &str,
    handler: impl FnMut(web_sys::Event) + 'static,
) {
    let closure = wasm_bindgen::closure::Closure::<dyn FnMut(web_sys::Event)>::new(handler);
    match target.add_event_listener_with_callback(
        event,
        wasm_bindgen::JsCast::unchecked_ref(closure.as_ref()),
    ) {
        // The listener is never removed, so the closure must outlive this call.
        Ok(()) => closure.forget(),
        Err(e) => warn(&format!("cannot listen to {event}: {}", describe(&e))),
    }
}

/// `performance.now()` in µs with its fraction, for measuring short spans.
pub fn now_us_f64() -> f64 {
    window()
        .and_then(|w| w.performance())
        .map_or(0.0, |p| p.now() * 1e3)
}

/// `window[key] = text`, for page scripts and probes to read.
pub fn set_window_value(key: &str, text: &str) {
    let Some(w) = window() else {
        return;
    };
    if js_sys::Reflect::set(&w, &JsValue::from_str(key), &JsValue::from_str(text)).is_err() {
        warn(&format!("could not set window.{key}"));
    }
}

/// Fetch an image (same origin) and let the browser decode it.
pub async fn fetch_image_bitmap(url: &str) -> Result<web_sys::ImageBitmap, String> {
    use wasm_bindgen::JsCast;
    use wasm_bindgen_futures::JsFuture;
    let w = window().ok_or("no window")?;
    let fail = |what: &str, e: JsValue| format!("{what} {url}: {}", describe(&e));
    let response: web_sys::Response = JsFuture::from(w.fetch_with_str(url))
        .await
        .map_err(|e| fail("cannot fetch", e))?
        .dyn_into()
        .map_err(|e| fail("not a response from", e))?;
    if !response.ok() {
        return Err(format!("{url}: HTTP {}", response.status()));
    }
    let blob: web_sys::Blob = JsFuture::from(response.blob().map_err(|e| fail("no body in", e))?)
        .await
        .map_err(|e| fail("cannot read", e))?
        .dyn_into()
        .map_err(|e| fail("not a blob from", e))?;
    let bitmap = w
        .create_image_bitmap_with_blob(&blob)
        .map_err(|e| fail("cannot decode", e))?;
    JsFuture::from(bitmap)
        .await
        .map_err(|e| fail("cannot decode", e))?
        .dyn_into()
        .map_err(|e| fail("not an image:", e))
}
