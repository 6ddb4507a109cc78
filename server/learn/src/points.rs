//! One-shot skill-parameter prediction (paper NOIR, App. 7.2): the person chose a 2-D point on
//! one image (where to grasp, pour, push); on a new image of the same step, find the
//! corresponding point.
//!
//! Both images become spatial feature maps ([`FeatureMap`]: a grid of cells, one feature vector
//! each) from a frozen vision backbone ([`OnnxFeatureMaps`], any ONNX model's intermediate
//! tensor). [`PointPredictor::remember`] keeps the `window × window` feature vectors around the
//! training point's cell; [`PointPredictor::predict`] slides that window over the new map,
//! scores each cell by the mean cosine similarity of the window's cells to the cells under
//! them, and maps the best cell back to its centre in the new image's pixels (optionally refined
//! to sub-cell precision by a parabola through the neighbouring scores).
//!
//! Units: points are in the image's pixels, `[x_px, y_px]` from its top-left corner, continuous
//! (pixel `(i, j)` covers `[i, i + 1) × [j, j + 1)`); a map's cell `(col, row)` covers the same
//! fraction of the image as it does of the grid, whatever the backbone's input size (the image
//! is stretched to it).

use std::path::PathBuf;

use noir_onnx::image::resize_to_planar;
use noir_onnx::{RgbImage, graph};
use ort::session::Session;
use ort::value::Tensor;

use crate::LearnError;
use crate::config::{MapLayout, PointsConfig};
use crate::encoder::{existing_model, load_session, model_name};

fn map_error<T>(problem: String) -> Result<T, LearnError> {
    Err(LearnError::PointMap { problem })
}

/// A spatial feature map of one image: `height_cells × width_cells` cells, each a unit-length
/// feature vector of `dim` values (a zero vector stays zero), and the size of the image it was
/// computed from.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMap {
    width_cells: usize,
    height_cells: usize,
    dim: usize,
    /// Row-major cells, `dim` values each.
    cells: Vec<f32>,
    image_width_px: u32,
    image_height_px: u32,
}

impl FeatureMap {
    /// A map from `(dim, height_cells, width_cells)` channel-major values (an NCHW output
    /// without its batch), for an image of `image_width_px × image_height_px`.
    pub fn from_chw(
        chw: &[f32],
        dim: usize,
        height_cells: usize,
        width_cells: usize,
        image_width_px: u32,
        image_height_px: u32,
    ) -> Result<Self, LearnError> {
        let n_cells = height_cells * width_cells;
        if chw.len() != dim * n_cells || n_cells == 0 || dim == 0 {
            return map_error(format!(
                "{} values do not make a {dim} × {height_cells} × {width_cells} map",
                chw.len()
            ));
        }
        let mut cells = vec![0.0f32; chw.len()];
        for (c, plane) in chw.chunks_exact(n_cells).enumerate() {
            for (i, &v) in plane.iter().enumerate() {
                cells[i * dim + c] = v;
            }
        }
        Self::from_cells(
            cells,
            dim,
            height_cells,
            width_cells,
            image_width_px,
            image_height_px,
        )
    }

    /// A map from row-major cells of `dim` values each (channels last: a ViT's patch tokens).
    pub fn from_cells(
        mut cells: Vec<f32>,
        dim: usize,
        height_cells: usize,
        width_cells: usize,
        image_width_px: u32,
        image_height_px: u32,
    ) -> Result<Self, LearnError> {
        if cells.len() != dim * height_cells * width_cells || cells.is_empty() {
            return map_error(format!(
                "{} values do not make {height_cells} × {width_cells} cells of {dim}",
                cells.len()
            ));
        }
        if image_width_px == 0 || image_height_px == 0 {
            return map_error(format!(
                "an image of {image_width_px}×{image_height_px} pixels"
            ));
        }
        if let Some(i) = cells.iter().position(|v| !v.is_finite()) {
            return map_error(format!("value {i} is {}", cells[i]));
        }
        for cell in cells.chunks_exact_mut(dim) {
            let norm = cell.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm > 0.0 {
                cell.iter_mut().for_each(|v| *v /= norm);
            }
        }
        Ok(Self {
            width_cells,
            height_cells,
            dim,
            cells,
            image_width_px,
            image_height_px,
        })
    }

