//! Stimulus planning shared by the server (which plans and checks) and the participant page
//! (which draws): pure maths, no I/O, builds for wasm32.
//!
//! - [`modulation`]: a target's luminance on a frame, from time since onset (square or sine).
//! - [`refresh`]: a robust refresh-rate estimate from requestAnimationFrame timestamps.
//! - [`plan`]: whether a display can show a frequency set, and what it could show instead.
//! - [`schedule`]: the MI and EMG calibration sequences and the decision prompts, as timed screens.
//! - [`spectrum`]: the peak frequency of an unevenly sampled signal (frame logs, pixel probes).
//! - [`cursor`]: the cursor's movement along x, then y, then z, or continuously in 2-D.

pub mod cursor;
pub mod modulation;
pub mod plan;
pub mod refresh;
pub mod schedule;
pub mod spectrum;
