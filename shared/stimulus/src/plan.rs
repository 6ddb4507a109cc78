//! Can this display show this frequency set? Square waves need a whole number of frames per
//! cycle; any mode needs at least two frames per cycle (f < refresh / 2 for a sampled sine).

use noir_protocol::stimulus::FlickerMode;
use serde::Serialize;
use thiserror::Error;

/// A requested frequency is within this fraction of a whole-frame one: show that one instead
/// (0.05 Hz at 10 Hz, well inside a CCA decoder's resolution for a 10 s window).
pub const WHOLE_FRAME_TOLERANCE: f64 = 0.005;

/// One target as the display will show it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannedFrequency {
    pub requested_hz: f64,
    /// What is actually presented: refresh / frames_per_cycle in square mode, the request in sine.
    pub presented_hz: f64,
    /// Square mode: the whole number of frames per cycle.
    pub frames_per_cycle: Option<u32>,
}

/// Why one frequency cannot be shown.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FrequencyError {
    #[error("{freq_hz} Hz is not a positive, finite frequency")]
    NotPositive { freq_hz: f64 },
    #[error(
        "{freq_hz} Hz needs at least 2 frames per cycle; at {refresh_hz:.2} Hz refresh the \
         limit is below {limit_hz:.2} Hz"
    )]
    TooFast {
        freq_hz: f64,
        refresh_hz: f64,
        limit_hz: f64,
    },
    #[error(
        "{freq_hz} Hz is {frames_per_cycle:.2} frames per cycle at {refresh_hz:.2} Hz refresh; \
         square mode needs a whole number (nearest: {nearest_hz:.3} Hz, or use sine mode)"
    )]
    NotWholeFrames {
        freq_hz: f64,
        refresh_hz: f64,
        frames_per_cycle: f64,
        nearest_hz: f64,
    },
    #[error("{freq_hz} Hz appears twice (targets {first} and {second})")]
    Duplicate {
        freq_hz: f64,
        first: usize,
        second: usize,
    },
}

/// Every reason a set was refused.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("the display cannot show this {mode:?} flicker set: {}", join(.errors))]
pub struct PlanRefused {
    pub mode: FlickerMode,
    pub errors: Vec<FrequencyError>,
}

fn join(errors: &[FrequencyError]) -> String {
    errors
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

/// Plan `freqs_hz` on a display refreshing at `refresh_hz`, or say everything that is wrong.
pub fn plan(
    freqs_hz: &[f64],
    mode: FlickerMode,
    refresh_hz: f64,
) -> Result<Vec<PlannedFrequency>, PlanRefused> {
    let mut planned = Vec::with_capacity(freqs_hz.len());
    let mut errors = Vec::new();
    for &freq_hz in freqs_hz {
        match plan_one(freq_hz, mode, refresh_hz) {
            Ok(p) => planned.push(p),
            Err(e) => errors.push(e),
        }
    }
    for (second, p) in planned.iter().enumerate() {
        if let Some(first) = planned[..second]
            .iter()
            .position(|q| (q.presented_hz - p.presented_hz).abs() < 1e-9)
        {
            errors.push(FrequencyError::Duplicate {
                freq_hz: p.presented_hz,
                first,
                second,
            });
        }
    }
    if errors.is_empty() {
        Ok(planned)
    } else {
        Err(PlanRefused { mode, errors })
    }
}

fn plan_one(
    freq_hz: f64,
    mode: FlickerMode,
    refresh_hz: f64,
) -> Result<PlannedFrequency, FrequencyError> {
    if !(freq_hz.is_finite() && freq_hz > 0.0) {
        return Err(FrequencyError::NotPositive { freq_hz });
    }
    let frames_per_cycle = refresh_hz / freq_hz;
    match mode {
        FlickerMode::Sine => {
            if frames_per_cycle <= 2.0 {
                return Err(FrequencyError::TooFast {
                    freq_hz,
                    refresh_hz,
                    limit_hz: refresh_hz / 2.0,
                });
            }
            Ok(PlannedFrequency {
                requested_hz: freq_hz,
                presented_hz: freq_hz,
                frames_per_cycle: None,
            })
        }
        FlickerMode::Square => {
            let whole = frames_per_cycle.round();
            if whole < 2.0 {
                return Err(FrequencyError::TooFast {
                    freq_hz,
                    refresh_hz,
                    limit_hz: refresh_hz / 2.0,
                });
            }
            let nearest_hz = refresh_hz / whole;
            if (nearest_hz - freq_hz).abs() > WHOLE_FRAME_TOLERANCE * freq_hz {
                return Err(FrequencyError::NotWholeFrames {
                    freq_hz,
                    refresh_hz,
                    frames_per_cycle,
                    nearest_hz,
                });
            }
            Ok(PlannedFrequency {
                requested_hz: freq_hz,
                presented_hz: nearest_hz,
                frames_per_cycle: Some(whole as u32),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const NOIR_HZ: [f64; 4] = [6.0, 7.5, 8.57, 10.0];

    #[test]
    fn noir_set_at_60_hz_is_10_8_7_6_frames() {
        let p = plan(&NOIR_HZ, FlickerMode::Square, 60.0).unwrap();
        let frames: Vec<_> = p.iter().map(|p| p.frames_per_cycle.unwrap()).collect();
        assert_eq!(frames, [10, 8, 7, 6]);
        // 8.57 is shown as exactly 60 / 7.
        assert!((p[2].presented_hz - 60.0 / 7.0).abs() < 1e-12);
    }

    #[test]
    fn noir_set_at_59_94_hz_shifts_slightly() {
        let p = plan(&NOIR_HZ, FlickerMode::Square, 59.94).unwrap();
        assert!((p[3].presented_hz - 9.99).abs() < 1e-9);
    }

    #[test]
    fn square_at_144_hz_is_refused_with_every_reason() {
        let err = plan(&NOIR_HZ, FlickerMode::Square, 144.0).unwrap_err();
        // 144/6 = 24 and 144/8.57 = 16.8 are not whole; 144/7.5 = 19.2 nor; 144/10 = 14.4 nor.
        // 6 Hz is exactly 24 frames: allowed.
        assert_eq!(err.errors.len(), 3, "{err}");
        assert!(err.to_string().contains("8.57 Hz is 16.80 frames"), "{err}");
        // Sine mode shows the same set at 144 Hz.
        assert!(plan(&NOIR_HZ, FlickerMode::Sine, 144.0).is_ok());
    }

    #[test]
    fn above_half_the_refresh_is_refused() {
        let err = plan(&[31.0], FlickerMode::Sine, 60.0).unwrap_err();
        assert!(matches!(err.errors[0], FrequencyError::TooFast { .. }));
        let err = plan(&[0.0, f64::NAN], FlickerMode::Sine, 60.0).unwrap_err();
        assert_eq!(err.errors.len(), 2);
    }

    #[test]
    fn duplicates_after_rounding_are_refused() {
        let err = plan(&[10.0, 10.02], FlickerMode::Square, 60.0).unwrap_err();
        assert!(matches!(
            err.errors[0],
            FrequencyError::Duplicate {
                first: 0,
                second: 1,
                ..
            }
        ));
    }
}