    /// The raw-pixel map of `image` on a `width_cells × height_cells` grid (the pixel-similarity
    /// baseline): each cell's vector is its part of the image resized to
    /// `patch_px × patch_px` RGB values, centred on mid-grey (so cosine compares patterns, not
    /// overall brightness).
    pub fn from_rgb(
        image: &RgbImage,
        width_cells: usize,
        height_cells: usize,
        patch_px: usize,
    ) -> Result<Self, LearnError> {
        let (w, h) = (width_cells * patch_px, height_cells * patch_px);
        let planar = resize_to_planar(image, w, h, 1.0, -127.5);
        let dim = 3 * patch_px * patch_px;
        let mut cells = vec![0.0f32; width_cells * height_cells * dim];
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let cell = (y / patch_px) * width_cells + x / patch_px;
                    let k = (c * patch_px + y % patch_px) * patch_px + x % patch_px;
                    cells[cell * dim + k] = planar[(c * h + y) * w + x];
                }
            }
        }
        Self::from_cells(
            cells,
            dim,
            height_cells,
            width_cells,
            image.width_px(),
            image.height_px(),
        )
    }

    pub fn width_cells(&self) -> usize {
        self.width_cells
    }

    pub fn height_cells(&self) -> usize {
        self.height_cells
    }

    /// Values per cell.
    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn image_width_px(&self) -> u32 {
        self.image_width_px
    }

    pub fn image_height_px(&self) -> u32 {
        self.image_height_px
    }

    /// The unit-length vector of cell `(col, row)`.
    pub fn cell(&self, col: usize, row: usize) -> &[f32] {
        let i = (row * self.width_cells + col) * self.dim;
        &self.cells[i..i + self.dim]
    }

    /// The cell holding `point_px` (`[x_px, y_px]`); a point outside the image is an error.
    pub fn cell_of(&self, point_px: [f64; 2]) -> Result<(usize, usize), LearnError> {
        let (w, h) = (
            f64::from(self.image_width_px),
            f64::from(self.image_height_px),
        );
        let [x, y] = point_px;
        if !(x >= 0.0 && x < w && y >= 0.0 && y < h) {
            return map_error(format!(
                "the point ({x:.1}, {y:.1}) px is outside the {w}×{h} image"
            ));
        }
        let col = ((x / w * self.width_cells as f64) as usize).min(self.width_cells - 1);
        let row = ((y / h * self.height_cells as f64) as usize).min(self.height_cells - 1);
        Ok((col, row))
    }

    /// The centre of cell `(col, row)` in image pixels; fractional cells give points between
    /// centres.
    pub fn centre_px(&self, col: f64, row: f64) -> [f64; 2] {
        [
            (col + 0.5) * f64::from(self.image_width_px) / self.width_cells as f64,
            (row + 0.5) * f64::from(self.image_height_px) / self.height_cells as f64,
        ]
    }
}

/// Where the remembered point is on a new image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointPrediction {
    /// `[x_px, y_px]` in the new image.
    pub point_px: [f64; 2],
    /// The best cell, `(col, row)`.
    pub cell: (usize, usize),
    /// Its score: the window's mean cosine similarity, in [-1, 1].
    pub score: f32,
}

/// One remembered (feature map, point): the window of feature vectors around the point, to be
/// found on new maps of the same backbone.
#[derive(Debug, Clone, PartialEq)]
pub struct PointPredictor {
    /// The window's cells: offset from the centre `(d_col, d_row)` and unit vector; cells that
    /// fell outside the training map are left out.
    window: Vec<((isize, isize), Vec<f32>)>,
    /// The window's side, cells (odd).
    window_cells: usize,
    dim: usize,
    refine: bool,
    remembered_px: [f64; 2],
}

