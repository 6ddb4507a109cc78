//! The execute stage: a skill runs on the robot while the EMG is watched; then the goal is checked.

use super::monitor::{ClenchMonitor, Judgement};
use super::skill::{HaltCause, RunningSkill, SkillEnd};
use super::*;

impl Runner {
    /// Run the skill in real time on the robot; a clench while it runs stops it, and so does
    /// every loss (the page, the EEG, a valid EMG judgement within 1 s, the experimenter's stop,
    /// a shutdown) and its time limit. `Err` when the robot did not confirm a stop.
    pub(super) async fn run_skill(
        &mut self,
        object_id: &str,
        skill: &str,
        params: &[(String, ParamValue)],
    ) -> Result<Event, SessionFailure> {
        let start_us = self.ctx.now();
        let state = lock(&self.robot).state();
        let command = match catalog::to_command(
            skill,
            object_id,
            params,
            &Workspace::FRANKA,
            &self.task.poses,
            &state,
        ) {
            Ok(c) => c,
            Err(e) => return Ok(self.refused(skill, object_id, start_us, None, &e)),
        };
        let alert_hub = Arc::clone(&self.ctx.hub);
        let started = RunningSkill::start(
            Arc::clone(&self.robot),
            &command,
            self.ctx.hub.clock(),
            SKILL_TIMEOUT_S,
            move |text| alert_hub.log(LogLevel::Error, format!("session execute: {text}")),
        );
        let mut running = match started {
            Ok(r) => r,
            Err(e) => return Ok(self.refused(skill, object_id, start_us, Some(command), &e)),
        };
        self.ctx
            .info(format!("session execute: {skill} on {}", short(object_id)));
        self.ctx
            .status
            .skills
            .push(format!("{skill} on {}: running", short(object_id)));
        self.ctx.detail(
            format!("{skill} on {}: clench to stop", short(object_id)),
            None,
        );
        let step = self.step();
        // The interrupt path happens once: the retried step runs to its end.
        let clench_at = self
            .script
            .as_ref()
            .and_then(|s| s.clench_during)
            .filter(|(k, _)| *k == step && !self.clenched_once)
            .map(|(_, after_s)| start_us + (after_s * 1e6) as i64);
        let Some(emg) = self.models.emg.clone() else {
            // Checked at the session's start; without it nobody could stop the robot.
            running.request_stop();
            let _ = running.finish().await;
            return Err(SessionFailure::NoModel("EMG"));
        };
        let mut monitor = ClenchMonitor::new(emg, self.cfg.execution_emg_window_s, self.ctx.now());
        let mut shutdown = self.ctx.hub.subscribe_shutdown();
        // Why the session halted the robot (a clench, a stop, a loss), once it did.
        let mut halted: Option<String> = None;
        let mut detection: Option<(i64, i64)> = None;
        let end = loop {
            if halted.is_some() {
                break running.finish().await;
            }
            tokio::select! {
                end = running.finish() => break end,
                () = tokio::time::sleep(MONITOR_POLL) => {}
            }
            if clench_at.is_some_and(|t| self.ctx.now() >= t) {
                self.set_intent(participant::clenching(true));
            }
            self.poll_inputs();
            let now = self.ctx.now();
            // Every way the session can lose the person halts the robot; a pause does not
            // switch these off.
            let lost = if self.stop_requested {
                Some("stopped by the experimenter".to_owned())
            } else if *shutdown.borrow_and_update() {
                Some("the server is shutting down".to_owned())
            } else if let Some(why) = self.lost() {
                Some(format!("{why} is gone"))
            } else {
                monitor.starved(now)
            };
            if let Some(why) = lost {
                running.request_stop();
                self.ctx.hub.log(
                    LogLevel::Warn,
                    format!("session execute: {why}: {skill} halted"),
                );
                halted = Some(why);
                continue;
            }
            match monitor.judge(self.ctx.live.eeg(), now) {
                Judgement::Clench {
                    score,
                    window_end_us,
                } => {
                    let detected_us = self.ctx.now();
                    running.request_stop();
                    detection = Some((window_end_us, detected_us));
                    halted = Some("clench".into());
                    self.clenched_once |= clench_at.is_some();
                    self.rest();
                    self.ctx.info(format!(
                        "session execute: clench (EMG {score:.1}× its threshold) stops {skill}"
                    ));
                    let catalog = self.catalog();
                    let commands = self.session.handle(
                        detected_us,
                        Event::ClenchDuringExecution,
                        catalog.as_ref(),
                    );
                    self.flush_records();
                    // The robot is stopped either way; a loop that did not expect the clench
                    // says so in the log.
                    if !commands.contains(&Command::InterruptRobot) {
                        self.ctx.hub.log(
                            LogLevel::Warn,
                            format!("session: the loop ignored a clench during {skill}"),
                        );
                    }
                }
                Judgement::Invalid(why) => {
                    tracing::debug!(skill, "an EMG window could not be judged: {why}");
                }
                Judgement::NothingNew | Judgement::Rest { .. } => {}
            }
        };
        let SkillEnd {
            status,
            halt: halt_cause,
            stopped_us,
            unconfirmed,
        } = end;
        let status = Some(status);
        let interrupted = halted.is_some();
        self.rest();
        let end_us = self.ctx.now();
        // A ROS robot's own word on why it stopped (aborted, no controller), and where the
        // twin no longer matches it.
        let robot_said = self.ros.as_ref().and_then(|t| {
            let mut t = lock(t);
            for d in t.take_divergences() {
                self.ctx.hub.log(
                    LogLevel::Warn,
                    format!("session execute: robot and twin differ: {}", d.what),
                );
            }
            t.robot().last_error().map(|e| e.to_string())
        });
        let (outcome, text) = match (&status, halt_cause) {
            (_, Some(HaltCause::TimedOut)) => {
                let reason = format!(
                    "timed out after {SKILL_TIMEOUT_S:.0} s and was halted (status {status:?})"
                );
                (
                    SkillOutcome::Failed {
                        reason: reason.clone(),
                    },
                    reason,
                )
            }
            (Some(SkillStatus::Done { .. }), _) => {
                (SkillOutcome::Completed, "completed".to_owned())
            }
            (Some(SkillStatus::Interrupted { .. }), _) => (
                SkillOutcome::Interrupted,
                match robot_said.filter(|_| !interrupted) {
                    Some(why) => format!("interrupted by the robot: {why}"),
                    None => "interrupted".to_owned(),
                },
            ),
            (other, _) => {
                let reason = format!("ended as {other:?}");
                (
                    SkillOutcome::Failed {
                        reason: reason.clone(),
                    },
                    reason,
                )
            }
        };
        let interrupt =
            detection
                .zip(stopped_us)
                .map(
                    |((window_end_us, detected_us), stopped_us)| InterruptTiming {
                        window_end_us,
                        detected_us,
                        stopped_us,
                    },
                );
        if let Some(t) = interrupt {
            self.ctx.info(format!(
                "session execute: the robot held still {:.0} ms after the clench window closed",
                (t.stopped_us - t.window_end_us) as f64 * 1e-3
            ));
        }
        self.ctx.info(format!("session execute: {skill} {text}"));
        let run_id = self.ctx.hub.run_id().to_owned();
        let entry = if outcome == SkillOutcome::Completed {
            crate::session::journal::Entry::Completed {
                step,
                object_id: object_id.to_owned(),
                command: command.clone(),
                t_server_us: end_us,
                server_run_id: run_id,
            }
        } else {
            crate::session::journal::Entry::Interrupted {
                step,
                object_id: object_id.to_owned(),
                command: command.clone(),
                outcome: text.clone(),
                t_server_us: end_us,
                server_run_id: run_id,
            }
        };
        self.ctx.journal(&entry);
        if let Some(last) = self.ctx.status.skills.last_mut() {
            *last = format!("{skill} on {}: {text}", short(object_id));
        }
        self.ctx.publish();
        self.ctx.log.skills.push(SkillRecord {
            skill: skill.into(),
            object_id: object_id.into(),
            start_us,
            end_us,
            outcome: text,
            command: Some(command),
            interrupt,
        });
        if unconfirmed {
            // Nobody can say the robot stands still: the session must not go on.
            let why = format!(
                "the robot did not confirm the stop of {skill} ({}): check it by hand",
                halted.as_deref().unwrap_or("timeout")
            );
            self.ctx
                .hub
                .log(LogLevel::Error, format!("session halted: {why}"));
            self.ctx.detail(format!("HALTED: {why}"), None);
            return Err(SessionFailure::RobotNotStopped { reason: why });
        }
        if let Some(why) = halted.filter(|w| w != "clench") {
            // A halt for a loss or a stop is not the participant's interrupt: the loop
            // pauses or stops at its next command.
            tracing::info!(skill, "halted: {why}");
        }
        Ok(Event::SkillFinished { outcome })
    }

