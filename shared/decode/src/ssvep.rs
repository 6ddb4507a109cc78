//! SSVEP target detection by canonical correlation analysis (CCA), the NOIR paper's decoder.
//!
//! For each target frequency f the references are sin and cos at f, 2f, ... (`n_harmonics`).
//! The score of a target is the largest canonical correlation between the EEG window and its
//! references: with both sets of columns centred, the largest singular value of `Ux^T Uy`, where
//! `Ux`, `Uy` are orthonormal bases of their column spaces. Bases come from an SVD with a rank
//! tolerance (as `scipy.linalg.orth`), so rank-deficient data such as average-referenced
//! channels give exact correlations instead of spurious ones.

use nalgebra::DMatrix;
use thiserror::Error;

use crate::filter::{FilterError, Sos};

/// Settings of a CCA decoder.
#[derive(Debug, Clone, PartialEq)]
pub struct CcaConfig {
    /// Stimulus frequency of each target, Hz; the target index is the position here.
    pub freqs_hz: Vec<f64>,
    /// Reference harmonics per target (the paper uses 2: f and 2f).
    pub n_harmonics: usize,
    pub sfreq_hz: f64,
    /// Mains frequency to notch out of each window first (50 or 60 Hz), if any.
    pub line_hz: Option<f64>,
    /// Quality factor of that notch.
    pub notch_q: f64,
}

/// Why a CCA decoder cannot be planned or cannot score a window.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SsvepError {
    #[error("no target frequencies given")]
    NoTargets,
    #[error("n_harmonics must be at least 1")]
    NoHarmonics,
    #[error("a filter bank needs at least one sub-band")]
    NoBands,
    #[error(
        "target {target} at {freq_hz} Hz: harmonic {harmonic} ({harmonic_hz} Hz) is at or above Nyquist ({nyquist_hz} Hz)"
    )]
    HarmonicAboveNyquist {
        target: usize,
        freq_hz: f64,
        harmonic: usize,
        harmonic_hz: f64,
        nyquist_hz: f64,
    },
    #[error("window of {n_samples} samples is shorter than the {n_refs} reference signals need")]
    WindowTooShort { n_samples: usize, n_refs: usize },
    #[error("window holds {n_values} values, not {n_channels} channels x {n_samples} samples")]
    Shape {
        n_values: usize,
        n_channels: usize,
        n_samples: usize,
    },
    #[error("channel {channel}, sample {sample} is {value}: every sample must be finite")]
    NotFinite {
        channel: usize,
        sample: usize,
        value: f64,
    },
    #[error("the window's values overflow when filtered (samples near the largest f64)")]
    Overflow,
    #[error("every channel of the window is flat: there is no signal to decode")]
    NoSignal,
    #[error(transparent)]
    Filter(#[from] FilterError),
    /// A calibrated TRCA model as a window decoder (dynamic stopping).
    #[error("TRCA: {0}")]
    Trca(#[from] crate::trca::TrcaError),
}

/// A CCA decoder planned for one window length: references and their bases built once.
#[derive(Debug, Clone)]
pub struct CcaPlan {
    config: CcaConfig,
    n_samples: usize,
    notch: Option<Sos>,
    /// Orthonormal bases of every target's centred references side by side, transposed:
    /// `(Σ rank, n_samples)`, so one product with the window serves all targets.
    reference_bases_t: DMatrix<f64>,
    /// Column range of each target in `reference_bases`.
    target_columns: Vec<std::ops::Range<usize>>,
}

/// Centre columns and return an orthonormal basis of their span (SVD, scipy `orth` tolerance).
fn orth_centered(mut m: DMatrix<f64>) -> DMatrix<f64> {
    for mut col in m.column_iter_mut() {
        let mean = col.mean();
        col.add_scalar_mut(-mean);
    }
    let (n_rows, n_cols) = m.shape();
    let svd = m.svd(true, false);
    let s_max = svd.singular_values.iter().fold(0.0f64, |a, &b| a.max(b));
    let tol = s_max * f64::EPSILON * n_rows.max(n_cols) as f64;
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&i| svd.singular_values[i] > tol && s_max > 0.0)
        .collect();
    match svd.u {
        Some(u) => u.select_columns(&keep),
        None => DMatrix::zeros(n_rows, 0),
    }
}