impl PointPredictor {
    /// Remember `point_px` on `map`: the `window_cells × window_cells` (odd) cells around its
    /// cell. `refine`: sub-cell refinement of predictions.
    pub fn remember(
        map: &FeatureMap,
        point_px: [f64; 2],
        window_cells: usize,
        refine: bool,
    ) -> Result<Self, LearnError> {
        if window_cells.is_multiple_of(2) {
            return map_error(format!("a window of {window_cells} cells is not odd"));
        }
        let (col, row) = map.cell_of(point_px)?;
        let r = (window_cells / 2) as isize;
        let mut window = Vec::with_capacity(window_cells * window_cells);
        for d_row in -r..=r {
            for d_col in -r..=r {
                let (c, w) = (col as isize + d_col, row as isize + d_row);
                if c >= 0
                    && w >= 0
                    && (c as usize) < map.width_cells
                    && (w as usize) < map.height_cells
                {
                    window.push(((d_col, d_row), map.cell(c as usize, w as usize).to_vec()));
                }
            }
        }
        Ok(Self {
            window,
            window_cells,
            dim: map.dim,
            refine,
            remembered_px: point_px,
        })
    }

    /// The point it was given, in the training image's pixels.
    pub fn remembered_px(&self) -> [f64; 2] {
        self.remembered_px
    }

    /// Each cell's score on `map`, row-major: the mean over the window's cells of their cosine
    /// similarity to the cells under them when the window is centred there (a window cell off
    /// the map counts 0).
    pub fn scores(&self, map: &FeatureMap) -> Result<Vec<f32>, LearnError> {
        if map.dim != self.dim {
            return map_error(format!(
                "the map has {} values a cell, the remembered one {}",
                map.dim, self.dim
            ));
        }
        let (w, h) = (map.width_cells as isize, map.height_cells as isize);
        let n = self.window.len().max(1) as f32;
        let mut out = Vec::with_capacity(map.width_cells * map.height_cells);
        for row in 0..h {
            for col in 0..w {
                let mut sum = 0.0f32;
                for ((d_col, d_row), v) in &self.window {
                    let (c, r) = (col + d_col, row + d_row);
                    if c >= 0 && r >= 0 && c < w && r < h {
                        let cell = map.cell(c as usize, r as usize);
                        sum += cell.iter().zip(v).map(|(a, b)| a * b).sum::<f32>();
                    }
                }
                out.push(sum / n);
            }
        }
        Ok(out)
    }

    /// The remembered point on `map` (the best-scoring cell, the first in row-major order on a
    /// tie; see the module docs).
    pub fn predict(&self, map: &FeatureMap) -> Result<PointPrediction, LearnError> {
        let scores = self.scores(map)?;
        let (best, score) =
            scores
                .iter()
                .copied()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |(bi, bs), (i, s)| {
                    if s > bs { (i, s) } else { (bi, bs) }
                });
        let (col, row) = (best % map.width_cells, best / map.width_cells);
        let (mut fc, mut fr) = (col as f64, row as f64);
        if self.refine {
            let at = |c: usize, r: usize| f64::from(scores[r * map.width_cells + c]);
            if col > 0 && col + 1 < map.width_cells {
                fc += parabola_peak(at(col - 1, row), at(col, row), at(col + 1, row));
            }
            if row > 0 && row + 1 < map.height_cells {
                fr += parabola_peak(at(col, row - 1), at(col, row), at(col, row + 1));
            }
        }
        Ok(PointPrediction {
            point_px: map.centre_px(fc, fr),
            cell: (col, row),
            score,
        })
    }

    /// The window's side, cells.
    pub fn window_cells(&self) -> usize {
        self.window_cells
    }
}

/// The offset in [-0.5, 0.5] of the peak of the parabola through `(-1, a)`, `(0, b)`, `(1, c)`
/// (0 when they are not a peak).
fn parabola_peak(a: f64, b: f64, c: f64) -> f64 {
    let curvature = a - 2.0 * b + c;
    if curvature >= 0.0 {
        return 0.0;
    }
    (0.5 * (a - c) / curvature).clamp(-0.5, 0.5)
}