    /// A skill the robot (or the catalog) refused: logged and recorded, the robot untouched.
    fn refused(
        &mut self,
        skill: &str,
        object_id: &str,
        start_us: i64,
        command: Option<noir_robot::SkillCommand>,
        e: &dyn std::fmt::Display,
    ) -> Event {
        self.ctx.hub.log(
            LogLevel::Warn,
            format!("session execute: {skill} refused: {e}"),
        );
        self.ctx.log.skills.push(SkillRecord {
            skill: skill.into(),
            object_id: object_id.into(),
            start_us,
            end_us: self.ctx.now(),
            outcome: format!("refused: {e}"),
            command,
            interrupt: None,
        });
        Event::SkillFinished {
            outcome: SkillOutcome::Failed {
                reason: e.to_string(),
            },
        }
    }

    pub(super) fn check_goal(&mut self) -> Result<Event, SessionFailure> {
        let world = tasks_check::snapshot(&*lock(&self.robot), self.task.scene.table);
        let report: GoalReport =
            goals::evaluate(&self.task.problem, &world).map_err(|e| SessionFailure::Task {
                task: self.task.name.clone(),
                reason: e.to_string(),
            })?;
        self.ctx.log.goal_atoms = report.atoms.clone();
        self.ctx.status.goal_atoms = report
            .atoms
            .iter()
            .map(|(atom, holds)| GoalAtomView {
                atom: atom.clone(),
                holds: *holds,
            })
            .collect();
        self.ctx.publish();
        let holding: Vec<String> = report
            .atoms
            .iter()
            .map(|(a, h)| format!("{a} {}", if *h { "holds" } else { "does not hold" }))
            .collect();
        self.ctx
            .info(format!("session goal: {}", holding.join("; ")));
        if let Ok(json) = serde_json::to_string(&report.atoms) {
            self.ctx.live.recorder().marker(
                SESSION_STREAM,
                self.ctx.now(),
                &format!("{{\"goal_atoms\":{json}}}"),
            );
        }
        let objects = self.refresh_scene()?;
        Ok(Event::GoalChecked {
            satisfied: report.satisfied,
            objects,
        })
    }
}
