//! The session panels: stage with its countdown, proposal, skills, goal atoms, calibration; the
//! decoders' bars; the mirror of the participant's screen over the camera view; the session
//! controls. Text and numbers come from [`crate::format::dashboard`].

use leptos::prelude::*;
use noir_protocol::ControlCommand;
use noir_protocol::session::{DecisionView, SessionStatus};
use noir_protocol::stimulus::Screen;

use crate::format;
use crate::format::dashboard::{self, Mirror};

type Status = RwSignal<Option<SessionStatus>>;

/// Sends one control command (the page's websocket client is not `Send`, hence local storage).
pub type SendControl = StoredValue<Box<dyn Fn(ControlCommand)>, LocalStorage>;

fn run(send: SendControl, command: ControlCommand) {
    send.with_value(|f| f(command));
}
type Now = RwSignal<Option<i64>>;

fn text_of(status: Status, f: fn(&SessionStatus) -> String) -> impl Fn() -> String + Copy {
    move || status.with(|s| s.as_ref().map_or_else(|| format::UNKNOWN.to_owned(), f))
}

/// Stage, countdown, detail, proposal, skills, goal atoms, calibration numbers.
pub fn session_panel(status: Status, now_server_us: Now) -> impl IntoView {
    let ends = move || status.with(|s| s.as_ref().and_then(|s| s.ends_server_us));
    view! {
        <section
            class="panel session"
            id="session"
            data-stage=move || status.with(|s| s.as_ref().map(|s| s.stage.clone()).unwrap_or_default())
        >
            <h2>"Session"</h2>
            <dl class="facts">
                <dt>"task"</dt>
                <dd id="session-task">{text_of(status, |s| s.task.clone())}</dd>
                <dt>"stage"</dt>
                <dd>
                    <span id="session-stage" class="stage">{text_of(status, |s| s.stage.clone())}</span>
                    " "
                    <span
                        id="countdown"
                        title="time left in this window (server clock)"
                        data-left-ms=move || {
                            dashboard::countdown_left_ms(ends(), now_server_us.get())
                                .map(|ms| ms.to_string())
                                .unwrap_or_default()
                        }
                    >
                        {move || dashboard::countdown(ends(), now_server_us.get())}
                    </span>
                </dd>
                <dt>"detail"</dt>
                <dd id="session-detail">{text_of(status, |s| s.detail.clone())}</dd>
                <dt>"proposal"</dt>
                <dd id="session-proposal" class="proposal">
                    {text_of(status, |s| s.proposal.clone().unwrap_or_else(|| "none waiting".into()))}
                </dd>
                <dt>"calibration"</dt>
                <dd id="calibration">
                    "MI CV accuracy "
                    <span id="mi-cv-accuracy">
                        {move || status.with(|s| dashboard::percent(s.as_ref().and_then(|s| s.mi_cv_accuracy)))}
                    </span>
                    ", 2-class MI "
                    <span id="mi2-cv-accuracy">
                        {move || status.with(|s| dashboard::percent(s.as_ref().and_then(|s| s.mi2_cv_accuracy)))}
                    </span>
                    ", EMG margin "
                    <span id="emg-margin">
                        {move || status.with(|s| dashboard::ratio(s.as_ref().and_then(|s| s.emg_margin)))}
                    </span>
                    ", SSVEP "
                    <span id="ssvep-cv-accuracy">
                        {move || status.with(|s| dashboard::percent(s.as_ref().and_then(|s| s.ssvep_cv_accuracy)))}
                    </span>
                </dd>
            </dl>
            <h3>"Skills"</h3>
            <ol id="skills">
                {move || {
                    status.with(|s| {
                        s.as_ref()
                            .map(|s| s.skills.iter().map(|k| view! { <li class="skill">{k.clone()}</li> }).collect_view())
                    })
                }}
            </ol>
            <h3>"Goal"</h3>
            <ul id="goal-atoms">
                {move || {
                    status.with(|s| {
                        s.as_ref().map(|s| {
                            s.goal_atoms
                                .iter()
                                .map(|a| {
                                    let (class, mark, words) = if a.holds {
                                        ("atom holds", "✓", "holds")
                                    } else {
                                        ("atom open", "✗", "does not hold")
                                    };
                                    view! {
                                        <li class=class data-holds=a.holds.to_string() title=words>
                                            <span class="mark" aria-label=words>{mark}</span>
                                            " "
                                            <code>{a.atom.clone()}</code>
                                        </li>
                                    }
                                })
                                .collect_view()
                        })
                    })
                }}
            </ul>
        </section>
    }
}

