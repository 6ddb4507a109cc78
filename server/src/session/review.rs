//! The experimenter's review of a calibration fitted in a dashboard session. The new models'
//! cross-validated accuracies (EMG: its margin) are the dashboard's proposal, and the session
//! goes on only when the experimenter accepts them (`Override` 0, the dashboard's Accept). A
//! reject (`Override` 1) discards what was just fitted, so it is calibrated again; a stop ends
//! the session. Models loaded from storage were accepted when they were fitted and are not
//! reviewed again. `noir demo` runs unattended and does not review.

use noir_protocol::LogLevel;
use noir_protocol::session::{PendingChoice, SessionStatus};
use tokio::sync::mpsc::UnboundedReceiver;

use super::driver::ModelSummary;
use super::manager::Input;
use super::models::Models;
use crate::config::SsvepMethod;
use crate::hub::Hub;

/// Which of the participant's models exist, to tell the fresh ones apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Present {
    mi: bool,
    mi2: bool,
    emg: bool,
    ssvep: bool,
}

impl Present {
    pub fn of(models: &Models) -> Self {
        Present {
            mi: models.mi.is_some(),
            mi2: models.mi2.is_some(),
            emg: models.emg.is_some(),
            ssvep: models.ssvep.is_some(),
        }
    }

    /// The calibrations `models` has that were not there before, one line each, as the
    /// dashboard shows them.
    pub fn fresh(self, models: &Models, method: SsvepMethod) -> Vec<String> {
        let s = ModelSummary::of(models).with_ssvep(models, method);
        let pct = |v: Option<f64>| v.map_or("–".into(), |v| format!("{:.0}%", v * 100.0));
        let trials = |n: Option<usize>| n.map_or(String::new(), |n| format!(", {n} trials"));
        let mut lines = Vec::new();
        if !self.emg && models.emg.is_some() {
            lines.push(format!(
                "EMG margin {:.1}",
                s.emg_margin.unwrap_or(f64::NAN)
            ));
        }
        if !self.mi && models.mi.is_some() {
            lines.push(format!(
                "MI 4-class {}{}",
                pct(s.mi_cv_accuracy),
                trials(s.mi_trials)
            ));
        }
        if !self.mi2 && models.mi2.is_some() {
            lines.push(format!(
                "MI 2-class {}{}",
                pct(s.mi2_cv_accuracy),
                trials(s.mi2_trials)
            ));
        }
        if !self.ssvep && models.ssvep.is_some() {
            lines.push(format!(
                "SSVEP {} {}{}",
                method.name(),
                pct(s.ssvep_cv_accuracy),
                trials(s.ssvep_trials)
            ));
        }
        lines
    }

    /// Drops what was fitted since: those calibrations run again.
    pub fn discard_fresh(self, models: &mut Models) {
        if !self.mi {
            models.mi = None;
        }
        if !self.mi2 {
            models.mi2 = None;
        }
        if !self.emg {
            models.emg = None;
        }
        if !self.ssvep {
            models.ssvep = None;
        }
    }
}

/// What the experimenter decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Accepted,
    Again,
    Stopped,
}

/// Labels of the review's two options, in `Override` index order.
pub const OPTIONS: [&str; 2] = ["accept", "calibrate again"];

