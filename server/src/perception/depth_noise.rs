//! What a real RGB-D camera does to a depth image: the simulator's depth is exact, a
//! structured-light or stereo camera's (Kinect, Xtion, RealSense D435) is not. [`apply`] is a pure,
//! seeded function over a depth image, so a test of perception on simulator frames sees the
//! failures a real camera has: noise that grows with the square of the distance, 1 mm steps,
//! holes along depth discontinuities and a few random missing pixels.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};

use super::geometry::{DepthError, check_image, is_valid_depth};

/// The noise model's parameters. The defaults are a Kinect-class structured-light camera at
/// 0.5–3 m; a D435's noise at those ranges is of the same order.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthNoise {
    /// Axial noise, a Gaussian of standard deviation
    /// `sigma_0_m + sigma_quad_per_m * (z - sigma_z0_m)²` at depth `z` (m). Defaults from
    /// Nguyen, Izadi & Lovell, "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and
    /// Tracking", 3DIMPVT 2012, eq. 2 (surfaces facing the camera within 60°):
    /// 0.0012 + 0.0019 (z − 0.4)², i.e. 1.5 mm at 0.8 m, 4 mm at 1.5 m, 13 mm at 3 m.
    /// Khoshelham & Elberink (Sensors 2012) report the same quadratic growth (≈ 4 cm at 5 m).
    pub sigma_0_m: f64,
    pub sigma_quad_per_m: f64,
    pub sigma_z0_m: f64,
    /// Depth step, m: 1 mm, a `16UC1` image's unit (the driver's output, not the sensor's
    /// disparity step, which is coarser far away and is folded into the noise above).
    pub quantum_m: f64,
    /// Nearer or farther than this: no depth (a D435 sees from about 0.3 m; Kinect from 0.5 m).
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// A pixel whose 4-neighbour is farther or nearer by more than this (or has no depth) lies on
    /// a depth discontinuity, m.
    pub edge_jump_m: f64,
    /// Pixels within this many px of a discontinuity may be missing: the projector's shadow and
    /// the stereo matcher's occlusion band.
    pub edge_width_px: usize,
    /// Probability that a pixel near a discontinuity is missing.
    pub edge_dropout: f64,
    /// Probability that any other pixel is missing (speckle from specularities, IR interference).
    pub dropout: f64,
    /// Seeds every draw: one seed, one noisy image.
    pub seed: u64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        Self {
            sigma_0_m: 0.0012,
            sigma_quad_per_m: 0.0019,
            sigma_z0_m: 0.4,
            quantum_m: 0.001,
            min_range_m: 0.3,
            max_range_m: 10.0,
            edge_jump_m: 0.02,
            edge_width_px: 1,
            edge_dropout: 0.5,
            dropout: 0.005,
            seed: 0,
        }
    }
}

impl DepthNoise {
    /// The axial standard deviation at depth `z_m`, m.
    pub fn sigma_m(&self, z_m: f64) -> f64 {
        self.sigma_0_m + self.sigma_quad_per_m * (z_m - self.sigma_z0_m).powi(2)
    }

    fn validate(&self) -> Result<(), DepthError> {
        let checks: [(&'static str, f64, bool, &'static str); 9] = [
            ("sigma_0_m", self.sigma_0_m, self.sigma_0_m >= 0.0, ">= 0"),
            (
                "sigma_quad_per_m",
                self.sigma_quad_per_m,
                self.sigma_quad_per_m >= 0.0,
                ">= 0",
            ),
            ("sigma_z0_m", self.sigma_z0_m, true, "finite"),
            ("quantum_m", self.quantum_m, self.quantum_m >= 0.0, ">= 0"),
            (
                "min_range_m",
                self.min_range_m,
                self.min_range_m >= 0.0,
                ">= 0",
            ),
            (
                "max_range_m",
                self.max_range_m,
                self.max_range_m > self.min_range_m,
                "> min_range_m",
            ),
            (
                "edge_jump_m",
                self.edge_jump_m,
                self.edge_jump_m > 0.0,
                "> 0",
            ),
            (
                "edge_dropout",
                self.edge_dropout,
                (0.0..=1.0).contains(&self.edge_dropout),
                "in [0, 1]",
            ),
            (
                "dropout",
                self.dropout,
                (0.0..=1.0).contains(&self.dropout),
                "in [0, 1]",
            ),
        ];
        for (field, value, ok, expected) in checks {
            if !value.is_finite() || !ok {
                return Err(DepthError::BadParam {
                    field,
                    value,
                    expected,
                });
            }
        }
        Ok(())
    }
}

