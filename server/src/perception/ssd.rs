//! SSD-MobileNetV2 through ONNX Runtime: the real Open Images V4 detector in
//! `../shared/models/ssd_oidv4.onnx` (from MediaPipe Objectron; see PROVENANCE.md there).
//!
//! The model is only SSD's head: input `(1, 3, 300, 300)` RGB scaled to [-1, 1], outputs raw box
//! encodings `(1, 1917, 4)` and class logits `(1, 1917, n_classes)`. There is no post-processed
//! output, so this module does what TensorFlow's post-processing would: generate the 1917
//! anchors ([`AnchorSpec::ssd_mobilenet_v2_300`]), decode each encoding against its anchor
//! (scales 10, 10, 5, 5), take the sigmoid of the logits, drop scores below `score_min` and the
//! background class 0, and run per-class non-maximum suppression.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{Tensor, ValueType};

use super::anchors::{Anchor, AnchorSpec, BoxNorm, BoxScales, decode_box};
use super::config::{PerceptionConfig, model_hint};
use super::image::{RgbImage, resize_to_planar};
use super::nms::{self, Candidate};
use super::{BoxPx, Detection, Detector, MaskKind, PerceptionError, labels, runtime};

/// The model's side, pixels (square input).
pub const INPUT_SIDE_PX: usize = 300;
/// Output names of the converted model; when absent the outputs are told apart by shape.
pub const BOX_OUTPUT: &str = "raw_outputs/box_encodings";
pub const CLASS_OUTPUT: &str = "raw_outputs/class_predictions";
const DETECTOR: &str = "ssd_mobilenet_v2";

/// What decoding keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecodeParams {
    /// Scores below this are dropped, in [0, 1].
    pub score_min: f32,
    /// Per-class NMS overlap limit.
    pub iou_max: f32,
    pub max_detections: usize,
}

/// The SSD-MobileNetV2 detector; masks are boxes.
#[derive(Debug)]
pub struct SsdDetector {
    session: Session,
    name: String,
    model_path: PathBuf,
    input_name: String,
    box_output: String,
    class_output: String,
    labels: Vec<String>,
    anchors: Vec<Anchor>,
    params: DecodeParams,
}

impl SsdDetector {
    /// Find ONNX Runtime, load the model and its label map, and check the model's input and
    /// outputs have the shapes this decoder needs.
    pub fn open(config: &PerceptionConfig) -> Result<Self, PerceptionError> {
        config.validate()?;
        let model_path = config.model_path();
        let labels_path = config.labels_path();
        // Cheap checks first: a missing model is reported as such even without the runtime.
        if !model_path.is_file() {
            return Err(PerceptionError::ModelNotFound {
                hint: model_hint(&model_path),
                path: model_path,
            });
        }
        let labels = labels::read(&labels_path)?;
        runtime::init(&runtime::locate(config.onnxruntime.as_deref())?)?;
        let load_error = |source| PerceptionError::ModelLoad {
            path: model_path.clone(),
            source,
        };
        let session = Session::builder()
            .and_then(|b| b.with_optimization_level(GraphOptimizationLevel::Level3))
            .and_then(|b| b.with_intra_threads(config.intra_threads))
            .and_then(|b| b.commit_from_file(&model_path))
            .map_err(load_error)?;
        let anchors = AnchorSpec::ssd_mobilenet_v2_300().generate();
        let (input_name, box_output, class_output) = check_model(
            &session,
            &model_path,
            anchors.len(),
            (&labels_path, labels.len()),
        )?;
        let file = model_path.file_name().map_or_else(
            || model_path.display().to_string(),
            |f| f.to_string_lossy().into_owned(),
        );
        Ok(Self {
            session,
            name: format!("{DETECTOR} ({file})"),
            model_path,
            input_name,
            box_output,
            class_output,
            labels,
            anchors,
            params: DecodeParams {
                score_min: config.score_min,
                iou_max: config.iou_max,
                max_detections: config.max_detections,
            },
        })
    }