/// Shows `fresh` (from [`Present::fresh`]) on the dashboard and waits for the experimenter.
pub async fn review(
    hub: &Hub,
    inputs: &mut UnboundedReceiver<Input>,
    task: &str,
    fresh: &[String],
    summary: &ModelSummary,
) -> Verdict {
    // What was sent before the review is not about it; only a stop still counts.
    while let Ok(input) = inputs.try_recv() {
        if matches!(input, Input::Stop) {
            return Verdict::Stopped;
        }
    }
    let text = fresh.join(" · ");
    hub.set_session_status(SessionStatus {
        proposal: Some(format!("calibration: {text}")),
        choice: Some(PendingChoice {
            stage: "calibration".into(),
            labels: OPTIONS.iter().map(|&l| l.to_owned()).collect(),
            proposed: Some(0),
        }),
        mi_cv_accuracy: summary.mi_cv_accuracy,
        emg_margin: summary.emg_margin,
        mi2_cv_accuracy: summary.mi2_cv_accuracy,
        ssvep_cv_accuracy: summary.ssvep_cv_accuracy,
        ..super::new_status(
            task,
            "calibration",
            format!("review: {text}: accept, or reject to calibrate again"),
            hub.now_us(),
        )
    });
    hub.log(
        LogLevel::Info,
        format!("calibration review: {text}: waiting for the experimenter to accept or reject"),
    );
    loop {
        let verdict = match inputs.recv().await {
            Some(Input::Override(0)) => Verdict::Accepted,
            Some(Input::Override(1)) => Verdict::Again,
            Some(Input::Override(i)) => {
                hub.log(
                    LogLevel::Warn,
                    format!(
                        "calibration review: override {i} is not an option (0 accepts, 1 calibrates again)"
                    ),
                );
                continue;
            }
            Some(Input::Pause | Input::Resume) => continue,
            Some(Input::Stop) | None => Verdict::Stopped,
        };
        let said = match verdict {
            Verdict::Accepted => "accepted",
            Verdict::Again => "rejected: calibrating again",
            Verdict::Stopped => "stopped",
        };
        hub.log(LogLevel::Info, format!("calibration review: {said}"));
        return verdict;
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use tokio::sync::mpsc;

    use super::*;
    use crate::session::models::EmgModel;

    fn hub() -> Hub {
        Hub::new("0123456789abcdef".into(), 1000, "run".into())
    }

    fn emg() -> EmgModel {
        EmgModel {
            model: noir_decode::emg::FittedClench {
                model_version: 1,
                n_channels: 2,
                threshold: 2.0,
                max_rest: 1.0,
                min_clench: 7.25,
            },
            margin: 7.25,
        }
    }

    #[test]
    fn only_what_was_fitted_now_is_reviewed_and_discarded() {
        let mut models = Models::default();
        let before = Present::of(&models);
        assert!(before.fresh(&models, SsvepMethod::Cca).is_empty());
        models.emg = Some(emg());
        assert_eq!(before.fresh(&models, SsvepMethod::Cca), ["EMG margin 7.2"]);
        // Stored before: not fresh, and kept by a reject.
        let stored = Present::of(&models);
        assert!(stored.fresh(&models, SsvepMethod::Cca).is_empty());
        stored.discard_fresh(&mut models);
        assert!(models.emg.is_some());
        before.discard_fresh(&mut models);
        assert!(models.emg.is_none());
    }

    #[tokio::test]
    async fn the_experimenter_accepts_rejects_or_stops() {
        let hub = hub();
        let fresh = vec!["EMG margin 7.2".to_owned()];
        let summary = ModelSummary {
            emg_margin: Some(7.25),
            ..ModelSummary::default()
        };
        let (tx, mut rx) = mpsc::unbounded_channel();
        // An override sent before the review is not its answer.
        tx.send(Input::Override(0)).unwrap();
        {
            let waiting = review(&hub, &mut rx, "WipeSpill", &fresh, &summary);
            tokio::pin!(waiting);
            tokio::select! {
                _ = &mut waiting => panic!("decided without the experimenter"),
                () = tokio::time::sleep(std::time::Duration::from_millis(50)) => {}
            }
            let status = hub.session_status().unwrap();
            assert_eq!(status.stage, "calibration");
            assert_eq!(
                status.proposal.as_deref(),
                Some("calibration: EMG margin 7.2")
            );
            let choice = status.choice.unwrap();
            assert_eq!(choice.labels, ["accept", "calibrate again"]);
            assert_eq!(choice.proposed, Some(0));
            assert_eq!(status.emg_margin, Some(7.25));
            // Not an option, then pause: still waiting; then a reject.
            tx.send(Input::Override(2)).unwrap();
            tx.send(Input::Pause).unwrap();
            tx.send(Input::Override(1)).unwrap();
            assert_eq!(waiting.await, Verdict::Again);
        }
        tx.send(Input::Override(0)).unwrap();
        let accepted = async {
            tokio::time::sleep(std::time::Duration::from_millis(10)).await;
            tx.send(Input::Override(0)).unwrap();
        };
        let (verdict, ()) = tokio::join!(
            review(&hub, &mut rx, "WipeSpill", &fresh, &summary),
            accepted
        );
        assert_eq!(verdict, Verdict::Accepted);
        tx.send(Input::Stop).unwrap();
        assert_eq!(
            review(&hub, &mut rx, "WipeSpill", &fresh, &summary).await,
            Verdict::Stopped
        );
        drop(tx);
        assert_eq!(
            review(&hub, &mut rx, "WipeSpill", &fresh, &summary).await,
            Verdict::Stopped,
            "the session's controls are gone"
        );
    }
}