/// A frozen ONNX backbone's spatial feature map ([`PointsConfig`]): the configured tensor is
/// added to the graph's outputs in memory (`noir_onnx::graph`), and the model is loaded from
/// those bytes.
#[derive(Debug)]
pub struct OnnxFeatureMaps {
    session: Session,
    name: String,
    model_path: PathBuf,
    input_name: String,
    config: PointsConfig,
}

impl OnnxFeatureMaps {
    /// Find ONNX Runtime, read the model, expose `config.output` and load it.
    pub fn open(config: &PointsConfig) -> Result<Self, LearnError> {
        config.validate()?;
        let model_path = existing_model(config.model_path(), "learn.points.model")?;
        let bytes = std::fs::read(&model_path).map_err(|e| LearnError::ModelFile {
            path: model_path.clone(),
            problem: e.to_string(),
        })?;
        let edited = graph::add_outputs(&bytes, &[&config.output]).map_err(|source| {
            LearnError::ModelGraph {
                path: model_path.clone(),
                key: "learn.points.output",
                source,
            }
        })?;
        let session = load_session(
            &model_path,
            Some(&edited),
            config.onnxruntime.as_deref(),
            config.intra_threads,
        )?;
        let input_name = match (&config.input, session.inputs.as_slice()) {
            (Some(name), inputs) if inputs.iter().any(|i| &i.name == name) => name.clone(),
            (None, [only]) => only.name.clone(),
            (wanted, inputs) => {
                return Err(LearnError::ModelShape {
                    path: model_path,
                    what: "the inputs".into(),
                    got: inputs
                        .iter()
                        .map(|i| format!("`{}`", i.name))
                        .collect::<Vec<_>>()
                        .join(", "),
                    expected: match wanted {
                        Some(name) => format!("an input `{name}` (learn.points.input)"),
                        None => "one input, or learn.points.input naming one".into(),
                    },
                });
            }
        };
        Ok(Self {
            session,
            name: model_name(&model_path, &config.output),
            model_path,
            input_name,
            config: config.clone(),
        })
    }

