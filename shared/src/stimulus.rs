//! What the participant page shows, on the wire: scenes with object masks, screens (cues, text,
//! flicker, cursor), and what the page reports back about each presented frame.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How a flickering target's luminance follows time.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[serde(rename_all = "snake_case")]
pub enum FlickerMode {
    /// Frame-locked square wave: on for the first half of each cycle's frames. Exact only when
    /// the refresh rate is a whole multiple of the frequency.
    Square,
    /// L = 0.5 (1 + sin(2π f (t − t0) + φ)) sampled at each frame's presentation time.
    Sine,
}

/// One flickering object: which mask, at what frequency and phase.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct FlickerTarget {
    /// Index into the scene's `objects` (for a test pattern: the quadrant, 0..4 row-major).
    pub object_index: u32,
    pub freq_hz: f64,
    /// Phase at the selection onset t0, radians.
    pub phase_rad: f64,
}

/// Motor-imagery cue classes (the paper's Appendix 5 symbols).
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum MiCue {
    Left,
    Right,
    Legs,
    Rest,
}

impl MiCue {
    pub const ALL: [MiCue; 4] = [MiCue::Left, MiCue::Right, MiCue::Legs, MiCue::Rest];

    /// What the page shows for this cue.
    pub fn symbol(self) -> &'static str {
        match self {
            MiCue::Left => "<-",
            MiCue::Right => "->",
            MiCue::Legs => "v",
            MiCue::Rest => "+",
        }
    }

    /// The class label used by the decoders and recordings.
    pub fn label(self) -> &'static str {
        match self {
            MiCue::Left => "left_hand",
            MiCue::Right => "right_hand",
            MiCue::Legs => "feet",
            MiCue::Rest => "rest",
        }
    }
}

/// One skill option on the task-time MI screen: the symbol to imagine and what it selects.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct CueOption {
    pub cue: MiCue,
    pub label: String,
}

/// Which axis the cursor moves along now.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum CursorAxis {
    X,
    Y,
    Z,
    /// Continuous 2-D movement in the image plane (NOIR 2.0).
    Xy,
}

/// A cursor position: x, y as fractions of the scene image's width and height from its top-left
/// corner, z as a fraction of the workspace height (shown as a gauge beside the image).
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq)]
pub struct CursorPosition {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// Everything the participant page can show. Text screens are large and high-contrast; only a
/// flicker or a cursor moves.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
#[serde(tag = "screen", rename_all = "snake_case")]
pub enum Screen {
    /// Uniform background.
    Blank,
    /// The central fixation cross.
    Fixation,
    /// The MI trial warning '.'.
    Ready,
    /// An MI cue symbol.
    Cue { cue: MiCue },
    /// Written words (an instruction, an EMG cue such as "Rest" or "Clench").
    Text { text: String },
    /// Task-time MI: the instruction and the mapping of symbols to the k ≤ 4 options.
    Options {
        instruction: String,
        options: Vec<CueOption>,
    },
    /// A written countdown: `text`, then `from_s`, …, 1, one number per second from the onset.
    Countdown { text: String, from_s: u32 },
    /// The scene with its masks flickering, phase-locked to this screen's first frame (t0).
    Flicker {
        scene_id: u64,
        mode: FlickerMode,
        targets: Vec<FlickerTarget>,
        /// Peak modulation depth over the image, in [0, 1].
        contrast: f64,
    },
    /// The scene with the cursor.
    Cursor {
        scene_id: u64,
        position: CursorPosition,
        axis: CursorAxis,
    },
    /// Before any flicker: the photosensitivity warning, until the experimenter acknowledges.
    PhotosensitivityWarning,
    /// Everything stopped (the participant pressed Escape, or an emergency stop).
    Stopped { reason: String },
}

impl Screen {
    /// The wire tag, for logs.
    pub fn kind(&self) -> &'static str {
        match self {
            Screen::Blank => "blank",
            Screen::Fixation => "fixation",
            Screen::Ready => "ready",
            Screen::Cue { .. } => "cue",
            Screen::Text { .. } => "text",
            Screen::Options { .. } => "options",
            Screen::Countdown { .. } => "countdown",
            Screen::Flicker { .. } => "flicker",
            Screen::Cursor { .. } => "cursor",
            Screen::PhotosensitivityWarning => "photosensitivity_warning",
            Screen::Stopped { .. } => "stopped",
        }
    }
}

/// Colours of the participant page, sRGB bytes; sent on join and when the config changes.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
pub struct StimulusStyle {
    /// Behind everything (text screens, the area around the scene).
    pub background_rgb: [u8; 3],
    /// Text, cue symbols, the fixation cross.
    pub text_rgb: [u8; 3],
    /// What a flickering mask blends towards at full intensity (white for luminance flicker).
    pub flicker_rgb: [u8; 3],
    /// The cursor.
    pub cursor_rgb: [u8; 3],
}

impl Default for StimulusStyle {
    /// Black background, white text and flicker, a yellow cursor: the highest contrast.
    fn default() -> Self {
        Self {
            background_rgb: [0, 0, 0],
            text_rgb: [255, 255, 255],
            flicker_rgb: [255, 255, 255],
            cursor_rgb: [255, 214, 0],
        }
    }
}

