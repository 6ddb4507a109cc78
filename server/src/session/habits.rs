//! What the robot has learned of one participant's habits (the paper's Sec. 3.3, in the
//! session): every skill they ran, with the scene it was chosen in, the object, the skill and
//! the positions they steered the cursor to. A new round asks [`Habits::suggest`] whether the
//! scene now looks like one where they chose something (then the session proposes that object
//! and skill at once, for the participant only to confirm), and [`Habits::cursor_start`]
//! where the cursor should start for a skill they have run before.
//!
//! The memory is `models_dir/PARTICIPANT/habits/`: `habits.jsonl`, one JSON line per skill run
//! (appended as it completes, so a killed server loses none), and each line's scene as
//! `NNNN.png` (kept for retraining and for parameter prediction on image features).
//!
//! Similarity is the frozen encoder's ([`noir_learn::Encoder`], EfficientNet-Lite0 by default):
//! the cosine distance between L2-normalised feature vectors, nearest neighbour per label. With
//! one observation per label (a participant's first session) there is nothing to train a
//! metric on; the confidence is how much nearer the best label is than any other (or than
//! `max_distance`, the farthest a scene may be from what was seen), over `margin`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use noir_learn::{
    Encoder, Label, LearnError, OnnxFeatureMaps, PointPredictor, RetrievalConfig, RetrievalModel,
    RgbImage, Sample, TrainReport,
};
use noir_session::Suggested;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::LearningConfig;

/// The memory's file, in the participant's `habits/` folder.
pub const HABITS_FILE: &str = "habits.jsonl";

/// The retrieval model trained on the habits ([`Habits::train`]), in the `habits/` folder.
pub const RETRIEVAL_DIR: &str = "retrieval";

/// Why the habits could not be read, written or used.
#[derive(Debug, Error)]
pub enum HabitsError {
    #[error("{path}: {reason}")]
    File { path: PathBuf, reason: String },
    #[error("{path} line {line}: {reason}")]
    Line {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    /// The encoder, the feature maps or the trained retrieval model.
    #[error("learning: {0}")]
    Learn(#[from] LearnError),
}

/// A position the participant chose for a skill's parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChosenPosition {
    pub param: String,
    /// Robot frame, m.
    pub position_m: [f64; 3],
    /// Where the cursor pointed in the scene's image, as fractions of its width and height
    /// (`None`: out of view).
    #[serde(default)]
    pub image_frac: Option<[f64; 2]>,
}

/// Where a cursor starts, and how that was found.
#[derive(Debug, Clone, PartialEq)]
pub enum CursorStart {
    /// The remembered point found on this scene's feature map (the paper's one-shot parameter
    /// prediction): robot frame, m, with the match's score (mean cosine, in [-1, 1]).
    Predicted { position_m: [f64; 3], score: f32 },
    /// Where the participant put it (no feature maps, or the prediction could not be made).
    Remembered { position_m: [f64; 3] },
}

impl CursorStart {
    pub fn position_m(&self) -> [f64; 3] {
        match self {
            CursorStart::Predicted { position_m, .. } | CursorStart::Remembered { position_m } => {
                *position_m
            }
        }
    }
}

/// The one-shot point predictor's backbone and settings (`[learn.points]`).
#[derive(Debug)]
pub struct PointMaps {
    pub maps: OnnxFeatureMaps,
    pub window_cells: usize,
    pub refine: bool,
}

/// One skill the participant ran: what they chose, in which scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Habit {
    pub t_server_us: i64,
    pub task: String,
    pub object_id: String,
    pub skill: String,
    pub positions: Vec<ChosenPosition>,
    /// The scene's image, beside the memory file.
    pub image: String,
    /// The encoder the features are from (a memory of another encoder is not compared).
    pub encoder: String,
    /// The scene's features, L2-normalised.
    pub features: Vec<f32>,
}

/// A scene's features, as [`Habits::encode`] makes them.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneFeatures(Vec<f32>);

/// A participant's habits and the encoder that compares scenes.
#[derive(Debug)]
pub struct Habits {
    dir: PathBuf,
    /// Behind a mutex so the session (shared across its awaits) stays `Sync`.
    encoder: Mutex<Box<dyn Encoder>>,
    encoder_name: String,
    encoder_dim: usize,
    config: LearningConfig,
    memory: Vec<Habit>,
    /// The feature maps the cursor's start is predicted on (`None`: the remembered point).
    points: Option<Mutex<PointMaps>>,
    /// Why there are none.
    points_note: Option<String>,
    /// The triplet-trained retrieval model, once [`Habits::train`] made one: it then ranks the
    /// scenes instead of the frozen features' cosine distance.
    trained: Option<RetrievalModel>,
}