/// `depth_m` (row-major `width_px * height_px`, m, NaN or 0 where missing) as the camera
/// `noise` describes would give it: each value is noised, clamped to the range and quantised;
/// missing pixels are NaN.
pub fn apply(
    depth_m: &[f32],
    width_px: usize,
    height_px: usize,
    noise: &DepthNoise,
) -> Result<Vec<f32>, DepthError> {
    check_image(None, depth_m, width_px, height_px)?;
    noise.validate()?;
    let (w, h) = (width_px, height_px);
    let jump = noise.edge_jump_m as f32;
    // Discontinuities on the exact image (a real sensor's holes come from the scene's geometry).
    let mut edge = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let z = depth_m[y * w + x];
            if !is_valid_depth(z) {
                continue;
            }
            let differs = |nx: usize, ny: usize| {
                let n = depth_m[ny * w + nx];
                !is_valid_depth(n) || (n - z).abs() > jump
            };
            edge[y * w + x] = (x > 0 && differs(x - 1, y))
                || (x + 1 < w && differs(x + 1, y))
                || (y > 0 && differs(x, y - 1))
                || (y + 1 < h && differs(x, y + 1));
        }
    }
    let near_edge = dilate(&edge, w, h, noise.edge_width_px);
    let mut rng = ChaCha8Rng::seed_from_u64(noise.seed);
    let mut out = Vec::with_capacity(w * h);
    for (i, &z) in depth_m.iter().enumerate() {
        // Draw the same numbers for every pixel, valid or not: a change in one pixel leaves the
        // others' noise as it was.
        let (u_drop, g) = (uniform(&mut rng), gauss(&mut rng));
        if !is_valid_depth(z) {
            out.push(f32::NAN);
            continue;
        }
        let p_drop = if near_edge[i] {
            noise.edge_dropout
        } else {
            noise.dropout
        };
        let z = f64::from(z);
        let noisy = z + noise.sigma_m(z) * g;
        let quantised = if noise.quantum_m > 0.0 {
            (noisy / noise.quantum_m).round() * noise.quantum_m
        } else {
            noisy
        };
        let in_range = (noise.min_range_m..=noise.max_range_m).contains(&quantised);
        out.push(if u_drop < p_drop || !in_range {
            f32::NAN
        } else {
            quantised as f32
        });
    }
    Ok(out)
}

