//! NOIR's decision loop (the paper's Sec. 3.2) as a pure state machine: **what** object (SSVEP),
//! **how** (which skill, MI), **where** (the skill's parameters: a position by cursor, a discrete
//! option by MI), each decision proposed and then **confirmed** ("clench if incorrect"), then
//! **execute**, and again until the task's goal holds.
//!
//! The machine does no I/O and keeps no clock: the server feeds it [`Event`]s stamped with the
//! server time, and carries out the [`Command`]s it returns (run a decoder, show a prompt, run
//! a skill). Every stage, decision, confirmation and interruption also comes out as a
//! [`Record`] for the session's recording and its metrics.

use serde::Serialize;
use thiserror::Error;

/// A selectable object of the current scene.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectChoice {
    pub object_id: String,
    pub label: String,
}

/// How a skill parameter is chosen.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ParamKind {
    /// A 3-D position, chosen with the cursor (x, then y, then z, or 2-D then z).
    Position { start: [f64; 3] },
    /// One of a few options (gripper orientation, axis, direction), chosen by MI.
    Choice { labels: Vec<String> },
}

/// A skill parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Param {
    pub name: String,
    pub kind: ParamKind,
}

/// A skill that can act on an object, with the parameters the participant must choose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SkillChoice {
    pub skill: String,
    pub params: Vec<Param>,
}

/// A chosen parameter value.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ParamValue {
    Position([f64; 3]),
    Choice(usize),
}

/// What the loop asks the participant to confirm.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "what", rename_all = "snake_case")]
pub enum Proposal {
    Object {
        object_id: String,
    },
    Skill {
        skill: String,
    },
    Param {
        name: String,
        value: ParamValue,
    },
    /// What the robot learned this person tends to do here: an object and a skill at once,
    /// put to the participant instead of the SSVEP and MI decisions.
    Suggestion {
        object_id: String,
        skill: String,
    },
}

/// What the robot's learning proposes for this round (the server's suggestion, from what this
/// person chose in similar scenes before).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Suggested {
    pub object_id: String,
    pub skill: String,
    /// In [0, 1], as the learner rates it (the server only sends confident ones).
    pub confidence: f64,
}

/// The loop's stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Idle,
    What,
    How,
    Where,
    Confirm,
    Execute,
    /// A clench stopped the running skill; waiting for the robot to report it stopped.
    Interrupting,
    CheckGoal,
    Done,
    Paused,
    Stopped,
}

/// Something that happened, at server time `t_us`.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Begin (or begin again) with the scene's selectable objects (offered a page of
    /// [`LoopConfig::targets`] at a time).
    Start {
        objects: Vec<ObjectChoice>,
    },
    /// The SSVEP decoder's ranking of the objects (indices into the scene's objects, best first).
    ObjectsRanked {
        ranked: Vec<usize>,
    },
    /// The learner's answer to [`Command::Suggest`]: a proposal, or none (then the round is
    /// decoded as usual).
    Suggestion {
        suggested: Option<Suggested>,
    },
    /// The MI decoder's ranking of the offered skills (indices into the offer, best first).
    SkillsRanked {
        ranked: Vec<usize>,
    },
    /// The cursor settled on a position for the current parameter.
    PositionChosen {
        position: [f64; 3],
    },
    /// The MI decoder's ranking of the current parameter's options.
    OptionsRanked {
        ranked: Vec<usize>,
    },
    /// The confirmation window closed: `clenched` means the participant rejected the proposal.
    Confirmation {
        clenched: bool,
    },
    /// A clench was detected while a skill ran.
    ClenchDuringExecution,
    /// The robot finished (or stopped) the skill.
    SkillFinished {
        outcome: SkillOutcome,
    },
    /// Whether the task's goal holds now; `objects` are the scene's selectable objects for the
    /// next round (from their first page).
    GoalChecked {
        satisfied: bool,
        objects: Vec<ObjectChoice>,
    },
    /// The experimenter decided the current decision instead of the decoder (an index as the
    /// decoder would rank it): that is their explicit accept, so it is not put to the
    /// participant's confirmation. While a proposal waits for it, 0 accepts and anything else
    /// rejects on the participant's behalf.
    Override {
        index: usize,
    },
    Pause,
    Resume,
    Stop,
}

