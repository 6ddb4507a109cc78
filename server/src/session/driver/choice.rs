//! The decision being made as the dashboard lists it, so an override names one of its options.

use super::*;

pub(super) fn describe(proposal: &Proposal) -> String {
    match proposal {
        Proposal::Object { object_id } => format!("object {}", short(object_id)),
        Proposal::Skill { skill } => format!("skill {skill}"),
        Proposal::Suggestion { object_id, skill } => {
            format!("suggested: {} the {}", skill_label(skill), short(object_id))
        }
        Proposal::Param { name, value } => match value {
            ParamValue::Position(p) => {
                format!("{name} ({:.2}, {:.2}, {:.2}) m", p[0], p[1], p[2])
            }
            ParamValue::Choice(i) => format!("{name} option {}", i + 1),
        },
    }
}

/// The options of the decision being made, as the dashboard lists them.
#[derive(Debug, Default)]
pub(super) struct Choice {
    pub(super) shown: Option<PendingChoice>,
    /// What each option is (object id, skill name, option label), in `shown`'s order: a
    /// proposal is found among them by value.
    values: Vec<String>,
}

impl Choice {
    /// Follow the loop's next `command`; whether what is shown changed.
    pub(super) fn update(&mut self, command: &Command) -> bool {
        let (stage, labels, values): (&str, Vec<String>, Vec<String>) = match command {
            Command::DecodeObject { objects } => (
                "what",
                object_labels(objects),
                objects.iter().map(|o| o.object_id.clone()).collect(),
            ),
            Command::DecodeSkill { skills, .. } => (
                "how",
                skills.iter().map(|s| skill_label(s)).collect(),
                skills.clone(),
            ),
            Command::DecodeOption { labels, .. } => ("where", labels.clone(), labels.clone()),
            Command::Confirm { proposal } => {
                let proposed = match proposal {
                    Proposal::Object { object_id: v } | Proposal::Skill { skill: v } => {
                        self.values.iter().position(|x| x == v)
                    }
                    Proposal::Param {
                        value: ParamValue::Choice(i),
                        ..
                    } => Some(*i),
                    Proposal::Param { .. } | Proposal::Suggestion { .. } => None,
                };
                let before = self.shown.clone();
                match (&mut self.shown, proposed) {
                    (Some(shown), Some(i)) if i < shown.labels.len() => shown.proposed = Some(i),
                    // A cursor position: no discrete options to override with.
                    _ => self.shown = None,
                }
                return self.shown != before;
            }
            Command::InterruptRobot => return false,
            Command::ChoosePosition { .. }
            | Command::Suggest { .. }
            | Command::RunSkill { .. }
            | Command::CheckGoal
            | Command::Finished => {
                self.values.clear();
                return self.shown.take().is_some();
            }
        };
        self.values = values;
        self.shown = Some(PendingChoice {
            stage: stage.into(),
            labels,
            proposed: None,
        });
        true
    }
}

/// The objects' names for the experimenter: `sponge`, or the whole id where two share a name.
pub(super) fn object_labels(objects: &[ObjectChoice]) -> Vec<String> {
    objects
        .iter()
        .map(|o| {
            let name = short(&o.object_id);
            let shared = objects
                .iter()
                .filter(|p| short(&p.object_id) == name)
                .count()
                > 1;
            if shared {
                o.object_id.clone()
            } else {
                name.to_owned()
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn objects(ids: &[&str]) -> Vec<ObjectChoice> {
        ids.iter()
            .map(|id| ObjectChoice {
                object_id: (*id).into(),
                label: short(id).into(),
            })
            .collect()
    }

    #[test]
    fn the_status_lists_the_options_of_the_decision_and_the_proposed_one() {
        let mut choice = Choice::default();
        let decode = Command::DecodeObject {
            objects: objects(&[
                "sponge.n.01_1",
                "stain.n.01_1",
                "bowl.n.01_1",
                "bowl.n.01_2",
            ]),
        };
        assert!(choice.update(&decode));
        let shown = choice.shown.clone().unwrap();
        assert_eq!(shown.stage, "what");
        // In index order; two bowls keep their whole ids apart.
        assert_eq!(
            shown.labels,
            ["sponge", "stain", "bowl.n.01_1", "bowl.n.01_2"]
        );
        assert_eq!(shown.proposed, None);
        // The proposal is found by its object, whichever rank it came from.
        let confirm = |object_id: &str| Command::Confirm {
            proposal: Proposal::Object {
                object_id: object_id.into(),
            },
        };
        assert!(choice.update(&confirm("stain.n.01_1")));
        assert_eq!(choice.shown.as_ref().unwrap().proposed, Some(1));
        assert!(!choice.update(&Command::InterruptRobot));

        // Skills by their shown names; the proposal by its wire name.
        let skills = Command::DecodeSkill {
            object_id: "stain.n.01_1".into(),
            skills: vec!["pushing".into(), "wiping".into()],
        };
        assert!(choice.update(&skills));
        let shown = choice.shown.clone().unwrap();
        assert_eq!(
            (shown.stage.as_str(), shown.labels.len(), shown.proposed),
            ("how", 2, None)
        );
        assert_eq!(shown.labels[1], skill_label("wiping"));
        assert_ne!(shown.labels[1], "wiping", "not the wire name");
        choice.update(&Command::Confirm {
            proposal: Proposal::Skill {
                skill: "wiping".into(),
            },
        });
        assert_eq!(choice.shown.as_ref().unwrap().proposed, Some(1));

        // A discrete parameter's options, then a cursor position: nothing to pick from.
        choice.update(&Command::DecodeOption {
            param: "orientation".into(),
            labels: vec!["top".into(), "side".into(), "front".into()],
        });
        choice.update(&Command::Confirm {
            proposal: Proposal::Param {
                name: "orientation".into(),
                value: ParamValue::Choice(2),
            },
        });
        let shown = choice.shown.clone().unwrap();
        assert_eq!(
            (
                shown.stage.as_str(),
                shown.labels[2].as_str(),
                shown.proposed
            ),
            ("where", "front", Some(2))
        );
        assert!(choice.update(&Command::ChoosePosition {
            param: "target".into(),
            start: [0.5, 0.0, 0.1],
        }));
        assert_eq!(choice.shown, None);
        assert!(!choice.update(&Command::Confirm {
            proposal: Proposal::Param {
                name: "target".into(),
                value: ParamValue::Position([0.5, 0.0, 0.1]),
            },
        }));
        // A running skill has no options.
        choice.update(&decode);
        assert!(choice.update(&Command::RunSkill {
            object_id: "sponge.n.01_1".into(),
            skill: "picking".into(),
            params: Vec::new(),
        }));
        assert_eq!(choice.shown, None);
    }
}
