//! A flicker target's luminance on one frame.
//!
//! Both modes take the time since the selection onset t0 of the frame's *presentation*, so a
//! dropped frame does not shift the phase of later frames: the square wave's frame index is
//! derived from time, not counted.

use noir_protocol::stimulus::FlickerMode;

/// Luminance in [0, 1] of a target at `freq_hz` with phase `phase_rad` (at t0), on the frame
/// presented `t_since_onset_s` after t0, on a display refreshing every `period_s`.
///
/// - Sine: L = 0.5 (1 + sin(2π f t + φ)).
/// - Square: frame k = round(t / period); the cycle is N = 1 / (f × period) frames; the target is
///   on while (k + φ N / 2π) mod N < N / 2. At 60 Hz, 10 Hz is 3 on / 3 off, 8.57 Hz 4 on / 3 off.
pub fn intensity(
    mode: FlickerMode,
    freq_hz: f64,
    phase_rad: f64,
    t_since_onset_s: f64,
    period_s: f64,
) -> f64 {
    match mode {
        FlickerMode::Sine => {
            0.5 * (1.0 + (std::f64::consts::TAU * freq_hz * t_since_onset_s + phase_rad).sin())
        }
        FlickerMode::Square => {
            // Whole frames: square mode is only planned where the cycle is a whole number of
            // frames (`plan`), so rounding removes the drift a measured period's error would add.
            let frames_per_cycle = (1.0 / (freq_hz * period_s)).round().max(2.0);
            let k = (t_since_onset_s / period_s).round();
            let offset_frames = phase_rad / std::f64::consts::TAU * frames_per_cycle;
            let position = ((k + offset_frames) / frames_per_cycle).rem_euclid(1.0);
            // The tolerance keeps exact half-cycle boundaries (k = 3 of 6) in the off half
            // despite rounding in the division.
            if position < 0.5 - 1e-9 { 1.0 } else { 0.0 }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P60: f64 = 1.0 / 60.0;

    fn square_frames(freq_hz: f64, n: usize) -> Vec<u8> {
        (0..n)
            .map(|k| intensity(FlickerMode::Square, freq_hz, 0.0, k as f64 * P60, P60) as u8)
            .collect()
    }

    #[test]
    fn noir_frequencies_are_whole_frame_cycles_at_60_hz() {
        assert_eq!(
            square_frames(10.0, 12),
            [1, 1, 1, 0, 0, 0, 1, 1, 1, 0, 0, 0]
        );
        assert_eq!(square_frames(7.5, 8), [1, 1, 1, 1, 0, 0, 0, 0]);
        assert_eq!(
            square_frames(60.0 / 7.0, 14),
            [1, 1, 1, 1, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0]
        );
        assert_eq!(square_frames(6.0, 10), [1, 1, 1, 1, 1, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn a_late_frame_keeps_the_phase_of_the_next() {
        // Frame 4 came 8 ms late: it is still frame 4 (rounded), and frame 5 is unaffected.
        let late = intensity(FlickerMode::Square, 10.0, 0.0, 4.0 * P60 + 0.008, P60);
        assert_eq!(late, 0.0);
        let next = intensity(FlickerMode::Square, 10.0, 0.0, 6.0 * P60, P60);
        assert_eq!(next, 1.0);
    }

    #[test]
    fn phase_shifts_the_square_wave_by_frames() {
        // Half a cycle of phase turns 10 Hz's on frames off.
        let shifted: Vec<u8> = (0..6)
            .map(|k| {
                intensity(
                    FlickerMode::Square,
                    10.0,
                    std::f64::consts::PI,
                    k as f64 * P60,
                    P60,
                ) as u8
            })
            .collect();
        assert_eq!(shifted, [0, 0, 0, 1, 1, 1]);
    }

    #[test]
    fn sine_starts_at_its_phase_and_stays_in_range() {
        assert!((intensity(FlickerMode::Sine, 7.5, 0.0, 0.0, P60) - 0.5).abs() < 1e-12);
        let quarter = intensity(
            FlickerMode::Sine,
            7.5,
            std::f64::consts::FRAC_PI_2,
            0.0,
            P60,
        );
        assert!((quarter - 1.0).abs() < 1e-12);
        for k in 0..600 {
            let l = intensity(FlickerMode::Sine, 8.57, 1.0, k as f64 * 0.007, P60);
            assert!((0.0..=1.0).contains(&l));
        }
    }
}