/// How a skill run ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum SkillOutcome {
    Completed,
    Interrupted,
    /// Refused before moving (invalid parameters, unreachable) or failed while moving.
    Failed {
        reason: String,
    },
}

/// What the server must do next.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum Command {
    /// Ask the learner whether it has a confident (object, skill) for the scene now (one of
    /// `objects`, the scene's selectable objects); answered by [`Event::Suggestion`].
    Suggest { objects: Vec<ObjectChoice> },
    /// Flicker the objects (a page of the scene's) and decode which one the participant
    /// attends.
    DecodeObject { objects: Vec<ObjectChoice> },
    /// Show the skills on the MI options screen and decode the chosen one.
    DecodeSkill {
        object_id: String,
        skills: Vec<String>,
    },
    /// Run the cursor for a position parameter, from `start`.
    ChoosePosition { param: String, start: [f64; 3] },
    /// Show a parameter's options on the MI screen and decode the chosen one.
    DecodeOption { param: String, labels: Vec<String> },
    /// Show the proposal, "clench if incorrect", and open the confirmation window.
    Confirm { proposal: Proposal },
    RunSkill {
        object_id: String,
        skill: String,
        params: Vec<(String, ParamValue)>,
    },
    /// Stop the robot now (a clench during execution, a stop).
    InterruptRobot,
    /// Evaluate the task's goal on the robot's state.
    CheckGoal,
    /// The task is done.
    Finished,
}

/// One line of the session's history.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Record {
    pub t_us: i64,
    pub stage: Stage,
    pub what: RecordKind,
}

/// What a [`Record`] says.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "record", rename_all = "snake_case")]
pub enum RecordKind {
    StageEntered,
    Decided {
        proposal: Proposal,
        by_experimenter: bool,
    },
    /// Accepted: by a confirmation window that passed without a clench, or by the experimenter
    /// (their override, or their accept of a waiting proposal).
    Confirmed {
        proposal: Proposal,
        by_experimenter: bool,
    },
    Rejected {
        proposal: Proposal,
        by_experimenter: bool,
    },
    SkillStarted {
        skill: String,
    },
    SkillEnded {
        skill: String,
        outcome: SkillOutcome,
    },
    Interrupted,
    GoalChecked {
        satisfied: bool,
    },
    /// An event that does not fit the stage was ignored.
    Ignored {
        event: String,
    },
}

/// Why the loop was configured wrong.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SessionError {
    #[error("max_alternatives must be at least 1")]
    NoAlternatives,
    #[error("targets must be at least 1")]
    NoTargets,
}

/// Settings of the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopConfig {
    /// After a rejection, how many next-ranked candidates are proposed before decoding again.
    pub max_alternatives: usize,
    /// Most objects offered at once (one per flicker frequency). A scene with more is offered
    /// in pages of this many: a round whose every proposal was rejected moves on to the next
    /// page (after the last, the first again).
    pub targets: usize,
    /// Each round first asks the learner for a suggestion ([`Command::Suggest`]); a rejected
    /// one is not asked again that round.
    pub suggestions: bool,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            max_alternatives: 2,
            targets: 4,
            suggestions: false,
        }
    }
}

/// Which skills apply to an object, supplied by the robot side.
pub trait SkillCatalog {
    /// The skills (k ≤ 4 are offered) valid for this object now.
    fn skills_for(&self, object_id: &str) -> Vec<SkillChoice>;
}

/// What is being decided now.
#[derive(Debug, Clone, PartialEq)]
enum Decision {
    Object,
    Skill,
    Param,
    /// The learner's (object, skill): indices into the page offered and its object's skills.
    Suggestion {
        object: usize,
        skill: usize,
    },
}

/// The loop.
#[derive(Debug, Clone)]
pub struct Session {
    config: LoopConfig,
    stage: Stage,
    before_pause: Stage,
    /// The scene's selectable objects, all pages.
    scene_objects: Vec<ObjectChoice>,
    /// The page offered now, and its objects (what decisions index).
    page: usize,
    objects: Vec<ObjectChoice>,
    object: Option<usize>,
    skills: Vec<SkillChoice>,
    skill: Option<usize>,
    param_values: Vec<(String, ParamValue)>,
    /// The decision being confirmed: its ranking and which entry is proposed.
    decision: Option<(Decision, Vec<usize>, usize)>,
    pending_value: Option<ParamValue>,
    /// This round may still ask the learner (it has not, or its answer was lost to a pause).
    may_suggest: bool,
    /// A [`Command::Suggest`] is waiting for its answer.
    awaiting_suggestion: bool,
    n_skills_run: u32,
    records: Vec<Record>,
}