fn normalised(mut v: Vec<f32>) -> Vec<f32> {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm > 0.0 {
        v.iter_mut().for_each(|x| *x /= norm);
    }
    v
}

/// Cosine distance of two L2-normalised vectors, in [0, 2].
fn distance(a: &[f32], b: &[f32]) -> f64 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    f64::from(1.0 - dot).max(0.0)
}

impl Habits {
    /// The habits stored in `models_dir/participant/habits/` (none yet is an empty memory),
    /// compared by `encoder`.
    pub fn open(
        models_dir: &Path,
        participant: &str,
        encoder: Box<dyn Encoder>,
        config: LearningConfig,
    ) -> Result<Self, HabitsError> {
        let dir = models_dir.join(participant).join("habits");
        let path = dir.join(HABITS_FILE);
        let memory = match std::fs::read_to_string(&path) {
            Ok(text) => parse(&path, &text)?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => {
                return Err(HabitsError::File {
                    path,
                    reason: e.to_string(),
                });
            }
        };
        let mut habits = Self {
            dir,
            encoder_name: encoder.name().to_owned(),
            encoder_dim: encoder.dim(),
            encoder: Mutex::new(encoder),
            config,
            memory,
            points: None,
            points_note: None,
            trained: None,
        };
        let trained_dir = habits.dir.join(RETRIEVAL_DIR);
        if RetrievalModel::header_path(&trained_dir).is_file() {
            let mut model = RetrievalModel::load(&trained_dir)?;
            if model.feature_dim() == habits.encoder_dim {
                // Trained on the comparable habits of its time, in order: what came after is
                // added to its memory (as `remember` does during a session).
                let later: Vec<(Vec<f32>, Label)> = habits
                    .comparable()
                    .skip(model.memory_len())
                    .map(|h| (h.features.clone(), Label::new(&h.object_id, &h.skill)))
                    .collect();
                for (features, label) in later {
                    model.remember(&features, label)?;
                }
                habits.trained = Some(model);
            }
        }
        Ok(habits)
    }

    /// Train the retrieval model (the paper's triplet MLP, `[learn.retrieval]`) on every
    /// remembered choice this encoder can compare, and keep it in `habits/retrieval/`; later
    /// sessions rank scenes with it. Needs two (object, skill) labels with two scenes each.
    pub fn train(&mut self, config: &RetrievalConfig) -> Result<TrainReport, HabitsError> {
        let samples: Vec<Sample> = self
            .comparable()
            .map(|h| Sample {
                features: h.features.clone(),
                label: Label::new(&h.object_id, &h.skill),
            })
            .collect();
        let (model, report) = RetrievalModel::train(config, &samples)?;
        model.save(&self.dir.join(RETRIEVAL_DIR))?;
        self.trained = Some(model);
        Ok(report)
    }

    /// Whether a trained retrieval model ranks the scenes.
    pub fn is_trained(&self) -> bool {
        self.trained.is_some()
    }

    /// Predict cursor starts on `maps` (`[learn.points]`) instead of reusing the remembered
    /// point as it was.
    pub fn with_points(mut self, maps: PointMaps) -> Self {
        self.points = Some(Mutex::new(maps));
        self
    }

    /// Say why there are no feature maps (the cursor then starts at the remembered point).
    pub fn without_points(mut self, why: String) -> Self {
        self.points = None;
        self.points_note = Some(why);
        self
    }

    /// How cursor starts are found, for logs and the report.
    pub fn points_status(&self) -> String {
        match (self.points_name(), &self.points_note) {
            (Some(name), _) => format!("cursor starts found on {name}"),
            (None, Some(why)) => format!("cursor starts at the remembered points ({why})"),
            (None, None) => "cursor starts at the remembered points".into(),
        }
    }

    /// What predicts cursor starts, for logs.
    pub fn points_name(&self) -> Option<String> {
        let points = self.points.as_ref()?;
        let guard = points
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Some(guard.maps.name().to_owned())
    }