/// One selectable object of a scene: an id the robot knows, a label, and its mask.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct SceneObject {
    pub object_id: String,
    pub label: String,
    pub mask: Rle,
}

/// A binary mask as uncompressed run lengths over the row-major pixels of a `width_px` ×
/// `height_px` image, starting with a run of background (possibly 0) and alternating (the COCO
/// layout, but row-major).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Eq)]
pub struct Rle {
    pub width_px: u32,
    pub height_px: u32,
    pub runs: Vec<u32>,
}

/// Why an [`Rle`] does not describe its image.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum RleError {
    #[error("mask runs cover {covered_px} pixels, but the image has {expected_px}")]
    WrongLength { covered_px: u64, expected_px: u64 },
    #[error("mask is {width_px}×{height_px} but its image is {image_width_px}×{image_height_px}")]
    WrongSize {
        width_px: u32,
        height_px: u32,
        image_width_px: u32,
        image_height_px: u32,
    },
    #[error("mask buffer has {got} pixels, expected {expected}")]
    WrongBuffer { got: usize, expected: usize },
}

impl Rle {
    /// Encode `inside` (row-major, `width_px * height_px` values).
    pub fn encode(width_px: u32, height_px: u32, inside: &[bool]) -> Result<Rle, RleError> {
        let expected = width_px as usize * height_px as usize;
        if inside.len() != expected {
            return Err(RleError::WrongBuffer {
                got: inside.len(),
                expected,
            });
        }
        let mut runs = Vec::new();
        let mut current = false;
        let mut len = 0u32;
        for &v in inside {
            if v != current {
                runs.push(len);
                len = 0;
                current = v;
            }
            len += 1;
        }
        runs.push(len);
        Ok(Rle {
            width_px,
            height_px,
            runs,
        })
    }

    /// Check the runs cover the image exactly.
    pub fn validate(&self) -> Result<(), RleError> {
        let covered_px: u64 = self.runs.iter().map(|&r| u64::from(r)).sum();
        let expected_px = u64::from(self.width_px) * u64::from(self.height_px);
        if covered_px != expected_px {
            return Err(RleError::WrongLength {
                covered_px,
                expected_px,
            });
        }
        Ok(())
    }

    /// Write `value` into `labels` (row-major, the image's size) wherever the mask is set; other
    /// pixels are left as they are, so later masks win where masks overlap.
    pub fn paint(&self, labels: &mut [u8], value: u8) -> Result<(), RleError> {
        self.validate()?;
        let expected = self.width_px as usize * self.height_px as usize;
        if labels.len() != expected {
            return Err(RleError::WrongBuffer {
                got: labels.len(),
                expected,
            });
        }
        let mut at = 0usize;
        for (i, &run) in self.runs.iter().enumerate() {
            let end = at + run as usize;
            if i % 2 == 1 {
                labels[at..end].fill(value);
            }
            at = end;
        }
        Ok(())
    }

    /// Number of pixels inside the mask.
    pub fn area_px(&self) -> u64 {
        self.runs
            .iter()
            .skip(1)
            .step_by(2)
            .map(|&r| u64::from(r))
            .sum()
    }
}

/// The page's measurement of its display's refresh, from requestAnimationFrame intervals.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct RefreshReport {
    pub refresh_hz: f64,
    /// Estimated refresh period, µs (fractional: 16 666.7 at 60 Hz).
    pub period_us: f64,
    /// Intervals the estimate used, and how many were dropped frames (> 1.5 periods).
    pub n_intervals: u32,
    pub n_dropped: u32,
    /// Median absolute deviation of single-refresh intervals from the period, µs.
    pub jitter_us: f64,
}

/// One presented frame while a stimulus screen is up.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// Frame index since page load (counts presented frames).
    pub index: u64,
    /// Estimated presentation time on the server clock.
    pub t_present_server_us: i64,
    /// Refreshes missed just before this frame (0 normally).
    pub n_missed_before: u32,
    /// Luminance of every flicker target on this frame, in target order, [0, 1]; empty when
    /// nothing flickers.
    pub intensities: Vec<f32>,
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn rle_round_trip_and_paint() {
        let inside = [false, true, true, false, false, true, true, true, false];
        let rle = Rle::encode(3, 3, &inside).unwrap();
        assert_eq!(rle.runs, vec![1, 2, 2, 3, 1]);
        assert_eq!(rle.area_px(), 5);
        let mut labels = [0u8; 9];
        rle.paint(&mut labels, 7).unwrap();
        let back: Vec<bool> = labels.iter().map(|&l| l == 7).collect();
        assert_eq!(back, inside);
    }

    #[test]
    fn rle_starting_inside_has_empty_first_run() {
        let rle = Rle::encode(2, 1, &[true, true]).unwrap();
        assert_eq!(rle.runs, vec![0, 2]);
    }

    #[test]
    fn rle_refuses_wrong_cover() {
        let rle = Rle {
            width_px: 4,
            height_px: 2,
            runs: vec![3, 4],
        };
        assert_eq!(
            rle.validate(),
            Err(RleError::WrongLength {
                covered_px: 7,
                expected_px: 8
            })
        );
        let mut labels = [0u8; 8];
        assert!(rle.paint(&mut labels, 1).is_err());
        assert_eq!(labels, [0; 8], "a refused mask paints nothing");
    }
}