/// Most skills offered on one MI screen (the four MI symbols).
pub const MAX_SKILLS: usize = 4;

impl Session {
    pub fn new(config: LoopConfig) -> Result<Session, SessionError> {
        if config.max_alternatives == 0 {
            return Err(SessionError::NoAlternatives);
        }
        if config.targets == 0 {
            return Err(SessionError::NoTargets);
        }
        Ok(Session {
            config,
            stage: Stage::Idle,
            before_pause: Stage::Idle,
            scene_objects: Vec::new(),
            page: 0,
            objects: Vec::new(),
            object: None,
            skills: Vec::new(),
            skill: None,
            param_values: Vec::new(),
            decision: None,
            pending_value: None,
            may_suggest: false,
            awaiting_suggestion: false,
            n_skills_run: 0,
            records: Vec::new(),
        })
    }

    pub fn stage(&self) -> Stage {
        self.stage
    }

    /// Skills executed so far (the paper's task horizon).
    pub fn n_skills_run(&self) -> u32 {
        self.n_skills_run
    }

    /// The page of the scene's objects offered now and how many there are (from 0).
    pub fn object_page(&self) -> (usize, usize) {
        (self.page, self.n_pages())
    }

    fn n_pages(&self) -> usize {
        self.scene_objects
            .len()
            .div_ceil(self.config.targets)
            .max(1)
    }

    /// Records since the last call.
    pub fn take_records(&mut self) -> Vec<Record> {
        std::mem::take(&mut self.records)
    }

    /// Handle `event` at server time `t_us`; the commands to carry out, in order.
    pub fn handle(&mut self, t_us: i64, event: Event, catalog: &dyn SkillCatalog) -> Vec<Command> {
        match (self.stage, event) {
            (_, Event::Stop) => {
                let running = self.stage == Stage::Execute;
                self.enter(t_us, Stage::Stopped);
                if running {
                    vec![Command::InterruptRobot]
                } else {
                    Vec::new()
                }
            }
            (Stage::Paused, Event::Resume) => {
                let back = self.before_pause;
                self.enter(t_us, back);
                // A decision stage starts its decoding again; execution was never paused.
                self.restart_stage(t_us)
            }
            (Stage::Execute | Stage::Interrupting, Event::Pause) => Vec::new(),
            (Stage::Stopped | Stage::Done | Stage::Paused, e) => {
                self.ignored(t_us, &e);
                Vec::new()
            }
            (_, Event::Pause) => {
                self.before_pause = self.stage;
                self.enter(t_us, Stage::Paused);
                Vec::new()
            }
            (_, Event::Start { objects }) => {
                self.scene_objects = objects;
                self.page = 0;
                self.may_suggest = true;
                self.begin_what(t_us)
            }
            (Stage::What, Event::Suggestion { suggested }) if self.awaiting_suggestion => {
                self.awaiting_suggestion = false;
                self.on_suggestion(t_us, suggested, catalog)
            }
            (Stage::What, Event::ObjectsRanked { ranked }) => {
                self.propose(t_us, Decision::Object, ranked, 0, false)
            }
            (Stage::How, Event::SkillsRanked { ranked }) => {
                self.propose(t_us, Decision::Skill, ranked, 0, false)
            }
            (Stage::Where, Event::OptionsRanked { ranked }) => {
                self.propose(t_us, Decision::Param, ranked, 0, false)
            }
            (Stage::Where, Event::PositionChosen { position }) => {
                self.pending_value = Some(ParamValue::Position(position));
                self.propose(t_us, Decision::Param, vec![0], 0, false)
            }
            (Stage::What, Event::Override { index }) => {
                self.decide_by_experimenter(t_us, Decision::Object, index, catalog)
            }
            (Stage::How, Event::Override { index }) => {
                self.decide_by_experimenter(t_us, Decision::Skill, index, catalog)
            }
            (Stage::Where, Event::Override { index }) => {
                self.decide_by_experimenter(t_us, Decision::Param, index, catalog)
            }
            (Stage::Confirm, Event::Confirmation { clenched }) => {
                self.on_confirmation(t_us, clenched, false, catalog)
            }
            (Stage::Confirm, Event::Override { index }) => {
                // The experimenter accepts (0) or rejects (anything else) on the participant's behalf.
                self.on_confirmation(t_us, index != 0, true, catalog)
            }
            (Stage::Execute, Event::ClenchDuringExecution) => {
                self.record(t_us, RecordKind::Interrupted);
                self.enter(t_us, Stage::Interrupting);
                vec![Command::InterruptRobot]
            }
            (Stage::Execute | Stage::Interrupting, Event::SkillFinished { outcome }) => {
                let skill = self.current_skill_name();
                self.record(
                    t_us,
                    RecordKind::SkillEnded {
                        skill,
                        outcome: outcome.clone(),
                    },
                );
                if outcome == SkillOutcome::Completed {
                    self.n_skills_run += 1;
                }
                self.enter(t_us, Stage::CheckGoal);
                vec![Command::CheckGoal]
            }
            (Stage::CheckGoal, Event::GoalChecked { satisfied, objects }) => {
                self.record(t_us, RecordKind::GoalChecked { satisfied });
                if satisfied {
                    self.enter(t_us, Stage::Done);
                    vec![Command::Finished]
                } else {
                    self.scene_objects = objects;
                    self.page = 0;
                    self.may_suggest = true;
                    self.begin_what(t_us)
                }
            }
            (_, e) => {
                self.ignored(t_us, &e);
                Vec::new()
            }
        }
    }