    /// Everything remembered, oldest first.
    pub fn memory(&self) -> &[Habit] {
        &self.memory
    }

    /// What compares the scenes, for logs and the report.
    pub fn encoder_name(&self) -> &str {
        &self.encoder_name
    }

    /// The features of a scene image.
    pub fn encode(&mut self, image: &RgbImage) -> Result<SceneFeatures, HabitsError> {
        let encoder = self
            .encoder
            .get_mut()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Ok(SceneFeatures(normalised(encoder.encode(image)?)))
    }

    /// The memory this encoder can compare with.
    fn comparable(&self) -> impl Iterator<Item = &Habit> {
        self.memory
            .iter()
            .filter(|h| h.encoder == self.encoder_name && h.features.len() == self.encoder_dim)
    }

    /// The (object, skill) this participant chose in the most similar scene, among the
    /// `offered` objects, when it is confident enough (`min_confidence`); with its distance.
    pub fn suggest(&self, scene: &SceneFeatures, offered: &[String]) -> Option<(Suggested, f64)> {
        if let Some(model) = &self.trained {
            // The trained embedding's nearest neighbour, its confidence in triplet margins.
            let s = model.suggest(&scene.0).ok()?;
            let confidence = f64::from(s.confidence);
            return (offered.contains(&s.label.object) && confidence >= self.config.min_confidence)
                .then(|| {
                    (
                        Suggested {
                            object_id: s.label.object,
                            skill: s.label.skill,
                            confidence,
                        },
                        f64::from(s.distance),
                    )
                });
        }
        // The nearest observation of each (object, skill).
        let mut nearest: Vec<((&str, &str), f64)> = Vec::new();
        for h in self.comparable() {
            if !offered.contains(&h.object_id) {
                continue;
            }
            let d = distance(&scene.0, &h.features);
            let key = (h.object_id.as_str(), h.skill.as_str());
            match nearest.iter_mut().find(|(k, _)| *k == key) {
                Some((_, best)) => *best = best.min(d),
                None => nearest.push((key, d)),
            }
        }
        nearest.sort_by(|a, b| a.1.total_cmp(&b.1));
        let ((object_id, skill), d_best) = *nearest.first()?;
        let d_other = nearest
            .get(1)
            .map_or(self.config.max_distance, |n| n.1)
            .min(self.config.max_distance);
        let confidence = ((d_other - d_best) / self.config.margin).clamp(0.0, 1.0);
        (confidence >= self.config.min_confidence).then(|| {
            (
                Suggested {
                    object_id: object_id.to_owned(),
                    skill: skill.to_owned(),
                    confidence,
                },
                d_best,
            )
        })
    }

    /// Where the cursor should start for `param` of `skill` on `object_id`, from the most
    /// similar scene in which the participant ran that skill on that object (`None`: never):
    /// with feature maps, their point found on `image` (the scene now) and taken back to the
    /// robot frame by `unproject` (image fractions and a height, m, to a point, m) at the
    /// remembered point's height; else the remembered point as it was.
    pub fn cursor_start(
        &self,
        scene: &SceneFeatures,
        image: Option<&RgbImage>,
        (object_id, skill, param): (&str, &str, &str),
        unproject: impl Fn([f64; 2], f64) -> Option<[f64; 3]>,
    ) -> Option<CursorStart> {
        let (habit, chosen) = self
            .comparable()
            .filter(|h| h.object_id == object_id && h.skill == skill)
            .filter_map(|h| {
                let p = h.positions.iter().find(|p| p.param == param)?;
                Some((distance(&scene.0, &h.features), h, p))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, h, p)| (h, p))?;
        let remembered = CursorStart::Remembered {
            position_m: chosen.position_m,
        };
        let (Some(points), Some(image), Some(frac)) = (&self.points, image, chosen.image_frac)
        else {
            return Some(remembered);
        };
        let predicted =
            (|| -> Result<Option<CursorStart>, HabitsError> {
                let path = self.dir.join(&habit.image);
                let before = RgbImage::read_png(&path).map_err(LearnError::from)?;
                let mut points = points
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                let map_before = points.maps.map(&before)?;
                let point_px = [
                    frac[0] * f64::from(before.width_px()),
                    frac[1] * f64::from(before.height_px()),
                ];
                let predictor = PointPredictor::remember(
                    &map_before,
                    point_px,
                    points.window_cells,
                    points.refine,
                )?;
                let map_now = points.maps.map(image)?;
                let found = predictor.predict(&map_now)?;
                let frac_now = [
                    found.point_px[0] / f64::from(image.width_px()),
                    found.point_px[1] / f64::from(image.height_px()),
                ];
                Ok(unproject(frac_now, chosen.position_m[2]).map(|position_m| {
                    CursorStart::Predicted {
                        position_m,
                        score: found.score,
                    }
                }))
            })();
        match predicted {
            Ok(Some(start @ CursorStart::Predicted { score, .. }))
                if f64::from(score) >= self.config.min_point_match =>
            {
                Some(start)
            }
            // A weak match, off the table (above the horizon), or the maps failed: the point
            // as it was.
            Ok(_) | Err(_) => Some(remembered),
        }
    }

