//! The two pages. Each owns one [`crate::ws::WsClient`] and mirrors its state into the DOM hooks
//! the e2e tests read (`document.body.dataset`).

pub mod experimenter;
pub mod participant;

use leptos::prelude::*;

use crate::browser;
use crate::state::ConnectionStatus;
use crate::ws::WsClient;

/// Keep `body.dataset.connection` and `body.dataset.clientId` in step with the client.
fn mirror_connection(client: &WsClient) {
    let status = client.status();
    let client = client.clone();
    Effect::new(move |_| {
        let status = status.get();
        browser::set_body_data("connection", status.dataset_value());
        if let Some(id) = client.client_id() {
            browser::set_body_data("clientId", &id.to_string());
        }
    });
}

/// The connection indicator both pages show.
#[component]
fn ConnectionIndicator(status: ReadSignal<ConnectionStatus>) -> impl IntoView {
    view! {
        <div id="connection" data-state=move || status.get().dataset_value()>
            {move || status.get().label()}
        </div>
    }
}

/// Shown for any other path.
#[component]
pub fn NotFound() -> impl IntoView {
    view! {
        <main class="not-found">
            <h1>"NOIR"</h1>
            <p>"No page here. The participant page is at " <a href="/">"/"</a>
               ", the experimenter dashboard at " <code>"/experimenter#token=…"</code> "."</p>
        </main>
    }
}
