//! Greedy non-maximum suppression, per class: within one class, a box is dropped when it
//! overlaps a better-scoring kept box by more than `iou_max`; boxes of different classes never
//! suppress each other (a mug may also be a coffee cup).

use super::anchors::BoxNorm;

/// A scored box before suppression.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub class_id: usize,
    /// In [0, 1]; NaN candidates are dropped.
    pub score: f32,
    pub bbox: BoxNorm,
}

/// The kept candidates, best score first, at most `max_kept`. Ties keep their input order.
pub fn per_class(mut candidates: Vec<Candidate>, iou_max: f32, max_kept: usize) -> Vec<Candidate> {
    candidates.retain(|c| !c.score.is_nan());
    // Stable: equal scores stay in input order, so the result is deterministic.
    candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Candidate> = Vec::new();
    for c in candidates {
        if kept.len() >= max_kept {
            break;
        }
        let suppressed = kept
            .iter()
            .any(|k| k.class_id == c.class_id && k.bbox.iou(&c.bbox) > iou_max);
        if !suppressed {
            kept.push(c);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(class_id: usize, score: f32, x_min: f32) -> Candidate {
        Candidate {
            class_id,
            score,
            bbox: BoxNorm {
                y_min: 0.0,
                x_min,
                y_max: 1.0,
                x_max: x_min + 1.0,
            },
        }
    }

    #[test]
    fn overlapping_boxes_of_one_class_keep_the_best() {
        // x offsets 0, 0.1 (IoU 0.9/1.1 = 0.82 with the first), 0.6 (IoU 0.25), 3 (none).
        let input = vec![
            cand(1, 0.6, 0.1),
            cand(1, 0.9, 0.0),
            cand(1, 0.5, 0.6),
            cand(1, 0.4, 3.0),
        ];
        let kept = per_class(input, 0.5, 10);
        let scores: Vec<f32> = kept.iter().map(|c| c.score).collect();
        assert_eq!(scores, [0.9, 0.5, 0.4]);
    }

    #[test]
    fn threshold_is_strict_and_classes_are_independent() {
        // IoU of offset 0.5 is exactly 1/3.
        let input = vec![cand(1, 0.9, 0.0), cand(1, 0.8, 0.5), cand(2, 0.7, 0.0)];
        assert_eq!(per_class(input.clone(), 1.0 / 3.0, 10).len(), 3);
        let kept = per_class(input, 0.3, 10);
        let ids: Vec<(usize, f32)> = kept.iter().map(|c| (c.class_id, c.score)).collect();
        assert_eq!(ids, [(1, 0.9), (2, 0.7)]);
    }

    #[test]
    fn cap_nan_and_empty() {
        let input = vec![
            cand(1, f32::NAN, 0.0),
            cand(1, 0.2, 10.0),
            cand(1, 0.3, 20.0),
            cand(1, 0.1, 30.0),
        ];
        let kept = per_class(input, 0.5, 2);
        let scores: Vec<f32> = kept.iter().map(|c| c.score).collect();
        assert_eq!(scores, [0.3, 0.2]);
        assert!(per_class(Vec::new(), 0.5, 5).is_empty());
        assert!(per_class(vec![cand(1, 0.5, 0.0)], 0.5, 0).is_empty());
    }
}
