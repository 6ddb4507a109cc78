//! The "what" stage: the objects flicker and the SSVEP decoders rank them.

use super::*;

impl Runner {
    /// Scene indices of `objects` (the page offered), in their order.
    pub(super) fn scene_indices(
        &self,
        objects: &[ObjectChoice],
    ) -> Result<Vec<u32>, SessionFailure> {
        objects
            .iter()
            .map(|o| {
                self.offered
                    .iter()
                    .find(|(id, _)| *id == o.object_id)
                    .map(|&(_, i)| i)
                    .ok_or_else(|| SessionFailure::Task {
                        task: self.task.name.clone(),
                        reason: format!("{} is not in the scene", o.object_id),
                    })
            })
            .collect()
    }

    pub(super) async fn decode_object(
        &mut self,
        objects: &[ObjectChoice],
    ) -> Result<Event, SessionFailure> {
        let mut indices = self.scene_indices(objects)?;
        indices.truncate(self.cfg.freqs_hz.len());
        let n = indices.len();
        let freqs: Vec<f64> = self.cfg.freqs_hz[..n].to_vec();
        let (page, n_pages) = self.session.object_page();
        if n_pages > 1 {
            self.ctx.info(format!(
                "session what: page {} of {n_pages} of the {} objects: {}",
                page + 1,
                self.offered.len(),
                objects
                    .iter()
                    .map(|o| short(&o.object_id))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        let want = self.want();
        let intended = want
            .as_ref()
            .and_then(|w| objects.iter().position(|o| o.object_id == w.object_id));
        // The reject-and-retry path: look at the wrong object once.
        let wrong = self
            .script
            .as_ref()
            .and_then(|s| s.first_look_wrong.as_ref())
            .filter(|_| !self.looked_wrong)
            .and_then(|id| objects.iter().position(|o| o.object_id == *id))
            .filter(|&k| Some(k) != intended);
        let look_at = match wrong {
            Some(k) => {
                self.looked_wrong = true;
                self.ctx.info(format!(
                    "session what: the simulated participant looks at the {} by mistake",
                    short(&objects[k].object_id)
                ));
                Some(k)
            }
            None => intended,
        };
        if let Some(k) = look_at
            && let Some(&scene_index) = indices.get(k)
        {
            self.set_intent(participant::looking_at(scene_index));
        }
        let start_us = self.ctx.now();
        let plan: Vec<String> = objects
            .iter()
            .zip(&self.cfg.freqs_hz)
            .map(|(o, f)| format!("{} {f} Hz", short(&o.object_id)))
            .collect();
        // The flicker starts after a refresh measurement of about a second.
        let ends = start_us + ((self.cfg.ssvep_window_s + 1.2) * 1e6) as i64;
        self.ctx
            .detail(format!("Flicker: {}", plan.join(", ")), Some(ends));
        let flicker = self.ctx.stimulus.start_flicker(
            WHO,
            Some(indices),
            freqs,
            self.cfg.flicker_mode,
            self.cfg.ssvep_window_s,
        );
        let record = match flicker {
            Ok(run_id) => {
                self.watch_flicker(run_id).await;
                self.ctx.stimulus.wait_run(run_id).await
            }
            Err(why) => {
                self.failed("flicker", why)?;
                tokio::time::sleep(Duration::from_secs(1)).await;
                return Ok(Event::ObjectsRanked { ranked: Vec::new() });
            }
        };
        if self.override_pending.is_some() {
            self.rest();
            // The experimenter decided (and ended the flicker): nothing to decode.
            return Ok(Event::ObjectsRanked { ranked: Vec::new() });
        }
        let Some(window) = record
            .as_ref()
            .and_then(|r| crate::session::shown_flicker(&self.ctx.stimulus, r))
        else {
            self.rest();
            self.failed(
                "flicker",
                format!("the flicker did not complete: {record:?}"),
            )?;
            return Ok(Event::ObjectsRanked { ranked: Vec::new() });
        };
        // The participant keeps looking until the EEG covers the flicker: a simulated one's
        // EEG is made as the page's frames arrive, after the flicker has ended on screen.
        wait_for_eeg(self.ctx.live.eeg(), window.end_us, EEG_WAIT).await;
        self.rest();
        let trca = self.models.ssvep.as_ref();
        match ssvep::decode_with(
            self.ctx.live.eeg(),
            &window,
            &self.eeg_cfg.ssvep_channels,
            self.eeg_cfg.line_hz,
            trca.and_then(|m| m.decoder(self.cfg.ssvep_method)),
        ) {
            Ok(d) => {
                self.failures = 0;
                // live::ssvep records every completed flicker's decision already.
                self.ctx.info(format!(
                    "session what: {} over {:.2} s ranks {} (rho {})",
                    d.decoder.to_uppercase(),
                    d.window_s,
                    d.ranked
                        .iter()
                        .map(|&i| short(&objects[i].object_id).to_owned())
                        .collect::<Vec<_>>()
                        .join(" > "),
                    d.rho
                        .iter()
                        .map(|r| format!("{r:.2}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
                self.ctx.log.decisions.push(DecisionRecord {
                    stage: "what",
                    start_us,
                    end_us: self.ctx.now(),
                    n_options: n,
                    decoded: d.ranked.first().copied().unwrap_or(0),
                    intended: look_at,
                    scores: d.rho.clone(),
                });
                let labels = objects
                    .iter()
                    .map(|o| short(&o.object_id).to_owned())
                    .collect();
                self.ctx.show_decision("correlation", labels);
                Ok(Event::ObjectsRanked { ranked: d.ranked })
            }
            Err(e) => {
                self.failed("SSVEP decoding", e.to_string())?;
                Ok(Event::ObjectsRanked { ranked: Vec::new() })
            }
        }
    }

    /// While flicker run `run_id` runs: end it early when the experimenter has decided, or
    /// (with `[session.dynamic_stopping]` on) once its EEG so far makes the decision confident.
    pub(super) async fn watch_flicker(&mut self, run_id: u64) {
        let dynamic = self.cfg.dynamic_stopping.clone();
        let mut early: Option<ssvep::EarlyStop> = None;
        let mut planned = !dynamic.enabled;
        let mut step = 0;
        loop {
            let Some(run) = self.ctx.stimulus.with_log(|l| l.run(run_id).cloned()) else {
                return;
            };
            if run.outcome != RunOutcome::Running {
                return;
            }
            self.poll_inputs();
            let Some(flicker) = run.flicker else {
                // Its refresh is being measured.
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            };
            if self.override_pending.is_some() {
                // The decoder's answer would be replaced: the participant need not look on.
                self.end_flicker(run_id, "the experimenter decided");
                return;
            }
            if !planned {
                planned = true;
                let freqs_hz: Vec<f64> = flicker.planned.iter().map(|p| p.presented_hz).collect();
                let config = ssvep::EarlyStopConfig {
                    min_window_s: dynamic.min_window_s,
                    step_s: dynamic.step_s,
                    flicker_s: (flicker.end_server_us - flicker.onset_server_us) as f64 * 1e-6,
                    margin: dynamic.margin,
                    min_rho: dynamic.min_rho,
                };
                // The configured decoder, as the whole flicker is decided by.
                let trca = self.models.ssvep.as_ref();
                match ssvep::EarlyStop::new(
                    self.ctx.live.eeg(),
                    &freqs_hz,
                    &self.eeg_cfg.ssvep_channels,
                    self.eeg_cfg.line_hz,
                    &config,
                    trca.and_then(|m| m.decoder(self.cfg.ssvep_method)),
                ) {
                    Ok(e) => early = Some(e),
                    Err(e) => self.ctx.hub.log(
                        LogLevel::Warn,
                        format!("session what: no dynamic stopping for run {run_id}: {e}"),
                    ),
                }
            }
            // The last step ends with the flicker: the whole-flicker decision makes it.
            let due = early
                .as_ref()
                .filter(|e| step + 1 < e.n_steps())
                .and_then(|e| e.step_end_us(flicker.onset_server_us, step));
            let arrived = |t: i64| {
                self.ctx
                    .live
                    .eeg()
                    .span_us()
                    .is_some_and(|(_, newest)| newest >= t)
            };
            match (early.as_ref(), due) {
                (Some(e), Some(t)) if arrived(t) => {
                    match e.decide_step(self.ctx.live.eeg(), flicker.onset_server_us, step) {
                        Ok(noir_decode::stopping::Decision::Target {
                            class,
                            window_s,
                            score,
                            margin,
                            ..
                        }) => {
                            self.end_flicker(
                                run_id,
                                &format!(
                                    "dynamic stopping ({}): target {class} after a \
                                     {window_s:.2} s window (rho {score:.2}, margin {margin:.2})",
                                    e.decoder().to_uppercase()
                                ),
                            );
                            return;
                        }
                        Ok(_) => step += 1,
                        Err(e) => {
                            self.ctx.hub.log(
                                LogLevel::Warn,
                                format!("session what: dynamic stopping of run {run_id}: {e}"),
                            );
                            early = None;
                        }
                    }
                }
                _ => tokio::time::sleep(Duration::from_millis(20)).await,
            }
        }
    }

    pub(super) fn end_flicker(&self, run_id: u64, reason: &str) {
        if let Err(why) = self.ctx.stimulus.end_flicker_early(run_id, reason) {
            self.ctx.hub.log(
                LogLevel::Warn,
                format!("session what: flicker (run {run_id}) not ended early: {why}"),
            );
        }
    }
}
