//! The confirmation window: a proposal stands when the participant saw the prompt and did not
//! clench. Consent is positive evidence, never the mere absence of a clench: the presenting
//! page acknowledged the prompt, stayed visible, did not void the window, and the EMG over it
//! is a live signal of the calibration's montage; otherwise the proposal is rejected, with the
//! reason on the dashboard.

use super::monitor;
use super::*;
use noir_protocol::ClientId;

impl Runner {
    /// EMG over `[start_us, start_us + window_s)`: (clenched, score).
    pub(super) async fn clench_in(
        &self,
        start_us: i64,
        window_s: f64,
    ) -> Result<(bool, f64), String> {
        let Some(emg) = &self.models.emg else {
            return Err("no EMG model".into());
        };
        let window = self.eeg_window(start_us, window_s).await?;
        // A dead or broken signal cannot say "no clench".
        monitor::live_signal(&window, emg.model.n_channels, window_s)?;
        emg_ratio(emg, &window.data)
    }

    /// Why the prompt of run `record` is no evidence that the participant saw it, if it is not:
    /// its EMG window was voided, no connected participant page reported the prompt shown, or
    /// the page that did is hidden.
    pub(super) fn unseen(&self, record: &RunRecord) -> Option<String> {
        let Some(window) = record.windows.first() else {
            return Some("the prompt has no EMG window".into());
        };
        if let Some(why) = &window.invalidated {
            return Some(format!(
                "the page voided the window ({})",
                crate::ws::clip_client_text(why)
            ));
        }
        // Only the presenting page's acknowledgement counts (a second page's is refused anyway).
        let presenter = self.ctx.hub.presenter();
        let acknowledged: Vec<ClientId> = self.ctx.stimulus.with_log(|l| {
            l.shown
                .iter()
                .filter(|s| s.seq == window.cue_seq && Some(s.client_id) == presenter)
                .map(|s| s.client_id)
                .collect()
        });
        if acknowledged.is_empty() {
            return Some("no participant page reported the prompt shown".into());
        }
        let visible = self
            .ctx
            .hub
            .snapshot()
            .iter()
            .any(|c| acknowledged.contains(&c.client_id) && !c.hidden);
        if !visible {
            return Some("the participant page is hidden".into());
        }
        None
    }

    pub(super) async fn confirm(&mut self, proposal: &Proposal) -> Result<Event, SessionFailure> {
        let text = describe(proposal);
        let mut seq = schedule::confirm_prompt(self.cfg.confirm_countdown_s);
        if let Some(first) = seq.steps.first_mut() {
            first.screen = Screen::Countdown {
                text: format!("{text}? Clench if incorrect"),
                from_s: self.cfg.confirm_countdown_s,
            };
        }
        let accept = self
            .want()
            .is_none_or(|w| Script::accepts(&w, proposal, ACCEPT_TOLERANCE_M));
        let start_us = self.ctx.now();
        let run_id = match self.ctx.stimulus.start_sequence(
            WHO,
            RunKind::Session {
                what: "confirm".into(),
            },
            &seq,
        ) {
            Ok(id) => id,
            Err(why) => {
                self.failed("confirmation", why)?;
                tokio::time::sleep(Duration::from_secs(1)).await;
                // Unconfirmed is never accepted.
                return Ok(Event::Confirmation { clenched: true });
            }
        };
        let window = self.first_window(run_id);
        let Some((w_start, w_end)) = window else {
            self.failed("confirmation", "the prompt has no EMG window".into())?;
            return Ok(Event::Confirmation { clenched: true });
        };
        self.ctx.status.proposal = Some(text.clone());
        self.ctx
            .detail(format!("{text}? Clench if incorrect"), Some(w_end));
        if self.script.is_some() && !accept {
            // A person clenches when "Now" appears.
            self.sleep_until(w_start - 100_000).await;
            self.set_intent(participant::clenching(true));
        }
        let Some(record) = self.wait_unless_decided(run_id).await else {
            // The experimenter's accept (or reject) is the answer: no window to judge.
            self.ctx.status.proposal = None;
            return Ok(Event::Confirmation { clenched: true });
        };
        self.rest();
        if !record
            .as_ref()
            .is_some_and(|r| matches!(r.outcome, RunOutcome::Completed { .. }))
        {
            self.failed("confirmation", "the prompt did not complete".into())?;
            return Ok(Event::Confirmation { clenched: true });
        }
        if let Some(why) = record.as_ref().and_then(|r| self.unseen(r)) {
            self.ctx.hub.log(
                LogLevel::Warn,
                format!("session confirm: {text}: rejected, no consent: {why}"),
            );
            self.ctx.status.proposal = None;
            self.ctx.detail(format!("Rejected ({why})"), None);
            return Ok(Event::Confirmation { clenched: true });
        }
        let window_s = (w_end - w_start) as f64 * 1e-6;
        match self.clench_in(w_start, window_s).await {
            Ok((clenched, score)) => {
                self.failures = 0;
                self.ctx.info(format!(
                    "session confirm: {text}: {} (EMG {score:.2}× its threshold)",
                    if clenched {
                        "rejected by clench"
                    } else {
                        "accepted"
                    }
                ));
                self.ctx.log.decisions.push(DecisionRecord {
                    stage: "confirm",
                    start_us,
                    end_us: self.ctx.now(),
                    n_options: 2,
                    decoded: usize::from(clenched),
                    intended: self.script.as_ref().map(|_| usize::from(!accept)),
                    scores: vec![score],
                });
                self.ctx.status.proposal = None;
                self.ctx
                    .show_decision("emg_ratio", vec!["EMG / threshold".into()]);
                Ok(Event::Confirmation { clenched })
            }
            Err(why) => {
                self.failed("EMG decoding", why)?;
                Ok(Event::Confirmation { clenched: true })
            }
        }
    }

    /// Wait for screen run `run_id` (a confirmation prompt, an MI screen) to end and give its
    /// record, unless the experimenter decides meanwhile: then the run is ended at once (their
    /// decision replaces what its window would tell) and `None` is returned.
    pub(super) async fn wait_unless_decided(&mut self, run_id: u64) -> Option<Option<RunRecord>> {
        loop {
            self.poll_inputs();
            if self.override_pending.is_some() {
                if let Err(why) = self
                    .ctx
                    .stimulus
                    .end_sequence(run_id, "the experimenter decided")
                {
                    // It ended by itself meanwhile.
                    tracing::debug!("session: screen run not ended early: {why}");
                }
                self.rest();
                return None;
            }
            match self.ctx.stimulus.with_log(|l| l.run(run_id).cloned()) {
                Some(r) if r.outcome == RunOutcome::Running => {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                other => return Some(other),
            }
        }
    }
}

/// A clench decision and the window's EMG score over the calibrated threshold (above 1: a
/// clench).
fn emg_ratio(emg: &crate::session::models::EmgModel, data: &[f64]) -> Result<(bool, f64), String> {
    let (clenched, score) = emg.model.predict(data).map_err(|e| e.to_string())?;
    Ok((clenched, score / emg.model.threshold.max(f64::MIN_POSITIVE)))
}