/// Every decoder output of the status as bars, newest first.
pub fn decoder_panel(status: Status) -> impl IntoView {
    view! {
        <section class="panel decoders" id="decoders">
            <h2>"Decoders"</h2>
            {move || {
                status.with(|s| match s.as_ref().filter(|s| !s.decisions.is_empty()) {
                    Some(s) => s.decisions.iter().map(decision_bars).collect_view().into_any(),
                    None => view! { <p class="empty">"no decision yet"</p> }.into_any(),
                })
            }}
        </section>
    }
}

fn decision_bars(d: &DecisionView) -> impl IntoView + use<> {
    let group = dashboard::decision_bars(d);
    let threshold = group.threshold_fraction;
    view! {
        <div class="decision" data-stage=group.stage data-measure=group.measure>
            <h3>{group.title}</h3>
            {group
                .bars
                .into_iter()
                .enumerate()
                .map(|(i, b)| {
                    let width = format!("width: {:.1}%", b.fraction * 100.0);
                    let label = b.label.clone();
                    let aria_label = format!("{}: {}", b.label, b.value);
                    view! {
                        <div
                            class=if b.decoded { "score-row decoded" } else { "score-row" }
                            data-index=i.to_string()
                            data-label=label
                            data-score=b.score.to_string()
                            data-decoded=b.decoded.to_string()
                        >
                            <span class="label">{b.label}{if b.decoded { " (decoded)" } else { "" }}</span>
                            <span
                                class="track"
                                role="meter"
                                aria-label=aria_label
                                aria-valuemin="0"
                                aria-valuemax="1"
                                aria-valuenow=format!("{:.3}", b.fraction)
                                aria-valuetext=b.value.clone()
                            >
                                <span class="fill" style=width></span>
                                {threshold
                                    .map(|t| {
                                        view! {
                                            <span
                                                class="threshold"
                                                title="threshold (ratio 1.0)"
                                                style=format!("left: {:.1}%", t * 100.0)
                                            ></span>
                                        }
                                    })}
                            </span>
                            <span class="value">{b.value}</span>
                        </div>
                    }
                })
                .collect_view()}
        </div>
    }
}

/// The participant's screen over the camera view, with its timing.
pub fn mirror_panel(mirror: RwSignal<Option<Mirror>>, now_server_us: Now) -> impl IntoView {
    let view_now = move || {
        mirror.with(|m| {
            m.as_ref().map(|m| {
                dashboard::mirror_view(
                    &m.screen,
                    m.at_server_us,
                    &m.scene_object_ids,
                    now_server_us.get(),
                )
            })
        })
    };
    // Only the text part follows the clock; the image is set when the mirror changes.
    let image = move || mirror.with(|m| m.as_ref().and_then(|m| m.scene_image_url.clone()));
    let kind = move || mirror.with(|m| m.as_ref().map_or("none", |m| m.screen.kind()));
    let shows_scene = move || {
        mirror.with(|m| {
            m.as_ref()
                .is_some_and(|m| matches!(m.screen, Screen::Flicker { .. } | Screen::Cursor { .. }))
        })
    };
    view! {
        <section class="panel mirror">
            <h2>"Participant's screen"</h2>
            <div
                id="mirror"
                class=move || if shows_scene() { "screen-box scene" } else { "screen-box plain" }
                data-screen=kind
                data-seq=move || mirror.with(|m| m.as_ref().map(|m| m.seq.to_string()).unwrap_or_default())
                data-at-server-us=move || mirror.with(|m| m.as_ref().and_then(|m| m.at_server_us).map(|t| t.to_string()).unwrap_or_default())
            >
                {move || {
                    image()
                        .map(|src| view! { <img class="camera" src=src alt="camera view (the current scene)" /> })
                }}
                {move || {
                    view_now()
                        .and_then(|v| v.cursor)
                        .map(|c| {
                            view! {
                                <span
                                    class="cursor"
                                    title="cursor"
                                    style=format!("left: {:.1}%; top: {:.1}%", c.x * 100.0, c.y * 100.0)
                                ></span>
                                <span class="z-gauge" title="cursor height">
                                    <span class="z" style=format!("height: {:.1}%", c.z.clamp(0.0, 1.0) * 100.0)></span>
                                </span>
                            }
                        })
                }}
                <div class="mirror-text" id="mirror-text">
                    {move || view_now().map(|v| v.text).unwrap_or_else(|| "nothing shown yet".into())}
                </div>
                <ul class="targets" id="mirror-targets">
                    {move || {
                        view_now()
                            .map(|v| v.targets.into_iter().map(|t| view! { <li>{t}</li> }).collect_view())
                    }}
                </ul>
            </div>
            <p class="mirror-time">
                {move || {
                    mirror.with(|m| match m.as_ref() {
                        Some(Mirror { seq, screen, at_server_us: Some(at), .. }) => {
                            format!("#{seq} {} at {}", screen.kind(), format::server_clock(*at))
                        }
                        Some(Mirror { seq, screen, .. }) => format!("#{seq} {} (at once)", screen.kind()),
                        None => String::new(),
                    })
                }}
            </p>
        </section>
    }
}