    /// The label map, index 0 the background class.
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// Change the score threshold (e.g. per request); `score_min` in [0, 1].
    pub fn set_score_min(&mut self, score_min: f32) -> Result<(), PerceptionError> {
        if !(0.0..=1.0).contains(&score_min) {
            return Err(PerceptionError::Config {
                key: "perception.score_min".into(),
                problem: format!("{score_min} is not in [0, 1]"),
            });
        }
        self.params.score_min = score_min;
        Ok(())
    }

    /// The model's input for `image`: `(1, 3, 300, 300)`, RGB, `v / 127.5 - 1`.
    pub fn preprocess(image: &RgbImage) -> Vec<f32> {
        resize_to_planar(image, INPUT_SIDE_PX, INPUT_SIDE_PX, 2.0 / 255.0, -1.0)
    }

    fn run(&mut self, input: Vec<f32>) -> Result<Vec<Candidate>, PerceptionError> {
        let path = self.model_path.clone();
        let inference = |source| PerceptionError::Inference {
            path: path.clone(),
            source,
        };
        let tensor = Tensor::from_array(([1usize, 3, INPUT_SIDE_PX, INPUT_SIDE_PX], input))
            .map_err(inference)?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(inference)?;
        let n_anchors = self.anchors.len();
        let n_classes = self.labels.len();
        let extract = |name: &str, per_anchor: usize| -> Result<&[f32], PerceptionError> {
            let value = outputs
                .get(name)
                .ok_or_else(|| shape_error(&path, name, "missing", "present"))?;
            let (_, data) = value.try_extract_tensor::<f32>().map_err(inference)?;
            if data.len() != n_anchors * per_anchor {
                return Err(shape_error(
                    &path,
                    name,
                    &format!("{} values", data.len()),
                    &format!("{n_anchors} × {per_anchor}"),
                ));
            }
            Ok(data)
        };
        let boxes = extract(&self.box_output, 4)?;
        let logits = extract(&self.class_output, n_classes)?;
        Ok(decode(
            boxes,
            logits,
            &self.anchors,
            n_classes,
            &self.params,
        ))
    }
}

impl Detector for SsdDetector {
    fn name(&self) -> &str {
        &self.name
    }

    fn mask_kind(&self) -> MaskKind {
        MaskKind::Box
    }

    fn detect(&mut self, image: &RgbImage) -> Result<Vec<Detection>, PerceptionError> {
        let kept = self.run(Self::preprocess(image))?;
        let (w, h) = (image.width_px(), image.height_px());
        Ok(kept
            .into_iter()
            .map(|c| {
                let bbox_px = to_pixels(&c.bbox, w, h);
                Detection {
                    label: self.labels.get(c.class_id).cloned().unwrap_or_default(),
                    class_id: c.class_id,
                    score: c.score,
                    mask: super::Mask::from_box(w, h, &bbox_px),
                    bbox_px,
                }
            })
            .collect())
    }
}

