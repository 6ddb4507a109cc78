//! The "how" stage (and the discrete "where"): MI over the options shown with MI symbols.

use super::*;

impl Runner {
    /// 4-class MI probabilities of `[start_us, +window_s)`, as (cue, probability).
    pub(super) async fn mi_in(
        &self,
        start_us: i64,
        window_s: f64,
    ) -> Result<Vec<(MiCue, f64)>, String> {
        let Some(mi) = &self.models.mi else {
            return Err("no MI model".into());
        };
        self.mi_of(mi, start_us, window_s).await
    }

    /// Class probabilities of model `mi` over `[start_us, +window_s)`, as (cue, probability).
    pub(super) async fn mi_of(
        &self,
        mi: &crate::session::models::MiModel,
        start_us: i64,
        window_s: f64,
    ) -> Result<Vec<(MiCue, f64)>, String> {
        let window = self.eeg_window(start_us, window_s).await?;
        let wanted: Vec<&str> = mi.channels.iter().map(String::as_str).collect();
        let picked = channels::pick(&window.ch_names, &wanted).map_err(|e| e.to_string())?;
        let trial = pick_rows(&window, &picked);
        let p = mi.model.predict_proba(&trial).map_err(|e| e.to_string())?;
        Ok(mi.classes.iter().copied().zip(p).collect())
    }

    /// Task-time MI over `labels` (option k is shown with MI symbol k).
    pub(super) async fn decode_choice(
        &mut self,
        stage: &'static str,
        instruction: &str,
        labels: &[String],
    ) -> Result<Event, SessionFailure> {
        let ranked_event = |ranked: Vec<usize>| match stage {
            "how" => Event::SkillsRanked { ranked },
            _ => Event::OptionsRanked { ranked },
        };
        if labels.len() == 1 {
            // One option: nothing to decode, the confirmation decides.
            return Ok(ranked_event(vec![0]));
        }
        // Skills are shown by their names in the paper ("Pick"), not their wire names.
        let shown: Vec<String> = match stage {
            "how" => labels.iter().map(|l| skill_label(l)).collect(),
            _ => labels.to_vec(),
        };
        let seq = match schedule::task_mi(
            instruction,
            &shown,
            self.cfg.mi_instruction_s,
            self.cfg.mi_window_s,
        ) {
            Ok(s) => s,
            Err(e) => {
                return Err(SessionFailure::Task {
                    task: self.task.name.clone(),
                    reason: format!("{stage}: {e}"),
                });
            }
        };
        let want = self.want();
        let intended = want.as_ref().and_then(|w| match stage {
            "how" => labels.iter().position(|l| *l == w.skill),
            _ => self.current_choice_wanted(w, labels),
        });
        let start_us = self.ctx.now();
        let run_id = match self.ctx.stimulus.start_sequence(
            WHO,
            RunKind::Session { what: stage.into() },
            &seq,
        ) {
            Ok(id) => id,
            Err(why) => {
                self.failed("MI screen", why)?;
                tokio::time::sleep(Duration::from_secs(1)).await;
                return Ok(ranked_event(Vec::new()));
            }
        };
        let window = self.first_window(run_id);
        let Some((w_start, w_end)) = window else {
            self.failed("MI screen", "no MI window".into())?;
            return Ok(ranked_event(Vec::new()));
        };
        let with_symbols: Vec<String> = shown
            .iter()
            .zip(MiCue::ALL)
            .map(|(l, c)| format!("{} {l}", c.symbol()))
            .collect();
        self.ctx.detail(
            format!("{instruction}: {}", with_symbols.join(", ")),
            Some(w_end),
        );
        if let Some(k) = intended {
            // Imagery starts when the options appear (2 s before the window).
            self.sleep_until(w_start - 2_000_000).await;
            self.set_intent(participant::imagining(MiCue::ALL[k]));
        }
        let Some(record) = self.wait_unless_decided(run_id).await else {
            // The experimenter chose: nothing to decode.
            return Ok(ranked_event(Vec::new()));
        };
        self.rest();
        if !record.is_some_and(|r| matches!(r.outcome, RunOutcome::Completed { .. })) {
            self.failed("MI screen", "the MI screen did not complete".into())?;
            return Ok(ranked_event(Vec::new()));
        }
        match self.mi_in(w_start, (w_end - w_start) as f64 * 1e-6).await {
            Ok(probs) => {
                self.failures = 0;
                // Option k is MI symbol k; classes beyond the options do not count.
                let mut scored: Vec<(usize, f64)> = probs
                    .iter()
                    .filter_map(|(cue, p)| {
                        let k = MiCue::ALL.iter().position(|c| c == cue)?;
                        (k < labels.len()).then_some((k, *p))
                    })
                    .collect();
                scored.sort_by(|a, b| b.1.total_cmp(&a.1));
                let ranked: Vec<usize> = scored.iter().map(|(k, _)| *k).collect();
                self.ctx.info(format!(
                    "session {stage}: MI ranks {}",
                    scored
                        .iter()
                        .map(|(k, p)| format!("{} {p:.2}", labels[*k]))
                        .collect::<Vec<_>>()
                        .join(" > ")
                ));
                let mut scores = vec![0.0; labels.len()];
                for (k, p) in &scored {
                    scores[*k] = *p;
                }
                self.ctx.log.decisions.push(DecisionRecord {
                    stage,
                    start_us,
                    end_us: self.ctx.now(),
                    n_options: labels.len(),
                    decoded: ranked.first().copied().unwrap_or(0),
                    intended,
                    scores,
                });
                self.ctx.show_decision("probability", shown.clone());
                Ok(ranked_event(ranked))
            }
            Err(why) => {
                self.failed("MI decoding", why)?;
                Ok(ranked_event(Vec::new()))
            }
        }
    }

    /// The option the participant wants for the parameter being chosen (the one whose options
    /// are `labels`).
    pub(super) fn current_choice_wanted(&self, want: &Want, labels: &[String]) -> Option<usize> {
        let name = noir_robot::skills::schema(
            catalog::skill_by_name(&want.skill)?,
            &Workspace::FRANKA,
            &[],
        )
        .params
        .into_iter()
        .find(|p| match &p.kind {
            noir_robot::skills::ParamKind::Choice { options } => {
                options.iter().map(|o| &o.label).eq(labels.iter())
            }
            _ => false,
        })?
        .name;
        want.values.iter().find_map(|(n, v)| match v {
            ParamValue::Choice(i) if *n == name => Some(*i),
            _ => None,
        })
    }
}