    fn begin_what(&mut self, t_us: i64) -> Vec<Command> {
        self.object = None;
        self.skill = None;
        self.skills.clear();
        self.param_values.clear();
        self.decision = None;
        self.pending_value = None;
        self.awaiting_suggestion = false;
        self.page %= self.n_pages();
        let first = (self.page * self.config.targets).min(self.scene_objects.len());
        let last = (first + self.config.targets).min(self.scene_objects.len());
        self.objects = self.scene_objects[first..last].to_vec();
        self.enter(t_us, Stage::What);
        if self.config.suggestions && std::mem::take(&mut self.may_suggest) {
            // The page stays offered meanwhile, so an experimenter's override indexes it.
            self.awaiting_suggestion = true;
            return vec![Command::Suggest {
                objects: self.scene_objects.clone(),
            }];
        }
        vec![Command::DecodeObject {
            objects: self.objects.clone(),
        }]
    }

    /// Propose entry `at` of `ranked` for confirmation, or fall back when it does not exist.
    fn propose(
        &mut self,
        t_us: i64,
        decision: Decision,
        ranked: Vec<usize>,
        at: usize,
        by_experimenter: bool,
    ) -> Vec<Command> {
        let n_choices = self.n_choices(&decision);
        // Keep only valid, distinct indices, in rank order.
        let mut valid: Vec<usize> = Vec::with_capacity(ranked.len());
        for i in ranked {
            if i < n_choices && !valid.contains(&i) {
                valid.push(i);
            }
        }
        let Some(proposal) = valid.get(at).and_then(|&i| self.proposal(&decision, i)) else {
            return self.redecide(t_us, &decision);
        };
        self.record(
            t_us,
            RecordKind::Decided {
                proposal: proposal.clone(),
                by_experimenter,
            },
        );
        self.decision = Some((decision, valid, at));
        self.enter(t_us, Stage::Confirm);
        vec![Command::Confirm { proposal }]
    }

    /// The experimenter's choice `index` for `decision`, accepted as it is: recorded as decided
    /// and confirmed by them, and the loop goes on (an index that names nothing decides again).
    fn decide_by_experimenter(
        &mut self,
        t_us: i64,
        decision: Decision,
        index: usize,
        catalog: &dyn SkillCatalog,
    ) -> Vec<Command> {
        let proposal = (index < self.n_choices(&decision))
            .then(|| self.proposal(&decision, index))
            .flatten();
        let Some(proposal) = proposal else {
            return self.redecide(t_us, &decision);
        };
        self.record(
            t_us,
            RecordKind::Decided {
                proposal,
                by_experimenter: true,
            },
        );
        self.decision = Some((decision, vec![index], 0));
        self.on_confirmation(t_us, false, true, catalog)
    }