fn centred(mut m: DMatrix<f64>) -> DMatrix<f64> {
    for mut col in m.column_iter_mut() {
        let mean = col.mean();
        col.add_scalar_mut(-mean);
    }
    m
}

/// Beyond this condition number the Gram matrix's eigenvalues lose too many digits (error
/// about κ² ε): the window is then decomposed by Householder QR instead.
const GRAM_MAX_CONDITION: f64 = 1e4;

/// For centred `x` = U S V^T (thin SVD), the whitening rows `S^-1 V^T` over the numerically
/// non-zero singular values (`orth`'s tolerance), given `gram` = `x^T x`; `None` when every
/// column is flat.
///
/// Well-conditioned windows (all of real multi-channel EEG) take the eigen decomposition of the
/// small Gram matrix `x^T x = V S^2 V^T`. Ill-conditioned or rank-deficient ones (such as
/// average-referenced channels) take the exact route: the SVD of R from a Householder QR of `x`,
/// which has the same singular values and V and is backward stable.
fn whitening(x: &DMatrix<f64>, gram: DMatrix<f64>) -> Option<DMatrix<f64>> {
    let (n_rows, n_cols) = x.shape();
    if n_rows > n_cols {
        let eig = nalgebra::SymmetricEigen::new(gram);
        let (min, max) = (eig.eigenvalues.min(), eig.eigenvalues.max());
        if max > 0.0 && min * GRAM_MAX_CONDITION * GRAM_MAX_CONDITION > max {
            let mut w = eig.eigenvectors.transpose();
            for (mut row, &l) in w.row_iter_mut().zip(eig.eigenvalues.iter()) {
                row.scale_mut(1.0 / l.sqrt());
            }
            return Some(w);
        }
    }
    let r = if n_rows > n_cols {
        x.clone().qr().r()
    } else {
        x.clone()
    };
    let svd = r.svd(false, true);
    let v_t = svd.v_t?;
    let s_max = svd.singular_values.iter().fold(0.0f64, |a, &b| a.max(b));
    let tol = s_max * f64::EPSILON * n_rows.max(n_cols) as f64;
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&i| svd.singular_values[i] > tol && s_max > 0.0)
        .collect();
    if keep.is_empty() {
        return None;
    }
    let mut w = v_t.select_rows(&keep);
    for (row, &i) in keep.iter().enumerate() {
        w.row_mut(row).scale_mut(1.0 / svd.singular_values[i]);
    }
    Some(w)
}

impl CcaPlan {
    pub fn new(config: CcaConfig, n_samples: usize) -> Result<Self, SsvepError> {
        if config.freqs_hz.is_empty() {
            return Err(SsvepError::NoTargets);
        }
        if config.n_harmonics == 0 {
            return Err(SsvepError::NoHarmonics);
        }
        let nyquist_hz = config.sfreq_hz / 2.0;
        for (target, &freq_hz) in config.freqs_hz.iter().enumerate() {
            for harmonic in 1..=config.n_harmonics {
                let harmonic_hz = freq_hz * harmonic as f64;
                if !(harmonic_hz > 0.0 && harmonic_hz < nyquist_hz) {
                    return Err(SsvepError::HarmonicAboveNyquist {
                        target,
                        freq_hz,
                        harmonic,
                        harmonic_hz,
                        nyquist_hz,
                    });
                }
            }
        }
        let n_refs = 2 * config.n_harmonics;
        if n_samples <= n_refs {
            return Err(SsvepError::WindowTooShort { n_samples, n_refs });
        }
        let notch = Sos::optional_notch(config.line_hz, config.notch_q, config.sfreq_hz)?;
        let bases: Vec<DMatrix<f64>> = config
            .freqs_hz
            .iter()
            .map(|&f| {
                let refs = DMatrix::from_fn(n_samples, n_refs, |i, j| {
                    let t_s = i as f64 / config.sfreq_hz;
                    let phase = 2.0 * std::f64::consts::PI * f * (j / 2 + 1) as f64 * t_s;
                    if j % 2 == 0 { phase.sin() } else { phase.cos() }
                });
                orth_centered(refs)
            })
            .collect();
        let mut target_columns = Vec::with_capacity(bases.len());
        let mut start = 0;
        for b in &bases {
            target_columns.push(start..start + b.ncols());
            start += b.ncols();
        }
        let mut reference_bases_t = DMatrix::zeros(start, n_samples);
        for (b, cols) in bases.iter().zip(&target_columns) {
            reference_bases_t
                .rows_mut(cols.start, cols.len())
                .copy_from(&b.transpose());
        }
        Ok(Self {
            config,
            n_samples,
            notch,
            reference_bases_t,
            target_columns,
        })
    }

