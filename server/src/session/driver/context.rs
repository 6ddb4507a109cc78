//! The session context: the shared services the loop's stages act through.

use super::*;

/// The services every stage uses: the hub (clock, dashboard, log), the stimulus server, the live
/// EEG and recorder, what the dashboard shows, the session's log and its journal.
pub(super) struct SessionContext {
    pub(super) hub: Arc<Hub>,
    pub(super) stimulus: Arc<Stimulus>,
    pub(super) live: Arc<Live>,
    /// What the dashboard shows.
    pub(super) status: SessionStatus,
    /// What the report reads.
    pub(super) log: SessionLog,
    /// Where completed steps are journalled.
    pub(super) journal: Option<std::path::PathBuf>,
}

impl std::fmt::Debug for SessionContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SessionContext")
            .field("task", &self.log.task)
            .finish_non_exhaustive()
    }
}

impl SessionContext {
    pub(super) fn journal(&self, entry: &crate::session::journal::Entry) {
        if let Some(path) = &self.journal
            && let Err(e) = crate::session::journal::append(path, entry)
        {
            self.hub
                .log(LogLevel::Warn, format!("session journal: {e}"));
        }
    }

    pub(super) fn now(&self) -> i64 {
        self.hub.now_us()
    }

    pub(super) fn info(&self, text: String) {
        self.hub.log(LogLevel::Info, text);
    }

    /// Send the dashboard what the session is doing now.
    pub(super) fn publish(&self) {
        self.hub.set_session_status(self.status.clone());
    }

    /// Say what the current stage is doing and when its window ends.
    pub(super) fn detail(&mut self, detail: String, ends_server_us: Option<i64>) {
        self.status.detail = detail;
        self.status.ends_server_us = ends_server_us;
        self.publish();
    }

    /// Show a decoder's output on the dashboard (the newest of each stage).
    pub(super) fn show_decision(&mut self, measure: &str, labels: Vec<String>) {
        let Some(d) = self.log.decisions.last() else {
            return;
        };
        let view = DecisionView {
            stage: d.stage.into(),
            measure: measure.into(),
            labels,
            scores: d.scores.clone(),
            decoded: d.decoded,
            at_server_us: d.end_us,
        };
        self.status.decisions.retain(|v| v.stage != view.stage);
        self.status.decisions.insert(0, view);
        self.publish();
    }
}
