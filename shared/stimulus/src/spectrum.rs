//! Where a sampled signal's spectrum peaks, for unevenly spaced samples (frame times jitter and
//! frames drop): the periodogram |Σ (x − mean) e^(−2πi f t)|² on a frequency grid.
//!
//! A direct sum, not an FFT: samples are not evenly spaced, and a few hundred samples times a
//! few thousand grid points is well under a millisecond.

/// The frequency in [lo_hz, hi_hz] (grid step `step_hz`) with the largest periodogram power of
/// `values` sampled at `times_s`, or `None` for fewer than 2 samples or a bad grid.
pub fn peak_hz(
    times_s: &[f64],
    values: &[f64],
    lo_hz: f64,
    hi_hz: f64,
    step_hz: f64,
) -> Option<f64> {
    let n = times_s.len().min(values.len());
    if n < 2 || !(step_hz > 0.0 && hi_hz >= lo_hz && lo_hz.is_finite() && hi_hz.is_finite()) {
        return None;
    }
    let mean = values[..n].iter().sum::<f64>() / n as f64;
    let n_steps = ((hi_hz - lo_hz) / step_hz).round() as usize;
    let mut best = (f64::NEG_INFINITY, lo_hz);
    for i in 0..=n_steps {
        let f = lo_hz + i as f64 * step_hz;
        let w = std::f64::consts::TAU * f;
        let (mut re, mut im) = (0.0, 0.0);
        for (&t, &x) in times_s[..n].iter().zip(&values[..n]) {
            let (s, c) = (w * t).sin_cos();
            re += (x - mean) * c;
            im -= (x - mean) * s;
        }
        let power = re * re + im * im;
        if power > best.0 {
            best = (power, f);
        }
    }
    Some(best.1)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use noir_protocol::stimulus::FlickerMode;

    use super::*;
    use crate::modulation::intensity;

    #[test]
    fn finds_each_noir_frequency_of_a_60_hz_square_wave() {
        let period = 1.0 / 60.0;
        for f in [6.0, 7.5, 60.0 / 7.0, 10.0] {
            let t: Vec<f64> = (0..600).map(|k| k as f64 * period).collect();
            let x: Vec<f64> = t
                .iter()
                .map(|&t| intensity(FlickerMode::Square, f, 0.0, t, period))
                .collect();
            let peak = peak_hz(&t, &x, 1.0, 20.0, 0.01).unwrap();
            assert!((peak - f).abs() < 0.02, "{f}: {peak}");
        }
    }

    #[test]
    fn uneven_samples_and_degenerate_input() {
        // A 9 Hz sine sampled with dropped samples.
        let t: Vec<f64> = (0..600)
            .filter(|k| k % 13 != 0)
            .map(|k| k as f64 / 60.0)
            .collect();
        let x: Vec<f64> = t
            .iter()
            .map(|t| (std::f64::consts::TAU * 9.0 * t).sin())
            .collect();
        assert!((peak_hz(&t, &x, 1.0, 20.0, 0.01).unwrap() - 9.0).abs() < 0.02);
        assert_eq!(peak_hz(&[0.0], &[1.0], 1.0, 2.0, 0.1), None);
        assert_eq!(peak_hz(&t, &x, 5.0, 1.0, 0.1), None);
    }
}