    /// How many options `decision` has now (a position: the one the cursor chose).
    fn n_choices(&self, decision: &Decision) -> usize {
        match decision {
            Decision::Object => self.objects.len(),
            Decision::Skill => self.skills.len(),
            Decision::Param => match self.current_param().map(|p| &p.kind) {
                Some(ParamKind::Choice { labels }) => labels.len(),
                Some(ParamKind::Position { .. }) => 1,
                None => 0,
            },
            Decision::Suggestion { .. } => 1,
        }
    }

    fn proposal(&self, decision: &Decision, i: usize) -> Option<Proposal> {
        match decision {
            Decision::Object => self.objects.get(i).map(|o| Proposal::Object {
                object_id: o.object_id.clone(),
            }),
            Decision::Skill => self.skills.get(i).map(|s| Proposal::Skill {
                skill: s.skill.clone(),
            }),
            Decision::Param => {
                let param = self.current_param()?;
                let value = match &param.kind {
                    ParamKind::Choice { .. } => ParamValue::Choice(i),
                    ParamKind::Position { .. } => self.pending_value.clone()?,
                };
                Some(Proposal::Param {
                    name: param.name.clone(),
                    value,
                })
            }
            Decision::Suggestion { object, skill } => Some(Proposal::Suggestion {
                object_id: self.objects.get(*object)?.object_id.clone(),
                skill: self.skills.get(*skill)?.skill.clone(),
            }),
        }
    }

    /// The proposal waiting in `self.decision` rejected (`clenched`) or accepted, by the
    /// participant's window or `by_experimenter`.
    fn on_confirmation(
        &mut self,
        t_us: i64,
        clenched: bool,
        by_experimenter: bool,
        catalog: &dyn SkillCatalog,
    ) -> Vec<Command> {
        let Some((decision, ranked, at)) = self.decision.take() else {
            return Vec::new();
        };
        let Some(&index) = ranked.get(at) else {
            return self.redecide(t_us, &decision);
        };
        let Some(proposal) = self.proposal(&decision, index) else {
            return self.redecide(t_us, &decision);
        };
        if clenched {
            self.record(
                t_us,
                RecordKind::Rejected {
                    proposal,
                    by_experimenter,
                },
            );
            // The next-ranked candidate, up to max_alternatives; then decode again.
            if at + 1 < self.config.max_alternatives.min(ranked.len()) {
                return self.propose(t_us, decision, ranked, at + 1, false);
            }
            match decision {
                // None of this page's candidates: the next page (the wanted object may be
                // there).
                Decision::Object => self.page += 1,
                // Decoded as usual from the first page.
                Decision::Suggestion { .. } => self.page = 0,
                _ => {}
            }
            return self.redecide(t_us, &decision);
        }
        self.record(
            t_us,
            RecordKind::Confirmed {
                proposal,
                by_experimenter,
            },
        );
        match decision {
            Decision::Object => {
                self.object = Some(index);
                let object_id = self.objects[index].object_id.clone();
                self.skills = catalog.skills_for(&object_id);
                self.skills.truncate(MAX_SKILLS);
                if self.skills.is_empty() {
                    // Nothing can act on it: choose again.
                    return self.begin_what(t_us);
                }
                self.begin_how(t_us)
            }
            Decision::Skill => {
                self.skill = Some(index);
                self.param_values.clear();
                self.begin_param(t_us)
            }
            Decision::Suggestion { object, skill } => {
                self.object = Some(object);
                self.skill = Some(skill);
                self.param_values.clear();
                self.begin_param(t_us)
            }
            Decision::Param => {
                let Some(param) = self.current_param().cloned() else {
                    return self.begin_what(t_us);
                };
                let value = match param.kind {
                    ParamKind::Choice { .. } => ParamValue::Choice(index),
                    ParamKind::Position { .. } => match self.pending_value.take() {
                        Some(v) => v,
                        None => return self.begin_param(t_us),
                    },
                };
                self.param_values.push((param.name, value));
                self.begin_param(t_us)
            }
        }
    }

    /// The decision could not be settled from this ranking: decode it again.
    fn redecide(&mut self, t_us: i64, decision: &Decision) -> Vec<Command> {
        match decision {
            Decision::Object | Decision::Suggestion { .. } => self.begin_what(t_us),
            Decision::Skill => self.begin_how(t_us),
            Decision::Param => {
                self.pending_value = None;
                self.begin_param(t_us)
            }
        }
    }