    pub fn config(&self) -> &CcaConfig {
        &self.config
    }

    pub fn n_samples(&self) -> usize {
        self.n_samples
    }

    /// Canonical correlation with each target, in target order, for a `(n_channels, n_samples)`
    /// channel-major window.
    pub fn correlations(&self, window: &[f64], n_channels: usize) -> Result<Vec<f64>, SsvepError> {
        let n_samples = self.n_samples;
        check_window(window, n_channels, n_samples)?;
        // (n_samples, n_channels): column c is channel c, notched when configured.
        let mut x = DMatrix::from_column_slice(n_samples, n_channels, window);
        if let Some(notch) = &self.notch {
            notch.filtfilt_channels(x.as_mut_slice(), n_channels)?;
        }
        let mut x = centred(x);
        let mut gram = x.tr_mul(&x);
        if !gram.iter().all(|v| v.is_finite()) {
            // Products of huge (finite) samples overflowed. Correlations ignore scale, so
            // normalise and redo; NaN must never reach an eigen iteration.
            let max = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if !max.is_finite() {
                return Err(SsvepError::Overflow);
            }
            x /= max;
            gram = x.tr_mul(&x);
        }
        let Some(whiten) = whitening(&x, gram) else {
            return Err(SsvepError::NoSignal);
        };
        // Ux = Xc V S^-1 spans the window, so Uy^T Ux = (Uy^T Xc) V S^-1: no n_samples-long
        // basis of the window is ever formed, and one product covers every target.
        let m = &self.reference_bases_t * &x * whiten.transpose();
        Ok(self
            .target_columns
            .iter()
            .map(|cols| {
                // Largest singular value of this target's block, from its small Gram matrix.
                let block = m.rows(cols.start, cols.len());
                let gram = block * block.transpose();
                let top = nalgebra::SymmetricEigen::new(gram).eigenvalues.max();
                top.max(0.0).sqrt().min(1.0)
            })
            .collect())
    }

    /// Targets ranked by correlation, best first: `(target index, correlation)`.
    pub fn rank(&self, window: &[f64], n_channels: usize) -> Result<Vec<(usize, f64)>, SsvepError> {
        Ok(ranked(self.correlations(window, n_channels)?))
    }
}

/// A `(n_channels, n_samples)` window of finite samples, or the error saying what is wrong.
fn check_window(window: &[f64], n_channels: usize, n_samples: usize) -> Result<(), SsvepError> {
    if n_channels == 0 || window.len() != n_channels * n_samples {
        return Err(SsvepError::Shape {
            n_values: window.len(),
            n_channels,
            n_samples,
        });
    }
    if let Some((i, &value)) = window.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(SsvepError::NotFinite {
            channel: i / n_samples,
            sample: i % n_samples,
            value,
        });
    }
    Ok(())
}

/// `(target index, score)` pairs, best first.
fn ranked(scores: Vec<f64>) -> Vec<(usize, f64)> {
    let mut ranked: Vec<(usize, f64)> = scores.into_iter().enumerate().collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    ranked
}

/// Filter-bank CCA (Chen et al. 2015): the window is split into sub-bands, each scored by CCA,
/// and a target's score is `sum_n w(n) * rho_n^2` with `w(n) = n^-a + b`. Sub-band filters are
/// 4th-order Butterworth band-passes applied zero-phase to the window (Chen used Chebyshev I;
/// the weights and band layout are his).
#[derive(Debug, Clone, PartialEq)]
pub struct FbccaConfig {
    /// Targets, harmonics, sampling rate and mains notch, as for plain CCA.
    pub cca: CcaConfig,
    /// Lower edge of sub-band n (1-based) is `n * band_low_step_hz`.
    pub band_low_step_hz: f64,
    /// Upper edge of every sub-band.
    pub band_high_hz: f64,
    pub n_bands: usize,
    /// Weight exponent a and offset b in `w(n) = n^-a + b`.
    pub weight_a: f64,
    pub weight_b: f64,
}