    /// "efficientnet_lite0.onnx:add_92".
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The feature map of `image`.
    pub fn map(&mut self, image: &RgbImage) -> Result<FeatureMap, LearnError> {
        let c = &self.config;
        let (w, h) = (c.input_width_px, c.input_height_px);
        let mut planar = resize_to_planar(image, w, h, 1.0, 0.0);
        for ((values, mean), std) in planar.chunks_exact_mut(w * h).zip(c.mean).zip(c.std) {
            values.iter_mut().for_each(|v| *v = (*v - mean) / std);
        }
        let path = self.model_path.clone();
        let inference = |source| LearnError::Inference {
            path: path.clone(),
            source,
        };
        let tensor = Tensor::from_array(([1usize, 3, h, w], planar)).map_err(inference)?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(inference)?;
        let value = outputs
            .get(&c.output)
            .ok_or_else(|| LearnError::ModelShape {
                path: path.clone(),
                what: format!("output `{}`", c.output),
                got: "missing".into(),
                expected: "present".into(),
            })?;
        let (shape, data) = value.try_extract_tensor::<f32>().map_err(inference)?;
        let dims: Vec<i64> = shape.to_vec();
        let shape_error = |expected: String| LearnError::ModelShape {
            path: path.clone(),
            what: format!("output `{}` (learn.points.output)", c.output),
            got: format!("{dims:?}"),
            expected,
        };
        let (iw, ih) = (image.width_px(), image.height_px());
        match (c.layout, dims.as_slice()) {
            (MapLayout::Nchw, &[1, ch, mh, mw]) if ch > 0 && mh > 0 && mw > 0 => {
                FeatureMap::from_chw(data, ch as usize, mh as usize, mw as usize, iw, ih)
            }
            (MapLayout::Nchw, _) => Err(shape_error("[1, C, H, W] (layout = \"nchw\")".into())),
            (MapLayout::Tokens, &[1, n, ch]) => {
                let (gw, gh) = (w / c.patch_px, h / c.patch_px);
                let grid = gw * gh;
                let n = n as usize;
                if n < grid || ch <= 0 {
                    return Err(shape_error(format!(
                        "[1, N ≥ {grid}, C] (a {gw}×{gh} patch grid, layout = \"tokens\")"
                    )));
                }
                let ch = ch as usize;
                let cells = data[(n - grid) * ch..].to_vec();
                FeatureMap::from_cells(cells, ch, gh, gw, iw, ih)
            }
            (MapLayout::Tokens, _) => Err(shape_error("[1, N, C] (layout = \"tokens\")".into())),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // test code

    use super::*;

    /// A deterministic pseudo-random map (xorshift), `dim` values a cell.
    fn noise_map(w: usize, h: usize, dim: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..w * h * dim)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5
            })
            .collect()
    }

    /// The slow reference: the same score from raw (unnormalised) vectors, every cosine
    /// computed from scratch.
    fn oracle_best(
        train: &[f32],
        test: &[f32],
        w: usize,
        h: usize,
        dim: usize,
        at: (usize, usize),
    ) -> (usize, usize) {
        let cell = |m: &[f32], c: usize, r: usize| m[(r * w + c) * dim..][..dim].to_vec();
        let cos = |a: &[f32], b: &[f32]| {
            let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
            let na = a.iter().map(|x| x * x).sum::<f32>().sqrt();
            let nb = b.iter().map(|x| x * x).sum::<f32>().sqrt();
            dot / (na * nb)
        };
        let mut best = ((0, 0), f32::NEG_INFINITY);
        for r in 0..h as isize {
            for c in 0..w as isize {
                let (mut sum, mut n) = (0.0, 0);
                for dr in -1..=1isize {
                    for dc in -1..=1isize {
                        let (tc, tr) = (at.0 as isize + dc, at.1 as isize + dr);
                        if tc < 0 || tr < 0 || tc >= w as isize || tr >= h as isize {
                            continue;
                        }
                        n += 1;
                        let (qc, qr) = (c + dc, r + dr);
                        if qc >= 0 && qr >= 0 && qc < w as isize && qr < h as isize {
                            sum += cos(
                                &cell(train, tc as usize, tr as usize),
                                &cell(test, qc as usize, qr as usize),
                            );
                        }
                    }
                }
                let score = sum / n as f32;
                if score > best.1 {
                    best = ((c as usize, r as usize), score);
                }
            }
        }
        best.0
    }

    #[test]
    fn a_shifted_map_is_found_where_it_moved() {
        let (w, h, dim) = (14, 10, 8);
        let train = noise_map(w, h, dim, 1);
        // The test map: the training map moved 3 cells right and 2 down (noise elsewhere).
        let mut test = noise_map(w, h, dim, 2);
        for r in 0..h - 2 {
            for c in 0..w - 3 {
                let (src, dst) = ((r * w + c) * dim, ((r + 2) * w + c + 3) * dim);
                test[dst..dst + dim].copy_from_slice(&train[src..src + dim]);
            }
        }
        let train = FeatureMap::from_cells(train, dim, h, w, 280, 200).unwrap();
        let test = FeatureMap::from_cells(test, dim, h, w, 280, 200).unwrap();
        // Cell (4, 3) is 20 px wide and tall: its centre is (90, 70) px.
        let p = PointPredictor::remember(&train, [85.0, 61.0], 3, false).unwrap();
        let got = p.predict(&test).unwrap();
        assert_eq!(got.cell, (7, 5));
        assert_eq!(got.point_px, [150.0, 110.0]);
        assert!((got.score - 1.0).abs() < 1e-5, "{}", got.score);
        // Refined: the exact match is a sharp peak, so it stays within the cell.
        let p = PointPredictor::remember(&train, [85.0, 61.0], 3, true).unwrap();
        let refined = p.predict(&test).unwrap();
        assert!((refined.point_px[0] - 150.0).abs() <= 10.0);
        assert!((refined.point_px[1] - 110.0).abs() <= 10.0);
    }

    #[test]
    fn agrees_with_the_slow_reference() {
        let (w, h, dim) = (9, 7, 5);
        for seed in 0..20u64 {
            let train_raw = noise_map(w, h, dim, 100 + seed);
            let test_raw = noise_map(w, h, dim, 200 + seed);
            let at = ((seed as usize * 5) % w, (seed as usize * 3) % h);
            let train = FeatureMap::from_cells(train_raw.clone(), dim, h, w, 90, 70).unwrap();
            let test = FeatureMap::from_cells(test_raw.clone(), dim, h, w, 90, 70).unwrap();
            let p = PointPredictor::remember(
                &train,
                train.centre_px(at.0 as f64, at.1 as f64),
                3,
                false,
            )
            .unwrap();
            assert_eq!(
                p.predict(&test).unwrap().cell,
                oracle_best(&train_raw, &test_raw, w, h, dim, at),
                "seed {seed}"
            );
        }
    }

    #[test]
    fn layouts_cells_and_errors() {
        // CHW → cells: channel c of cell i is chw[c * n_cells + i].
        let chw = [1.0, 0.0, 0.0, 2.0, 3.0, 0.0, 0.0, 4.0];
        let m = FeatureMap::from_chw(&chw, 2, 2, 2, 20, 10).unwrap();
        assert_eq!(m.cell(0, 0), [1.0 / 10f32.sqrt(), 3.0 / 10f32.sqrt()]);
        assert_eq!(m.cell(1, 0), [0.0, 0.0]);
        assert_eq!(m.cell(1, 1), [2.0 / 20f32.sqrt(), 4.0 / 20f32.sqrt()]);
        assert_eq!(m.cell_of([19.9, 0.0]).unwrap(), (1, 0));
        assert_eq!(m.centre_px(1.0, 1.0), [15.0, 7.5]);
        let e = m.cell_of([20.0, 1.0]).unwrap_err().to_string();
        assert!(e.contains("outside the 20×10 image"), "{e}");
        assert!(FeatureMap::from_chw(&chw, 3, 2, 2, 20, 10).is_err());
        assert!(FeatureMap::from_chw(&[f32::NAN; 8], 2, 2, 2, 20, 10).is_err());
        let p = PointPredictor::remember(&m, [1.0, 1.0], 3, true).unwrap();
        let other = FeatureMap::from_chw(&[1.0; 12], 3, 2, 2, 20, 10).unwrap();
        assert!(
            p.predict(&other)
                .unwrap_err()
                .to_string()
                .contains("3 values a cell")
        );
        assert!(PointPredictor::remember(&m, [1.0, 1.0], 2, true).is_err());
        assert!((parabola_peak(0.0, 1.0, 0.0)).abs() < 1e-12);
        assert!((parabola_peak(0.5, 1.0, 0.0) - -1.0 / 6.0).abs() < 1e-12);
        assert_eq!(parabola_peak(1.0, 0.0, 1.0), 0.0);
    }

    #[test]
    fn the_pixel_map_finds_a_moved_square() {
        // A bright square on grey, moved 16 px right and 8 px down.
        let image = |x0: usize, y0: usize| {
            let (w, h) = (64usize, 48usize);
            let mut rgb = vec![100u8; w * h * 3];
            for y in y0..y0 + 8 {
                for x in x0..x0 + 8 {
                    rgb[(y * w + x) * 3..][..3].copy_from_slice(&[250, 20, 20]);
                }
            }
            RgbImage::new(w as u32, h as u32, rgb).unwrap()
        };
        let train = FeatureMap::from_rgb(&image(8, 8), 8, 6, 4).unwrap();
        let test = FeatureMap::from_rgb(&image(24, 16), 8, 6, 4).unwrap();
        let p = PointPredictor::remember(&train, [12.0, 12.0], 3, false).unwrap();
        assert_eq!(p.predict(&test).unwrap().point_px, [28.0, 20.0]);
    }
}