/// Scores, thresholds and suppresses the raw head outputs: `boxes` is `(n_anchors, 4)` encodings
/// `[ty, tx, th, tw]`, `logits` is `(n_anchors, n_classes)` with class 0 the background (never
/// reported). Boxes are clipped to the input. Best first, at most `params.max_detections`.
pub fn decode(
    boxes: &[f32],
    logits: &[f32],
    anchors: &[Anchor],
    n_classes: usize,
    params: &DecodeParams,
) -> Vec<Candidate> {
    let mut candidates = Vec::new();
    if n_classes == 0 {
        return candidates;
    }
    for ((encoding, row), anchor) in boxes
        .chunks_exact(4)
        .zip(logits.chunks_exact(n_classes))
        .zip(anchors)
    {
        // Decode lazily: most anchors have no class above the threshold.
        let mut bbox: Option<BoxNorm> = None;
        for (class_id, &logit) in row.iter().enumerate().skip(1) {
            let score = sigmoid(logit);
            if score.is_nan() || score < params.score_min {
                continue;
            }
            let b = *bbox.get_or_insert_with(|| {
                clip(decode_box(
                    [encoding[0], encoding[1], encoding[2], encoding[3]],
                    anchor,
                    &BoxScales::SSD,
                ))
            });
            candidates.push(Candidate {
                class_id,
                score,
                bbox: b,
            });
        }
    }
    nms::per_class(candidates, params.iou_max, params.max_detections)
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn clip(b: BoxNorm) -> BoxNorm {
    let c = |v: f32| v.clamp(0.0, 1.0);
    BoxNorm {
        y_min: c(b.y_min),
        x_min: c(b.x_min),
        y_max: c(b.y_max),
        x_max: c(b.x_max),
    }
}

/// A normalised box in the pixel coordinates of a `width_px` × `height_px` image (the model saw
/// it stretched to a square, so each axis scales on its own).
pub fn to_pixels(b: &BoxNorm, width_px: u32, height_px: u32) -> BoxPx {
    let (w, h) = (width_px as f32, height_px as f32);
    BoxPx {
        x_min_px: b.x_min * w,
        y_min_px: b.y_min * h,
        x_max_px: b.x_max * w,
        y_max_px: b.y_max * h,
    }
}

fn shape_error(path: &Path, what: &str, got: &str, expected: &str) -> PerceptionError {
    PerceptionError::ModelShape {
        path: path.to_path_buf(),
        detector: DETECTOR,
        what: what.to_owned(),
        got: got.to_owned(),
        expected: expected.to_owned(),
    }
}

/// The input's name and the two outputs' names, once they are shaped as SSD's head is:
/// one float input `(1|-1, 3, 300, 300)`, outputs `(1, n_anchors, 4)` and
/// `(1, n_anchors, n_labels)`.
fn check_model(
    session: &Session,
    path: &Path,
    n_anchors: usize,
    (labels_path, n_labels): (&Path, usize),
) -> Result<(String, String, String), PerceptionError> {
    let dims = |t: &ValueType| -> Option<Vec<i64>> { t.tensor_shape().map(|s| s.to_vec()) };
    let show = |d: &Option<Vec<i64>>| match d {
        Some(d) => format!("{d:?}"),
        None => "not a tensor".to_owned(),
    };
    let [input] = session.inputs.as_slice() else {
        return Err(shape_error(
            path,
            "the number of inputs",
            &session.inputs.len().to_string(),
            "1",
        ));
    };
    let side = INPUT_SIDE_PX as i64;
    let input_dims = dims(&input.input_type);
    let fits = |want: i64, got: i64| got == want || got < 0;
    let input_ok = input.input_type.tensor_type() == Some(ort::tensor::TensorElementType::Float32)
        && input_dims.as_ref().is_some_and(|d| {
            d.len() == 4 && fits(1, d[0]) && fits(3, d[1]) && fits(side, d[2]) && fits(side, d[3])
        });
    if !input_ok {
        return Err(shape_error(
            path,
            &format!("input `{}`", input.name),
            &input.input_type.to_string(),
            &format!("float32 [1, 3, {side}, {side}] (NCHW RGB)"),
        ));
    }
    let output = |name: &str| session.outputs.iter().find(|o| o.name == name);
    let rank3 = |o: &ort::session::Output| {
        dims(&o.output_type)
            .filter(|d| d.len() == 3 && fits(1, d[0]) && fits(n_anchors as i64, d[1]))
    };
    // By name first; a re-export under other names is recognised by shape.
    let boxes = output(BOX_OUTPUT).or_else(|| {
        session
            .outputs
            .iter()
            .find(|o| rank3(o).is_some_and(|d| d[2] == 4))
    });
    let classes = output(CLASS_OUTPUT).or_else(|| {
        session
            .outputs
            .iter()
            .find(|o| boxes.is_none_or(|b| b.name != o.name))
    });
    let outputs_text = || {
        session
            .outputs
            .iter()
            .map(|o| format!("`{}` {}", o.name, show(&dims(&o.output_type))))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let Some(boxes) = boxes.filter(|o| rank3(o).is_some_and(|d| fits(4, d[2]))) else {
        return Err(shape_error(
            path,
            "the box output",
            &outputs_text(),
            &format!("`{BOX_OUTPUT}` [1, {n_anchors}, 4]"),
        ));
    };
    let Some((classes, n_classes)) = classes.and_then(|o| rank3(o).map(|d| (o, d[2]))) else {
        return Err(shape_error(
            path,
            "the class output",
            &outputs_text(),
            &format!("`{CLASS_OUTPUT}` [1, {n_anchors}, n_classes]"),
        ));
    };
    // The class output's width is the model's class count; it must match the label map (a
    // dynamic width is checked on the first run instead).
    if n_classes >= 0 && n_classes != n_labels as i64 {
        return Err(PerceptionError::LabelsCount {
            path: labels_path.to_path_buf(),
            model: path.to_path_buf(),
            got: n_labels,
            expected: usize::try_from(n_classes).unwrap_or(0),
        });
    }
    Ok((input.name.clone(), boxes.name.clone(), classes.name.clone()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(score_min: f32) -> DecodeParams {
        DecodeParams {
            score_min,
            iou_max: 0.5,
            max_detections: 10,
        }
    }

    fn logit(p: f32) -> f32 {
        (p / (1.0 - p)).ln()
    }

    #[test]
    fn decode_thresholds_skips_background_and_suppresses() {
        let anchors = [
            Anchor {
                y_center: 0.5,
                x_center: 0.5,
                height: 0.4,
                width: 0.4,
            },
            Anchor {
                y_center: 0.52,
                x_center: 0.5,
                height: 0.4,
                width: 0.4,
            },
            Anchor {
                y_center: 0.2,
                x_center: 0.8,
                height: 0.2,
                width: 0.2,
            },
        ];
        let boxes = [0.0f32; 12];
        // 3 classes: background, cup, cat.
        #[rustfmt::skip]
        let logits = [
            logit(0.99), logit(0.9), logit(0.1),  // anchor 0: cup 0.9
            logit(0.99), logit(0.8), logit(0.6),  // anchor 1: cup 0.8 (suppressed), cat 0.6
            logit(0.99), logit(0.05), logit(0.7), // anchor 2: cat 0.7, elsewhere
        ];
        let kept = decode(&boxes, &logits, &anchors, 3, &params(0.5));
        let got: Vec<(usize, f32)> = kept
            .iter()
            .map(|c| (c.class_id, (c.score * 100.0).round() / 100.0))
            .collect();
        assert_eq!(got, [(1, 0.9), (2, 0.7), (2, 0.6)]);
        // The first box is anchor 0 itself.
        let b = kept[0].bbox;
        assert!(
            (b.y_min - 0.3).abs() < 1e-6 && (b.x_max - 0.7).abs() < 1e-6,
            "{b:?}"
        );
        // A higher threshold keeps only the cup.
        assert_eq!(decode(&boxes, &logits, &anchors, 3, &params(0.85)).len(), 1);
    }

    #[test]
    fn decode_clips_and_tolerates_short_or_nan_input() {
        let anchors = [Anchor {
            y_center: 0.05,
            x_center: 0.95,
            height: 0.5,
            width: 0.5,
        }];
        let kept = decode(&[0.0; 4], &[0.0, 5.0], &anchors, 2, &params(0.5));
        let b = kept[0].bbox;
        assert_eq!((b.y_min, b.x_max), (0.0, 1.0));
        let px = to_pixels(&b, 200, 100);
        assert_eq!((px.x_max_px, px.y_min_px), (200.0, 0.0));
        // Fewer values than anchors: nothing out of bounds, just fewer candidates.
        assert!(decode(&[], &[], &anchors, 2, &params(0.1)).is_empty());
        assert!(decode(&[0.0; 4], &[0.0, f32::NAN], &anchors, 2, &params(0.0)).is_empty());
        assert!(decode(&[0.0; 4], &[0.0, 1.0], &anchors, 0, &params(0.0)).is_empty());
    }
}