impl FbccaConfig {
    /// Chen et al. 2015's layout: five bands from n * 8 Hz to 88 Hz, a = 1.25, b = 0.25.
    pub fn chen2015(cca: CcaConfig) -> Self {
        Self {
            cca,
            band_low_step_hz: 8.0,
            band_high_hz: 88.0,
            n_bands: 5,
            weight_a: 1.25,
            weight_b: 0.25,
        }
    }
}

/// A filter-bank CCA decoder planned for one window length.
#[derive(Debug, Clone)]
pub struct FbccaPlan {
    notch: Option<Sos>,
    /// Per sub-band: its band-pass and weight.
    bands: Vec<(Sos, f64)>,
    /// CCA on already-notched data.
    cca: CcaPlan,
}

impl FbccaPlan {
    pub fn new(config: FbccaConfig, n_samples: usize) -> Result<Self, SsvepError> {
        if config.n_bands == 0 {
            return Err(SsvepError::NoBands);
        }
        let sfreq_hz = config.cca.sfreq_hz;
        let notch = Sos::optional_notch(config.cca.line_hz, config.cca.notch_q, sfreq_hz)?;
        let bands = (1..=config.n_bands)
            .map(|n| {
                let band = crate::filter::Band::Bandpass {
                    low_hz: n as f64 * config.band_low_step_hz,
                    high_hz: config.band_high_hz,
                };
                let weight = (n as f64).powf(-config.weight_a) + config.weight_b;
                Ok((Sos::butter(4, band, sfreq_hz)?, weight))
            })
            .collect::<Result<Vec<_>, SsvepError>>()?;
        let cca = CcaPlan::new(
            CcaConfig {
                line_hz: None,
                ..config.cca
            },
            n_samples,
        )?;
        Ok(Self { notch, bands, cca })
    }

    /// Weighted score of each target, in target order.
    pub fn scores(&self, window: &[f64], n_channels: usize) -> Result<Vec<f64>, SsvepError> {
        let n_samples = self.cca.n_samples();
        check_window(window, n_channels, n_samples)?;
        let mut notched = window.to_vec();
        if let Some(notch) = &self.notch {
            notch.filtfilt_channels(&mut notched, n_channels)?;
        }
        let mut scores = vec![0.0; self.cca.config().freqs_hz.len()];
        let mut banded = vec![0.0; notched.len()];
        for (sos, weight) in &self.bands {
            banded.copy_from_slice(&notched);
            sos.filtfilt_channels(&mut banded, n_channels)?;
            for (score, rho) in scores
                .iter_mut()
                .zip(self.cca.correlations(&banded, n_channels)?)
            {
                *score += weight * rho * rho;
            }
        }
        Ok(scores)
    }

