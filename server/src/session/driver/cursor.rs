//! The "where" stage for positions: the MI-driven cursor, step by step, with EMG to stop it.

use super::*;

impl Runner {
    pub(super) fn z_fraction(z_m: f64) -> f64 {
        let ws = Workspace::FRANKA;
        ((z_m - ws.min_m[2]) / (ws.max_m[2] - ws.min_m[2])).clamp(0.0, 1.0)
    }

    pub(super) fn z_of_fraction(f: f64) -> f64 {
        let ws = Workspace::FRANKA;
        ws.min_m[2] + f * (ws.max_m[2] - ws.min_m[2])
    }

    /// The cursor: x, then y, then z (`[session] cursor_mode = "axes"`), or the image plane at
    /// once and then z (`"planar"`), one MI step per window; a clench ends an axis (the plane).
    pub(super) async fn choose_position(
        &mut self,
        param: &str,
        start: [f64; 3],
    ) -> Result<Event, SessionFailure> {
        let (start, learned_start) = self.cursor_start(param, start);
        let want = self.want().and_then(|w| {
            w.values.iter().find_map(|(n, v)| match v {
                ParamValue::Position(p) if n == param => Some(*p),
                _ => None,
            })
        });
        let Some(xy0) = self.view.project(ASPECT, start) else {
            return Err(SessionFailure::Task {
                task: self.task.name.clone(),
                reason: format!("the start point {start:?} is not in view"),
            });
        };
        // Image position is read at the start's height; z is then a height of its own.
        let target = want.and_then(|t| {
            let xy = self.view.project(ASPECT, [t[0], t[1], start[2]])?;
            Some(CursorPosition {
                x: xy[0],
                y: xy[1],
                z: Self::z_fraction(t[2]),
            })
        });
        let mut position = CursorPosition {
            x: xy0[0],
            y: xy0[1],
            z: Self::z_fraction(start[2]),
        };
        let first = [position.x, position.y, position.z];
        let mut n_steps = 0;
        let (axes, plane_steps): (&[CursorAxis], u32) = match self.cfg.cursor_mode {
            CursorMode::Axes => (&[CursorAxis::X, CursorAxis::Y, CursorAxis::Z], 1),
            // The plane covers two axes' way.
            CursorMode::Planar => (&[CursorAxis::Xy, CursorAxis::Z], 2),
        };
        for &axis in axes {
            self.ctx
                .stimulus
                .control(WHO, ControlCommand::ShowCursor { position, axis });
            let max_steps = match axis {
                CursorAxis::Xy => self.cfg.cursor_max_steps * plane_steps,
                _ => self.cfg.cursor_max_steps,
            };
            for _ in 0..max_steps {
                n_steps += 1;
                if self.cursor_step(axis, position, target).await? {
                    break;
                }
                // A cursor runs many windows: the emergency stop must not wait for them.
                self.poll_inputs();
                if self.stop_requested {
                    return Err(self.stop_now());
                }
                if let Some(c) = self.ctx.stimulus.cursor() {
                    position = c.position;
                }
            }
        }
        let Some(ground) =
            self.view
                .unproject_at_height(ASPECT, [position.x, position.y], start[2])
        else {
            self.failed("cursor", "the cursor points above the horizon".into())?;
            return Ok(Event::PositionChosen { position: start });
        };
        let chosen = [ground[0], ground[1], Self::z_of_fraction(position.z)];
        self.ctx.log.learning.cursors.push(CursorRecord {
            param: param.to_owned(),
            learned_start,
            start: first,
            end: [position.x, position.y, position.z],
            n_steps,
        });
        self.ctx.info(format!(
            "session where: {param} at ({:.3}, {:.3}, {:.3}) m",
            chosen[0], chosen[1], chosen[2]
        ));
        Ok(Event::PositionChosen { position: chosen })
    }