/// Start / pause / resume, accept or reject a waiting proposal, override the decision being
/// made by one of its options (the server lists them in its index order).
pub fn session_controls(status: Status, send: SendControl) -> impl IntoView {
    let task = RwSignal::new("WipeSpill".to_owned());
    let start = move || {
        run(
            send,
            ControlCommand::StartSession {
                task: task.get_untracked().trim().to_owned(),
            },
        );
    };
    view! {
        <section class="control session-controls">
            <label for="session-task-input">"Task"</label>
            <input
                id="session-task-input"
                type="text"
                prop:value=move || task.get()
                on:input=move |ev| task.set(event_target_value(&ev))
                on:keydown=move |ev: leptos::ev::KeyboardEvent| {
                    if ev.key() == "Enter" {
                        start();
                    }
                }
            />
            <button id="start-session" on:click=move |_| start()>"Start session"</button>
            <button id="pause-session" on:click=move |_| run(send, ControlCommand::PauseSession)>"Pause"</button>
            <button id="resume-session" on:click=move |_| run(send, ControlCommand::ResumeSession)>"Resume"</button>
            {move || {
                let choice = status.with(|s| {
                    s.as_ref().map_or(dashboard::OverrideChoice::None, dashboard::override_choice)
                });
                match choice {
                    dashboard::OverrideChoice::None => ().into_any(),
                    dashboard::OverrideChoice::Confirm { proposal, labels, proposed } => {
                        view! {
                            <span class="decide">
                                <button
                                    id="accept"
                                    class="accept"
                                    title=format!("accept: {proposal}")
                                    on:click=move |_| run(send, ControlCommand::Override { index: 0 })
                                >
                                    "Accept"
                                </button>
                                <button
                                    id="reject"
                                    class="reject"
                                    on:click=move |_| run(send, ControlCommand::Override { index: 1 })
                                >
                                    "Reject"
                                </button>
                                // The decision's options, the proposed one marked (while it
                                // waits, an override can only accept or reject it).
                                <span class="options">
                                    {labels
                                        .into_iter()
                                        .enumerate()
                                        .map(|(index, label)| {
                                            view! {
                                                <span
                                                    class="option"
                                                    data-index=index.to_string()
                                                    data-proposed=(proposed == Some(index)).to_string()
                                                >
                                                    {label}
                                                </span>
                                            }
                                        })
                                        .collect_view()}
                                </span>
                            </span>
                        }
                            .into_any()
                    }
                    dashboard::OverrideChoice::Options { stage, labels } => {
                        view! {
                            <span class="overrides" data-stage=stage.clone()>
                                <span class="hint">{format!("override {stage}:")}</span>
                                {labels
                                    .into_iter()
                                    .enumerate()
                                    .map(|(index, label)| {
                                        view! {
                                            <button
                                                class="override"
                                                data-index=index.to_string()
                                                on:click=move |_| run(send, ControlCommand::Override { index })
                                            >
                                                {label}
                                            </button>
                                        }
                                    })
                                    .collect_view()}
                            </span>
                        }
                            .into_any()
                    }
                }
            }}
        </section>
    }
}
