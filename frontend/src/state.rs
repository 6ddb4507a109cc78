//! UI-facing state shared by both pages: the connection status and what it looks like.

use std::collections::VecDeque;

use noir_protocol::LogLevel;

use crate::format;

/// Lines the experimenter's log pane keeps.
pub const MAX_LOG_LINES: usize = 500;

/// Where the websocket connection stands, as the pages show it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConnectionStatus {
    /// First connection attempt since page load, not yet welcomed.
    Connecting,
    /// Welcomed by the server.
    Connected,
    /// Lost or refused; retry number `attempt` starts `delay_ms` after the loss (0 once started).
    Reconnecting { attempt: u32, delay_ms: u32 },
    /// Given up (the server refused us); no more retries.
    Failed { reason: String },
}

impl ConnectionStatus {
    /// The value of `document.body.dataset.connection`.
    pub fn dataset_value(&self) -> &'static str {
        match self {
            ConnectionStatus::Connecting => "connecting",
            ConnectionStatus::Connected => "connected",
            ConnectionStatus::Reconnecting { .. } => "reconnecting",
            ConnectionStatus::Failed { .. } => "failed",
        }
    }

    /// Human-readable text for the connection indicator.
    pub fn label(&self) -> String {
        match self {
            ConnectionStatus::Connecting => "connecting…".to_owned(),
            ConnectionStatus::Connected => "connected".to_owned(),
            ConnectionStatus::Reconnecting {
                attempt,
                delay_ms: 0,
            } => {
                format!("reconnecting (attempt {attempt})")
            }
            ConnectionStatus::Reconnecting { attempt, delay_ms } => format!(
                "reconnecting in {} (attempt {attempt})",
                format::seconds_1dp(i64::from(*delay_ms) * 1_000)
            ),
            ConnectionStatus::Failed { reason } => format!("failed: {reason}"),
        }
    }
}

/// One line of the experimenter's log pane.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Unique and increasing for the page's life (a stable key for the view).
    pub id: u64,
    /// Server time of the message carrying the line.
    pub t_server_us: i64,
    pub level: LogLevel,
    pub text: String,
}

/// The last [`MAX_LOG_LINES`] log lines, oldest first.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LogLines {
    lines: VecDeque<LogLine>,
    next_id: u64,
}

impl LogLines {
    pub fn push(&mut self, t_server_us: i64, level: LogLevel, text: String) {
        if self.lines.len() == MAX_LOG_LINES {
            self.lines.pop_front();
        }
        self.lines.push_back(LogLine {
            id: self.next_id,
            t_server_us,
            level,
            text,
        });
        self.next_id += 1;
    }

    pub fn lines(&self) -> impl Iterator<Item = &LogLine> {
        self.lines.iter()
    }

    pub fn len(&self) -> usize {
        self.lines.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_keeps_the_last_500_lines() {
        let mut log = LogLines::default();
        assert!(log.is_empty());
        for k in 0..(MAX_LOG_LINES as i64 + 20) {
            log.push(k, LogLevel::Info, format!("line {k}"));
        }
        assert_eq!(log.len(), MAX_LOG_LINES);
        let first = log.lines().next().unwrap();
        assert_eq!((first.id, first.text.as_str()), (20, "line 20"));
        assert_eq!(
            log.lines().last().map(|l| l.id),
            Some(MAX_LOG_LINES as u64 + 19)
        );
    }

    #[test]
    fn labels_and_dataset_values() {
        let reconnecting = ConnectionStatus::Reconnecting {
            attempt: 3,
            delay_ms: 612,
        };
        assert_eq!(reconnecting.label(), "reconnecting in 0.6 s (attempt 3)");
        assert_eq!(reconnecting.dataset_value(), "reconnecting");
        let started = ConnectionStatus::Reconnecting {
            attempt: 3,
            delay_ms: 0,
        };
        assert_eq!(started.label(), "reconnecting (attempt 3)");
        assert_eq!(ConnectionStatus::Connected.label(), "connected");
        assert_eq!(ConnectionStatus::Connecting.dataset_value(), "connecting");
        let failed = ConnectionStatus::Failed {
            reason: "wrong token".into(),
        };
        assert_eq!(
            (failed.dataset_value(), failed.label().as_str()),
            ("failed", "failed: wrong token")
        );
    }
}
