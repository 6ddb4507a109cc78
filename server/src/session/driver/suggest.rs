//! Learning in the loop: a round's scene, the learner's suggestion, where the cursor starts,
//! and what is remembered when the round's skill completes.

use super::*;

#[derive(Debug)]
pub(super) struct RoundScene {
    features: SceneFeatures,
    image: RgbImage,
    png: axum::body::Bytes,
}

/// The round being decided or run, as the driver follows it.
#[derive(Debug)]
pub(super) struct Round {
    record: RoundRecord,
    /// The round's scene: its features, its image, and the PNG it came from (kept with the
    /// habit).
    scene: Option<RoundScene>,
    positions: Vec<ChosenPosition>,
}

impl Runner {
    /// Note in the round what the loop decided.
    pub(super) fn follow_round(&mut self, r: &Record) {
        let Some(round) = self.round.as_mut() else {
            return;
        };
        let RecordKind::Confirmed { proposal, .. } = &r.what else {
            return;
        };
        let rec = &mut round.record;
        match proposal {
            Proposal::Object { object_id } => rec.object_id = Some(object_id.clone()),
            Proposal::Skill { skill } => {
                rec.skill = Some(skill.clone());
                rec.selected_us = Some(r.t_us);
            }
            Proposal::Suggestion { object_id, skill } => {
                rec.object_id = Some(object_id.clone());
                rec.skill = Some(skill.clone());
                rec.selected_us = Some(r.t_us);
                rec.accepted = true;
            }
            Proposal::Param {
                name,
                value: ParamValue::Position(p),
            } => round.positions.push(ChosenPosition {
                param: name.clone(),
                position_m: *p,
                image_frac: self.view.project(ASPECT, *p),
            }),
            Proposal::Param { .. } => {}
        }
    }

    /// A round begins (the learner asked, or the first flicker): its scene's features, when
    /// learning.
    pub(super) fn begin_round(&mut self) {
        let start_us = self.ctx.now();
        let scene = self.habits.as_mut().and_then(|habits| {
            let png = self
                .ctx
                .stimulus
                .current_scene()
                .and_then(|info| self.ctx.stimulus.scene_png(info.scene_id))?;
            let encoded = RgbImage::decode_png(&png, std::path::Path::new("the current scene"))
                .map_err(|e| e.to_string())
                .and_then(|image| match habits.encode(&image) {
                    Ok(features) => Ok((features, image)),
                    Err(e) => Err(e.to_string()),
                });
            match encoded {
                Ok((features, image)) => Some(RoundScene {
                    features,
                    image,
                    png,
                }),
                Err(e) => {
                    self.ctx.hub.log(
                        LogLevel::Warn,
                        format!("session learning: the scene could not be encoded: {e}"),
                    );
                    None
                }
            }
        });
        self.round = Some(Box::new(Round {
            record: RoundRecord {
                start_us,
                selected_us: None,
                object_id: None,
                skill: None,
                suggested: None,
                accepted: false,
            },
            scene,
            positions: Vec::new(),
        }));
    }

    /// The learner's proposal for this round's scene.
    pub(super) fn suggest(&mut self, objects: &[ObjectChoice]) -> Event {
        let offered: Vec<String> = objects.iter().map(|o| o.object_id.clone()).collect();
        let found = match (self.habits.as_deref(), self.round.as_deref()) {
            (
                Some(habits),
                Some(Round {
                    scene: Some(scene), ..
                }),
            ) => habits.suggest(&scene.features, &offered),
            _ => None,
        };
        let suggested = found.map(|(s, distance)| {
            self.ctx.info(format!(
                "session learning: suggests {} the {} (confidence {:.2}, scene distance {distance:.3})",
                s.skill,
                short(&s.object_id),
                s.confidence
            ));
            if let Some(round) = self.round.as_mut() {
                round.record.suggested = Some(s.clone());
            }
            s
        });
        Event::Suggestion { suggested }
    }

    /// The round's skill ended with `outcome` (as `log.skills` records it): the round is
    /// recorded, and remembered when the skill completed.
    pub(super) fn end_round(&mut self, outcome: &SkillOutcome) {
        let Some(round) = self.round.take() else {
            return;
        };
        let rec = &round.record;
        if let (SkillOutcome::Completed, Some(habits), Some(scene), Some(o), Some(k)) = (
            outcome,
            self.habits.as_mut(),
            &round.scene,
            &rec.object_id,
            &rec.skill,
        ) {
            let t_us = self.ctx.hub.now_us();
            if let Err(e) = habits.remember(
                t_us,
                &self.task.name,
                o,
                k,
                round.positions.clone(),
                &scene.features,
                &scene.png,
            ) {
                self.ctx.hub.log(
                    LogLevel::Warn,
                    format!("session learning: not remembered: {e}"),
                );
            }
        }
        self.ctx.log.learning.rounds.push(round.record);
    }

    /// Where the cursor starts for `param`: where the participant put it last time they ran
    /// this round's skill on its object, found on this scene, else `start`.
    pub(super) fn cursor_start(&self, param: &str, start: [f64; 3]) -> ([f64; 3], bool) {
        let learned = match (self.habits.as_deref(), self.round.as_deref()) {
            (
                Some(habits),
                Some(Round {
                    scene: Some(scene),
                    record:
                        RoundRecord {
                            object_id: Some(o),
                            skill: Some(k),
                            ..
                        },
                    ..
                }),
            ) => habits.cursor_start(
                &scene.features,
                Some(&scene.image),
                (o, k, param),
                |frac, z_m| self.view.unproject_at_height(ASPECT, frac, z_m),
            ),
            _ => None,
        };
        match learned {
            Some(found) if self.view.project(ASPECT, found.position_m()).is_some() => {
                let p = found.position_m();
                let how = match found {
                    CursorStart::Predicted { score, .. } => format!(
                        "where the participant put it last time, found on this scene (match {score:.2})"
                    ),
                    CursorStart::Remembered { .. } => {
                        "where the participant put it last time".to_owned()
                    }
                };
                self.ctx.info(format!(
                    "session where: the {param} cursor starts {how}: ({:.3}, {:.3}, {:.3}) m",
                    p[0], p[1], p[2]
                ));
                (p, true)
            }
            _ => (start, false),
        }
    }
}