/// A metric depth image as a `16UC1` one (mm, 0 where missing, saturating at 65.535 m).
pub fn to_mm_u16(depth_m: &[f32]) -> Vec<u16> {
    depth_m
        .iter()
        .map(|&z| {
            if is_valid_depth(z) {
                (f64::from(z) * 1000.0).round().clamp(0.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect()
}

/// A `16UC1` depth image (mm, 0 missing) in metres, NaN where missing.
pub fn from_mm_u16(depth_mm: &[u16]) -> Vec<f32> {
    depth_mm
        .iter()
        .map(|&d| {
            if d == 0 {
                f32::NAN
            } else {
                f32::from(d) / 1000.0
            }
        })
        .collect()
}

/// `mask` grown by `radius_px` (a square structuring element).
pub(crate) fn dilate(mask: &[bool], w: usize, h: usize, radius_px: usize) -> Vec<bool> {
    if radius_px == 0 {
        return mask.to_vec();
    }
    // Separable: rows, then columns.
    let mut rows = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (lo, hi) = (x.saturating_sub(radius_px), (x + radius_px).min(w - 1));
            rows[y * w + x] = mask[y * w + lo..=y * w + hi].iter().any(|&v| v);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        let (lo, hi) = (y.saturating_sub(radius_px), (y + radius_px).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (lo..=hi).any(|yy| rows[yy * w + x]);
        }
    }
    out
}

/// Uniform in [0, 1).
fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal draw (Box–Muller; one of the pair is enough here).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - uniform(rng); // (0, 1]: ln is finite
    let u2 = uniform(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_grows_with_depth_squared_is_quantised_and_seeded() {
        let (w, h) = (200, 100);
        let noise = DepthNoise {
            dropout: 0.0,
            ..DepthNoise::default()
        };
        let mut stats = Vec::new();
        for z in [0.8f32, 2.0, 3.0] {
            let flat = vec![z; w * h];
            let out = apply(&flat, w, h, &noise).unwrap();
            assert_eq!(out, apply(&flat, w, h, &noise).unwrap(), "seeded");
            // A flat image's only edges are its border (no neighbour there is not an edge).
            let inner: Vec<f64> = (1..h - 1)
                .flat_map(|y| (1..w - 1).map(move |x| y * w + x))
                .map(|i| f64::from(out[i]))
                .collect();
            assert!(inner.iter().all(|v| v.is_finite()));
            for v in &inner {
                let mm = v * 1000.0;
                assert!((mm - mm.round()).abs() < 1e-3, "1 mm steps: {v}");
            }
            let mean = inner.iter().sum::<f64>() / inner.len() as f64;
            let sd =
                (inner.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / inner.len() as f64).sqrt();
            let expected = noise.sigma_m(f64::from(z));
            assert!(
                (mean - f64::from(z)).abs() < 3.0 * expected / (inner.len() as f64).sqrt() + 5e-4
            );
            stats.push((sd, expected));
        }
        for (sd, expected) in stats {
            // 1 mm quantisation adds 1/12 mm² of variance.
            let with_q = (expected.powi(2) + 1e-6 / 12.0).sqrt();
            assert!((sd / with_q - 1.0).abs() < 0.05, "sd {sd} vs {with_q}");
        }
        let other = apply(
            &vec![2.0; w * h],
            w,
            h,
            &DepthNoise {
                seed: 1,
                ..noise.clone()
            },
        )
        .unwrap();
        assert_ne!(other, apply(&vec![2.0; w * h], w, h, &noise).unwrap());
    }

    #[test]
    fn holes_follow_discontinuities_and_range() {
        let (w, h) = (100, 100);
        // A near square (1 m) on a far plane (2 m), and a strip nearer than the minimum range.
        let mut depth = vec![2.0f32; w * h];
        for y in 30..70 {
            for x in 30..70 {
                depth[y * w + x] = 1.0;
            }
        }
        depth[..w].fill(0.1);
        let noise = DepthNoise {
            edge_dropout: 1.0,
            dropout: 0.0,
            ..DepthNoise::default()
        };
        let out = apply(&depth, w, h, &noise).unwrap();
        assert!(out[..w].iter().all(|v| v.is_nan()), "too near");
        // Both sides of the square's outline, 1 px wide each way: columns 28..=31 on row 50.
        for x in 28..=31 {
            assert!(out[50 * w + x].is_nan(), "x {x}");
        }
        assert!(out[50 * w + 27].is_finite() && out[50 * w + 32].is_finite());
        assert!(out[50 * w + 50].is_finite());
        let speckle = apply(
            &vec![1.0; w * h],
            w,
            h,
            &DepthNoise {
                dropout: 0.1,
                ..DepthNoise::default()
            },
        )
        .unwrap();
        let n_missing = speckle.iter().filter(|v| v.is_nan()).count();
        assert!((800..1200).contains(&n_missing), "{n_missing} of 10000");
    }

    #[test]
    fn bad_input_is_named_and_16uc1_round_trips() {
        assert!(matches!(
            apply(&[1.0; 5], 2, 3, &DepthNoise::default()),
            Err(DepthError::SizeMismatch {
                field: "depth_m",
                ..
            })
        ));
        assert!(matches!(
            apply(&[], 0, 0, &DepthNoise::default()),
            Err(DepthError::EmptyImage { .. })
        ));
        let bad = DepthNoise {
            dropout: f64::NAN,
            ..DepthNoise::default()
        };
        assert!(matches!(
            apply(&[1.0; 4], 2, 2, &bad),
            Err(DepthError::BadParam {
                field: "dropout",
                ..
            })
        ));
        let mm = to_mm_u16(&[1.2344, f32::NAN, 0.0, 0.5]);
        assert_eq!(mm, [1234, 0, 0, 500]);
        let back = from_mm_u16(&mm);
        assert!((back[0] - 1.234).abs() < 1e-6 && back[1].is_nan() && back[3] == 0.5);
    }
}