    /// Targets ranked by score, best first.
    pub fn rank(&self, window: &[f64], n_channels: usize) -> Result<Vec<(usize, f64)>, SsvepError> {
        Ok(ranked(self.scores(window, n_channels)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(freqs_hz: &[f64]) -> CcaConfig {
        CcaConfig {
            freqs_hz: freqs_hz.to_vec(),
            n_harmonics: 2,
            sfreq_hz: 256.0,
            line_hz: Some(50.0),
            notch_q: 30.0,
        }
    }

    /// `n_channels` mixtures of an SSVEP at `f` (with a harmonic) and seeded noise.
    fn ssvep_window(f: f64, n_channels: usize, n_samples: usize, snr: f64) -> Vec<f64> {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut noise = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut w = Vec::with_capacity(n_channels * n_samples);
        for c in 0..n_channels {
            for i in 0..n_samples {
                let t = i as f64 / 256.0;
                let phase = 0.3 * c as f64;
                let s = (2.0 * std::f64::consts::PI * f * t + phase).sin()
                    + 0.4 * (4.0 * std::f64::consts::PI * f * t).cos();
                w.push(snr * s + noise());
            }
        }
        w
    }

    #[test]
    fn finds_the_attended_frequency() {
        let plan = CcaPlan::new(config(&[6.0, 7.5, 8.57, 10.0]), 256).unwrap();
        for (target, f) in [6.0, 7.5, 8.57, 10.0].into_iter().enumerate() {
            let ranked = plan.rank(&ssvep_window(f, 8, 256, 0.3), 8).unwrap();
            assert_eq!(ranked[0].0, target, "{f} Hz: {ranked:?}");
            assert!(ranked[0].1 > ranked[1].1 && ranked[0].1 <= 1.0);
        }
    }

    #[test]
    fn exact_references_correlate_perfectly_and_scale_does_not_matter() {
        let plan = CcaPlan::new(
            CcaConfig {
                line_hz: None,
                ..config(&[10.0, 13.0])
            },
            256,
        )
        .unwrap();
        let clean = ssvep_window(10.0, 3, 256, 1e6);
        let rho = plan.correlations(&clean, 3).unwrap();
        assert!((rho[0] - 1.0).abs() < 1e-6, "{rho:?}");
        let noisy = ssvep_window(13.0, 4, 256, 0.2);
        let scaled: Vec<f64> = noisy.iter().map(|v| v * 1e-6 + 3.0).collect();
        let (a, b) = (
            plan.correlations(&noisy, 4).unwrap(),
            plan.correlations(&scaled, 4).unwrap(),
        );
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn rank_deficient_data_gives_the_same_correlation() {
        // Average reference makes the channels sum to zero; a duplicated channel adds nothing.
        let plan = CcaPlan::new(config(&[7.5, 12.0]), 256).unwrap();
        let w = ssvep_window(7.5, 4, 256, 0.3);
        let n = 256;
        let mut avg = w.clone();
        for i in 0..n {
            let mean = (0..4).map(|c| w[c * n + i]).sum::<f64>() / 4.0;
            (0..4).for_each(|c| avg[c * n + i] -= mean);
        }
        let mut dup = avg.clone();
        dup.extend_from_slice(&avg[..n]);
        let (a, b) = (
            plan.correlations(&avg, 4).unwrap(),
            plan.correlations(&dup, 5).unwrap(),
        );
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn filter_bank_finds_the_attended_frequency_and_refuses_bad_layouts() {
        let cca = config(&[13.0, 17.0, 21.0]);
        let plan = FbccaPlan::new(FbccaConfig::chen2015(cca.clone()), 256).unwrap();
        for (target, f) in [13.0, 17.0, 21.0].into_iter().enumerate() {
            let ranked = plan.rank(&ssvep_window(f, 8, 256, 0.3), 8).unwrap();
            assert_eq!(ranked[0].0, target, "{f} Hz: {ranked:?}");
        }
        let none = FbccaConfig {
            n_bands: 0,
            ..FbccaConfig::chen2015(cca.clone())
        };
        assert!(matches!(
            FbccaPlan::new(none, 256),
            Err(SsvepError::NoBands)
        ));
        // 88 Hz is above Nyquist at 160 Hz.
        let slow = CcaConfig {
            sfreq_hz: 160.0,
            ..config(&[13.0])
        };
        assert!(matches!(
            FbccaPlan::new(FbccaConfig::chen2015(slow), 160),
            Err(SsvepError::Filter(FilterError::Frequency { .. }))
        ));
    }

    #[test]
    fn bad_input_is_named() {
        assert!(matches!(
            CcaPlan::new(config(&[13.0, 70.0]), 256),
            Err(SsvepError::HarmonicAboveNyquist {
                target: 1,
                harmonic: 2,
                ..
            })
        ));
        assert!(matches!(
            CcaPlan::new(config(&[]), 256),
            Err(SsvepError::NoTargets)
        ));
        assert!(matches!(
            CcaPlan::new(config(&[10.0]), 4),
            Err(SsvepError::WindowTooShort { .. })
        ));
        let plan = CcaPlan::new(config(&[10.0]), 256).unwrap();
        let mut w = ssvep_window(10.0, 2, 256, 1.0);
        assert!(matches!(
            plan.correlations(&w, 3),
            Err(SsvepError::Shape { .. })
        ));
        w[256 + 17] = f64::NAN;
        assert!(matches!(
            plan.correlations(&w, 2),
            Err(SsvepError::NotFinite {
                channel: 1,
                sample: 17,
                ..
            })
        ));
        assert!(matches!(
            plan.correlations(&[2.5; 512], 2),
            Err(SsvepError::NoSignal)
        ));
    }
}