    /// The learner's answer: a suggestion of an object on offer and a skill the catalog has
    /// for it now is put to the participant's confirmation; anything else (none, an object
    /// not in the scene, a skill it does not offer) is decoded as usual.
    fn on_suggestion(
        &mut self,
        t_us: i64,
        suggested: Option<Suggested>,
        catalog: &dyn SkillCatalog,
    ) -> Vec<Command> {
        let found = suggested.and_then(|s| {
            let at = self
                .scene_objects
                .iter()
                .position(|o| o.object_id == s.object_id)?;
            let mut skills = catalog.skills_for(&s.object_id);
            skills.truncate(MAX_SKILLS);
            let skill = skills.iter().position(|k| k.skill == s.skill)?;
            Some((at, skills, skill))
        });
        let Some((at, skills, skill)) = found else {
            return self.begin_what(t_us);
        };
        // The suggested object's page is the one offered: the decisions index it.
        let targets = self.config.targets;
        self.page = at / targets;
        let first = self.page * targets;
        let last = (first + targets).min(self.scene_objects.len());
        self.objects = self.scene_objects[first..last].to_vec();
        self.skills = skills;
        let decision = Decision::Suggestion {
            object: at - first,
            skill,
        };
        self.propose(t_us, decision, vec![0], 0, false)
    }

    fn begin_how(&mut self, t_us: i64) -> Vec<Command> {
        self.enter(t_us, Stage::How);
        let Some(object) = self.object.and_then(|i| self.objects.get(i)) else {
            return self.begin_what(t_us);
        };
        vec![Command::DecodeSkill {
            object_id: object.object_id.clone(),
            skills: self.skills.iter().map(|s| s.skill.clone()).collect(),
        }]
    }

    /// The next parameter to choose, or the skill's execution when all are chosen.
    fn begin_param(&mut self, t_us: i64) -> Vec<Command> {
        match self.current_param().cloned() {
            Some(param) => {
                self.enter(t_us, Stage::Where);
                match param.kind {
                    ParamKind::Position { start } => vec![Command::ChoosePosition {
                        param: param.name,
                        start,
                    }],
                    ParamKind::Choice { labels } => vec![Command::DecodeOption {
                        param: param.name,
                        labels,
                    }],
                }
            }
            None => {
                let (Some(object), Some(skill)) = (
                    self.object.and_then(|i| self.objects.get(i)),
                    self.skill.and_then(|i| self.skills.get(i)),
                ) else {
                    return self.begin_what(t_us);
                };
                let command = Command::RunSkill {
                    object_id: object.object_id.clone(),
                    skill: skill.skill.clone(),
                    params: self.param_values.clone(),
                };
                let name = skill.skill.clone();
                self.enter(t_us, Stage::Execute);
                self.record(t_us, RecordKind::SkillStarted { skill: name });
                vec![command]
            }
        }
    }

    fn current_param(&self) -> Option<&Param> {
        let skill = self.skills.get(self.skill?)?;
        skill.params.get(self.param_values.len())
    }

    fn current_skill_name(&self) -> String {
        self.skill
            .and_then(|i| self.skills.get(i))
            .map(|s| s.skill.clone())
            .unwrap_or_default()
    }

    /// A stage restarted after a pause: decode again from scratch (a suggestion that was
    /// waiting for its answer or its confirmation is asked for again).
    fn restart_stage(&mut self, t_us: i64) -> Vec<Command> {
        if self.awaiting_suggestion
            || matches!(self.decision, Some((Decision::Suggestion { .. }, _, _)))
        {
            self.may_suggest = true;
        }
        match self.stage {
            Stage::What | Stage::Confirm if self.object.is_none() => self.begin_what(t_us),
            Stage::How => self.begin_how(t_us),
            Stage::Where | Stage::Confirm => self.begin_param(t_us),
            _ => Vec::new(),
        }
    }

    fn enter(&mut self, t_us: i64, stage: Stage) {
        self.stage = stage;
        self.record(t_us, RecordKind::StageEntered);
    }

    fn record(&mut self, t_us: i64, what: RecordKind) {
        self.records.push(Record {
            t_us,
            stage: self.stage,
            what,
        });
    }

    fn ignored(&mut self, t_us: i64, event: &Event) {
        let name = format!("{event:?}");
        let event = name
            .split([' ', '{', '('])
            .next()
            .unwrap_or_default()
            .to_owned();
        self.record(t_us, RecordKind::Ignored { event });
    }
}

#[cfg(test)]
mod tests;