    /// One cursor window along `axis` (or in the plane): the simulated participant imagines
    /// toward `target` or clenches; a clench in the window's last half second ends the axis
    /// (`true`), otherwise MI moves the cursor: along an axis by the 2-class model (or the
    /// 4-class model's hands), left -, right +; in the plane by the 4-class model
    /// (`noir_stimulus::cursor::plane_step`).
    pub(super) async fn cursor_step(
        &mut self,
        axis: CursorAxis,
        position: CursorPosition,
        target: Option<CursorPosition>,
    ) -> Result<bool, SessionFailure> {
        let step = self.cfg.cursor_step;
        let planar = axis == CursorAxis::Xy;
        let (stage, options): (&'static str, &[MiCue]) = if planar {
            ("plane", &MiCue::ALL)
        } else {
            ("cursor", &[MiCue::Left, MiCue::Right])
        };
        // Outer: whether the participant's wish is known; inner `None`: stop here.
        let intended: Option<Option<MiCue>> = target.map(|t| match axis {
            CursorAxis::Xy => {
                participant::plane_cue([position.x, position.y], [t.x, t.y], step * 0.5)
            }
            CursorAxis::X => participant::axis_cue(position.x, t.x, step * 0.5),
            CursorAxis::Y => participant::axis_cue(position.y, t.y, step * 0.5),
            CursorAxis::Z => participant::axis_cue(position.z, t.z, step * 0.5),
        });
        match intended {
            Some(None) => self.set_intent(participant::clenching(true)),
            Some(Some(cue)) => self.set_intent(participant::imagining(cue)),
            None => {}
        }
        let stop_index = options.len();
        let intended_index = intended.map(|i| {
            i.and_then(|c| options.iter().position(|o| *o == c))
                .unwrap_or(stop_index)
        });
        let t0 = self.ctx.now();
        let window_s = self.cfg.cursor_window_s;
        let classes = options
            .iter()
            .map(|&c| format!("{} {}", c.symbol(), cue_name(c)))
            .collect::<Vec<_>>()
            .join(", ");
        self.ctx.detail(
            format!(
                "Cursor along {axis:?} at ({:.2}, {:.2}, {:.2}): {classes}, clench to stop",
                position.x, position.y, position.z
            ),
            Some(t0 + (window_s * 1e6) as i64),
        );
        self.sleep_until(t0 + (window_s * 1e6) as i64).await;
        self.rest();
        // The last half second for the clench, the rest after the reaction for MI.
        let emg_start = t0 + ((window_s - 0.5) * 1e6) as i64;
        let (clenched, emg_score) = match self.clench_in(emg_start, 0.5).await {
            Ok(c) => c,
            Err(why) => {
                self.failed("cursor EMG", why)?;
                return Ok(false);
            }
        };
        let mut record = DecisionRecord {
            stage,
            start_us: t0,
            end_us: self.ctx.now(),
            n_options: options.len() + 1,
            decoded: stop_index,
            intended: intended_index,
            scores: vec![0.0; options.len() + 1],
        };
        record.scores[stop_index] = emg_score;
        if clenched {
            self.ctx.log.decisions.push(record);
            self.ctx
                .show_decision("probability", cursor_labels(options));
            return Ok(true);
        }
        // The axes' hands come from the 2-class model when it is calibrated.
        let model = match (planar, &self.models.mi2) {
            (false, Some(mi2)) => mi2,
            _ => match &self.models.mi {
                Some(mi) => mi,
                None => return Err(SessionFailure::NoModel("MI")),
            },
        };
        let probs = match self.mi_of(model, t0 + 300_000, window_s - 0.3).await {
            Ok(p) => p,
            Err(why) => {
                self.failed("cursor MI", why)?;
                return Ok(false);
            }
        };
        let p = |cue: MiCue| {
            probs
                .iter()
                .find(|(c, _)| *c == cue)
                .map_or(0.0, |(_, p)| *p)
        };
        for (k, &cue) in options.iter().enumerate() {
            record.scores[k] = p(cue);
        }
        // The most probable option (the first of equals).
        record.decoded = (1..options.len()).fold(0, |best, k| {
            if record.scores[k] > record.scores[best] {
                k
            } else {
                best
            }
        });
        let (dx, dy, dz) = if planar {
            let (dx, dy) = noir_stimulus::cursor::plane_step(&probs, step);
            (dx, dy, 0.0)
        } else {
            // A 2-way decision: a whole step (the cursor keeps only the axis's component).
            let d = if options[record.decoded] == MiCue::Right {
                step
            } else {
                -step
            };
            (d, d, d)
        };
        self.ctx.log.decisions.push(record);
        self.ctx
            .show_decision("probability", cursor_labels(options));
        self.ctx
            .stimulus
            .control(WHO, ControlCommand::MoveCursor { dx, dy, dz });
        Ok(false)
    }
}

/// What the cursor's decisions score: its MI classes and the EMG.
fn cursor_labels(options: &[MiCue]) -> Vec<String> {
    let mut labels: Vec<String> = options.iter().map(|&c| cue_name(c)).collect();
    labels.push("EMG / threshold".into());
    labels
}