    /// Remember a skill the participant ran, in the scene `scene_png` / `scene` (written at
    /// once: the image first, then its line).
    #[allow(clippy::too_many_arguments)]
    pub fn remember(
        &mut self,
        t_server_us: i64,
        task: &str,
        object_id: &str,
        skill: &str,
        positions: Vec<ChosenPosition>,
        scene: &SceneFeatures,
        scene_png: &[u8],
    ) -> Result<(), HabitsError> {
        let fail = |path: &Path, e: std::io::Error| HabitsError::File {
            path: path.to_owned(),
            reason: e.to_string(),
        };
        std::fs::create_dir_all(&self.dir).map_err(|e| fail(&self.dir, e))?;
        let image = format!("{:04}.png", self.memory.len() + 1);
        let image_path = self.dir.join(&image);
        std::fs::write(&image_path, scene_png).map_err(|e| fail(&image_path, e))?;
        let habit = Habit {
            t_server_us,
            task: task.to_owned(),
            object_id: object_id.to_owned(),
            skill: skill.to_owned(),
            positions,
            image,
            encoder: self.encoder_name.clone(),
            features: scene.0.clone(),
        };
        let path = self.dir.join(HABITS_FILE);
        let line = serde_json::to_string(&habit).map_err(|e| HabitsError::File {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| fail(&path, e))?;
        writeln!(file, "{line}").map_err(|e| fail(&path, e))?;
        if let Some(model) = self.trained.as_mut() {
            model.remember(&habit.features, Label::new(&habit.object_id, &habit.skill))?;
        }
        self.memory.push(habit);
        Ok(())
    }
}

fn parse(path: &Path, text: &str) -> Result<Vec<Habit>, HabitsError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| HabitsError::Line {
                path: path.to_owned(),
                line: i + 1,
                reason: format!("column {}: {e}", e.column()),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    /// An encoder whose features are the image's mean colour (enough to tell scenes apart).
    #[derive(Debug)]
    struct MeanColour;

    impl Encoder for MeanColour {
        fn name(&self) -> &str {
            "mean-colour"
        }
        fn dim(&self) -> usize {
            3
        }
        fn encode(&mut self, image: &RgbImage) -> Result<Vec<f32>, LearnError> {
            let mut sum = [0f32; 3];
            for px in image.rgb().chunks_exact(3) {
                for c in 0..3 {
                    sum[c] += f32::from(px[c]);
                }
            }
            Ok(sum.to_vec())
        }
    }

    fn image(rgb: [u8; 3]) -> RgbImage {
        RgbImage::new(2, 2, rgb.repeat(4)).unwrap()
    }

    fn config() -> LearningConfig {
        LearningConfig {
            enabled: true,
            min_confidence: 0.5,
            margin: 0.01,
            max_distance: 0.05,
            min_point_match: 0.8,
        }
    }

    fn offered() -> Vec<String> {
        vec!["mug".into(), "sponge".into()]
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("noir-habits-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn the_nearest_scenes_choice_is_suggested_when_clearly_nearest_and_kept_on_disk() {
        let dir = temp("suggest");
        let mut h = Habits::open(&dir, "P", Box::new(MeanColour), config()).unwrap();
        let red = h.encode(&image([200, 20, 20])).unwrap();
        let blue = h.encode(&image([20, 20, 200])).unwrap();
        assert!(h.suggest(&red, &offered()).is_none(), "nothing remembered");
        let at = |p: [f64; 3]| {
            vec![ChosenPosition {
                param: "position".into(),
                position_m: p,
                image_frac: None,
            }]
        };
        h.remember(1, "T", "mug", "pick", at([0.5, 0.1, 0.2]), &red, b"png")
            .unwrap();
        h.remember(2, "T", "sponge", "wipe", at([0.4, 0.0, 0.1]), &blue, b"png")
            .unwrap();
        let reddish = h.encode(&image([190, 25, 20])).unwrap();
        let (s, d) = h.suggest(&reddish, &offered()).unwrap();
        assert_eq!((s.object_id.as_str(), s.skill.as_str()), ("mug", "pick"));
        assert!(s.confidence >= 0.5 && d < 0.01, "{s:?} {d}");
        // Only what is on offer (the sponge's scene is not like this one), and nothing for a
        // scene unlike any seen.
        assert!(h.suggest(&reddish, &["sponge".into()]).is_none());
        let bluish = h.encode(&image([20, 25, 190])).unwrap();
        assert_eq!(
            h.suggest(&bluish, &["sponge".into()]).unwrap().0.object_id,
            "sponge".to_owned()
        );
        let green = h.encode(&image([20, 200, 20])).unwrap();
        assert!(h.suggest(&green, &offered()).is_none());
        // Halfway between two choices: not confident.
        let purple = h.encode(&image([110, 20, 110])).unwrap();
        assert!(h.suggest(&purple, &offered()).is_none());
        let start =
            |skill: &str| h.cursor_start(&reddish, None, ("mug", skill, "position"), |_, _| None);
        assert_eq!(
            start("pick"),
            Some(CursorStart::Remembered {
                position_m: [0.5, 0.1, 0.2]
            })
        );
        assert_eq!(start("push"), None);
        // Reopened: the same memory, its images beside it.
        let again = Habits::open(&dir, "P", Box::new(MeanColour), config()).unwrap();
        assert_eq!(again.memory(), h.memory());
        assert!(dir.join("P/habits/0002.png").is_file());
    }

    #[test]
    fn a_model_trained_on_the_habits_ranks_later_scenes_and_is_reloaded() {
        let dir = temp("train");
        let mut h = Habits::open(&dir, "P", Box::new(MeanColour), config()).unwrap();
        for (i, rgb) in [[200, 20, 20], [190, 30, 20], [20, 20, 200], [25, 20, 190]]
            .into_iter()
            .enumerate()
        {
            let (object, skill) = if i < 2 {
                ("mug", "pick")
            } else {
                ("sponge", "wipe")
            };
            let f = h.encode(&image(rgb)).unwrap();
            h.remember(i as i64, "T", object, skill, Vec::new(), &f, b"png")
                .unwrap();
        }
        let small = RetrievalConfig {
            hidden: vec![16],
            output: 8,
            batch_size: 4,
            epochs: 30,
            ..RetrievalConfig::default()
        };
        h.train(&small).unwrap();
        assert!(h.is_trained());
        let reddish = h.encode(&image([195, 25, 22])).unwrap();
        let (s, _) = h.suggest(&reddish, &offered()).unwrap();
        assert_eq!((s.object_id.as_str(), s.skill.as_str()), ("mug", "pick"));
        // Reopened: the trained model again, with a choice remembered after it.
        let f = h.encode(&image([20, 200, 20])).unwrap();
        h.remember(9, "T", "sponge", "wipe", Vec::new(), &f, b"png")
            .unwrap();
        let again = Habits::open(&dir, "P", Box::new(MeanColour), config()).unwrap();
        assert!(again.is_trained());
        assert_eq!(again.trained.as_ref().unwrap().memory_len(), 5);
        // Too little to train on: named.
        let mut one = Habits::open(&temp("one"), "P", Box::new(MeanColour), config()).unwrap();
        one.remember(0, "T", "mug", "pick", Vec::new(), &reddish, b"png")
            .unwrap();
        assert!(one.train(&small).is_err());
    }

    #[test]
    fn a_broken_line_is_named_by_file_and_line() {
        let dir = temp("broken");
        let habits = dir.join("P/habits");
        std::fs::create_dir_all(&habits).unwrap();
        std::fs::write(habits.join(HABITS_FILE), "\n{\"task\": 3}\n").unwrap();
        let e = Habits::open(&dir, "P", Box::new(MeanColour), config())
            .unwrap_err()
            .to_string();
        assert!(e.contains("habits.jsonl line 2"), "{e}");
    }
}
