//! Class-agnostic tabletop segmentation from an RGB-D frame: one mask per thing standing on the
//! dominant support plane (a table, or the floor), whatever it is. The pipeline of PCL's
//! tabletop segmentation and Tiago's `tabletop_segmentation`:
//!
//! 1. back-project the depth image to points in the base frame ([`super::geometry`]);
//! 2. RANSAC the dominant plane whose normal is within `max_plane_tilt_rad` of the base's up
//!    axis (seeded), refined by least squares on its inliers;
//! 3. keep the points above it within a height band and outside the robot's own footprint (the
//!    simplest self-filter: the arm's base column is in view of any camera over its table),
//!    cluster them by Euclidean distance on a
//!    subsampled grid, drop tiny clusters, those that reach above `max_object_height_m` (an
//!    arm, a person, a shelf: not something on the table) and those whose lowest point is higher
//!    than `max_bottom_height_m` (nothing holds them up: a gripper above the table);
//! 4. give every valid full-resolution pixel above the plane to the nearest cluster;
//! 5. refine on the RGB image: grow each mask into neighbouring pixels with no usable depth (holes
//!    at edges, the bottom few mm of an object that sit in the plane's band) whose colour is
//!    like the mask's pixel beside them and unlike the plane's, close it morphologically and fill
//!    the holes it encloses (the inside of a bowl lies near the plane).
//!
//! Limits: things stacked or touching within `cluster_tolerance_m` are one segment, and a flat
//! thing (a sheet of paper, a stain) is part of the plane.

use std::collections::{HashMap, VecDeque};

use nalgebra::{Isometry3, Matrix3, Point3, SymmetricEigen, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};

use super::depth_noise::dilate;
use super::geometry::{
    DepthError, Intrinsics, base_up, check_extrinsics, check_image, is_valid_depth,
};
use super::{BoxPx, Mask};
use crate::stimulus::scene::{RawObject, RawScene};

/// The segmentation's parameters; the defaults suit a table or floor seen from 0.5–3 m.
#[derive(Debug, Clone, PartialEq)]
pub struct TabletopParams {
    /// Every this many pixels in x and y are clustered (the masks are at full resolution).
    pub stride_px: usize,
    /// Every this many pixels in x and y are the plane's RANSAC candidates.
    pub ransac_stride_px: usize,
    pub ransac_iterations: usize,
    /// A point within this of a plane is its inlier, m.
    pub plane_tolerance_m: f64,
    /// The support plane's normal is within this of the base's up axis, rad.
    pub max_plane_tilt_rad: f64,
    /// Points higher above the plane than this and up to `max_height_m` are clustered, m. Above
    /// the plane's noise (3σ of the depth noise at 1.5 m is 12 mm).
    pub min_height_m: f64,
    pub max_height_m: f64,
    /// Points within this horizontal distance of the base frame's origin are the robot's own
    /// body, m (0: no self-filter). The Franka's base column is 0.11 m in radius.
    pub robot_footprint_radius_m: f64,
    /// A cluster reaching higher than this is dropped (it continues above the band), m.
    pub max_object_height_m: f64,
    /// A cluster whose lowest point is higher than this is dropped (it floats: a gripper, an
    /// arm's link), m. Above `min_height_m` by enough for an object whose foot is hidden behind
    /// another.
    pub max_bottom_height_m: f64,
    /// Points nearer than this are in one cluster, m.
    pub cluster_tolerance_m: f64,
    /// Clusters of fewer (subsampled) points are dropped.
    pub min_cluster_points: usize,
    /// A full-resolution pixel farther than this from every cluster's points is in none, m.
    pub assign_radius_m: f64,
    /// Two pixels' colours are alike within this Euclidean distance in 8-bit RGB.
    pub color_tolerance: f64,
    /// Rings of pixels each mask may grow into pixels without usable depth.
    pub fill_iterations: usize,
    /// Radius of the morphological close, px (0: none).
    pub close_radius_px: usize,
    /// Masks smaller than this are dropped, px.
    pub min_area_px: usize,
    /// Seeds RANSAC.
    pub seed: u64,
}

impl Default for TabletopParams {
    fn default() -> Self {
        Self {
            stride_px: 2,
            ransac_stride_px: 4,
            ransac_iterations: 200,
            plane_tolerance_m: 0.01,
            max_plane_tilt_rad: 15f64.to_radians(),
            min_height_m: 0.012,
            max_height_m: 0.6,
            robot_footprint_radius_m: 0.15,
            max_object_height_m: 0.45,
            max_bottom_height_m: 0.08,
            cluster_tolerance_m: 0.015,
            min_cluster_points: 25,
            assign_radius_m: 0.02,
            color_tolerance: 40.0,
            fill_iterations: 8,
            close_radius_px: 1,
            min_area_px: 60,
            seed: 0,
        }
    }
}

impl TabletopParams {
    fn validate(&self) -> Result<(), DepthError> {
        let positive = |field: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(DepthError::BadParam {
                    field,
                    value,
                    expected: "finite and > 0",
                })
            }
        };
        positive("stride_px", self.stride_px as f64)?;
        positive("ransac_stride_px", self.ransac_stride_px as f64)?;
        positive("ransac_iterations", self.ransac_iterations as f64)?;
        positive("plane_tolerance_m", self.plane_tolerance_m)?;
        positive("max_plane_tilt_rad", self.max_plane_tilt_rad)?;
        positive("min_height_m", self.min_height_m)?;
        positive("cluster_tolerance_m", self.cluster_tolerance_m)?;
        positive("assign_radius_m", self.assign_radius_m)?;
        positive("color_tolerance", self.color_tolerance)?;
        if !(self.robot_footprint_radius_m.is_finite() && self.robot_footprint_radius_m >= 0.0) {
            return Err(DepthError::BadParam {
                field: "robot_footprint_radius_m",
                value: self.robot_footprint_radius_m,
                expected: "finite and >= 0",
            });
        }
        let above = |field: &'static str, value: f64, floor: f64, expected: &'static str| {
            if value.is_finite() && value > floor {
                Ok(())
            } else {
                Err(DepthError::BadParam {
                    field,
                    value,
                    expected,
                })
            }
        };
        above(
            "max_height_m",
            self.max_height_m,
            self.min_height_m,
            "> min_height_m",
        )?;
        above(
            "max_object_height_m",
            self.max_object_height_m,
            self.min_height_m,
            "> min_height_m",
        )?;
        above(
            "max_bottom_height_m",
            self.max_bottom_height_m,
            self.min_height_m,
            "> min_height_m",
        )
    }
}

/// The support plane found: `normal · p + offset_m = 0` in the base frame, the normal up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupportPlane {
    pub normal: Vector3<f64>,
    pub offset_m: f64,
    /// RANSAC candidates within `plane_tolerance_m` of it.
    pub n_inliers: usize,
}

impl SupportPlane {
    /// Signed height of `p_m` above the plane, m.
    pub fn height_m(&self, p_m: &Point3<f64>) -> f64 {
        self.normal.dot(&p_m.coords) + self.offset_m
    }
}

/// One thing on the support plane.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Its pixels at the image's full resolution.
    pub mask: Mask,
    /// The box around the mask (pixel edges, as [`BoxPx`] has them).
    pub bbox_px: BoxPx,
    /// Mean of the base-frame points of its pixels with depth, m: the centroid of the visible
    /// surface (nearer the camera than the object's own centre).
    pub centroid_base_m: Point3<f64>,
    /// Its highest and lowest points above the support plane, m.
    pub top_height_m: f64,
    pub bottom_height_m: f64,
    /// Subsampled points its cluster had.
    pub n_points: usize,
}

impl Segment {
    /// The segment as a participant-page scene object.
    pub fn to_raw_object(&self, object_id: &str, label: &str) -> RawObject {
        RawObject {
            object_id: object_id.to_owned(),
            label: label.to_owned(),
            inside: self.mask.inside.clone(),
        }
    }
}

/// The frame and its segments as a participant-page scene: objects `segment_1`, `segment_2`...
/// labelled "object" (the segmentation knows no classes), in the order given.
pub fn to_raw_scene(rgb: &[u8], width_px: u32, height_px: u32, segments: &[Segment]) -> RawScene {
    RawScene {
        width_px,
        height_px,
        rgb: rgb.to_vec(),
        objects: segments
            .iter()
            .enumerate()
            .map(|(i, s)| s.to_raw_object(&format!("segment_{}", i + 1), "object"))
            .collect(),
    }
}

/// What [`segment_tabletop_with_plane`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Tabletop {
    pub plane: SupportPlane,
    /// Largest first.
    pub segments: Vec<Segment>,
}

/// The things standing on the dominant support plane of an RGB-D frame, largest first.
///
/// `rgb` is `width_px * height_px * 3` bytes row-major, `depth_m` `width_px * height_px` depths
/// along the optical axis (m, NaN or 0 missing), `camera_to_base` the optical frame (x right,
/// y down, z forward) in the robot's base frame, whose z is up.
#[allow(clippy::too_many_arguments)] // a ROS RGB-D frame's parts, as they come
pub fn segment_tabletop(
    rgb: &[u8],
    depth_m: &[f32],
    width_px: usize,
    height_px: usize,
    intrinsics: &Intrinsics,
    camera_to_base: &Isometry3<f64>,
    params: &TabletopParams,
) -> Result<Vec<Segment>, DepthError> {
    segment_tabletop_with_plane(
        rgb,
        depth_m,
        width_px,
        height_px,
        intrinsics,
        camera_to_base,
        params,
    )
    .map(|t| t.segments)
}

/// [`segment_tabletop`], and the support plane it found.
#[allow(clippy::too_many_arguments)]
pub fn segment_tabletop_with_plane(
    rgb: &[u8],
    depth_m: &[f32],
    width_px: usize,
    height_px: usize,
    intrinsics: &Intrinsics,
    camera_to_base: &Isometry3<f64>,
    params: &TabletopParams,
) -> Result<Tabletop, DepthError> {
    check_image(Some(rgb), depth_m, width_px, height_px)?;
    intrinsics.validate()?;
    check_extrinsics(camera_to_base)?;
    params.validate()?;
    let (w, h) = (width_px, height_px);

    // 1. Every pixel with depth as a base-frame point.
    let points: Vec<Option<Point3<f64>>> = depth_m
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            is_valid_depth(z).then(|| {
                let (u, v) = ((i % w) as f64, (i / w) as f64);
                camera_to_base * intrinsics.deproject(u, v, f64::from(z))
            })
        })
        .collect();

    // 2. The support plane.
    let candidates: Vec<Point3<f64>> = grid(w, h, params.ransac_stride_px)
        .filter_map(|i| points[i])
        .collect();
    let plane = fit_plane(&candidates, params)?;
    tracing::debug!(
        "support plane n = {:.3?}, offset {:.3} m, {} of {} inliers",
        plane.normal.as_slice(),
        plane.offset_m,
        plane.n_inliers,
        candidates.len()
    );

    // 3. Points above it, clustered.
    let footprint2 = params.robot_footprint_radius_m.powi(2);
    let in_band = |p: &Point3<f64>| {
        let z = plane.height_m(p);
        z > params.min_height_m && z <= params.max_height_m && p.x * p.x + p.y * p.y >= footprint2
    };
    let sampled: Vec<(usize, Point3<f64>)> = grid(w, h, params.stride_px)
        .filter_map(|i| points[i].filter(&in_band).map(|p| (i, p)))
        .collect();
    let sampled_points: Vec<Point3<f64>> = sampled.iter().map(|(_, p)| *p).collect();
    let cell_m = params.cluster_tolerance_m.max(params.assign_radius_m);
    let index = Grid::new(&sampled_points, cell_m);
    let labels = index.clusters(&sampled_points, params.cluster_tolerance_m);
    let n_clusters = labels.iter().copied().max().map_or(0, |m| m + 1);
    let mut size = vec![0usize; n_clusters];
    let mut top_m = vec![f64::MIN; n_clusters];
    let mut bottom_m = vec![f64::MAX; n_clusters];
    for (p, &l) in sampled_points.iter().zip(&labels) {
        size[l] += 1;
        top_m[l] = top_m[l].max(plane.height_m(p));
        bottom_m[l] = bottom_m[l].min(plane.height_m(p));
    }
    let kept: Vec<bool> = (0..n_clusters)
        .map(|l| {
            size[l] >= params.min_cluster_points
                && top_m[l] <= params.max_object_height_m
                && bottom_m[l] <= params.max_bottom_height_m
        })
        .collect();

    // 4. Each full-resolution pixel above the plane to the nearest kept cluster.
    const NONE: u32 = u32::MAX;
    let mut owner = vec![NONE; w * h];
    let radius2 = params.assign_radius_m.powi(2);
    for (i, p) in points.iter().enumerate() {
        let Some(p) = p.filter(&in_band) else {
            continue;
        };
        if let Some(j) = index.nearest(&sampled_points, &p, radius2, |j| kept[labels[j]]) {
            owner[i] = labels[j] as u32;
        }
    }

    // 5. RGB refinement. A pixel "without usable depth" is one with none, or one in the plane's
    // band (between its inliers and `min_height_m`): neither table nor object by depth alone.
    let unusable: Vec<bool> = points
        .iter()
        .map(|p| p.is_none_or(|p| plane.height_m(&p) <= params.min_height_m))
        .collect();
    let plane_rgb = mean_rgb(
        rgb,
        points.iter().enumerate().filter_map(|(i, p)| {
            p.filter(|p| plane.height_m(p).abs() <= params.plane_tolerance_m)
                .map(|_| i)
        }),
    );
    grow_by_colour(&mut owner, rgb, &unusable, plane_rgb, w, h, params);

    let mut segments = Vec::new();
    for label in (0..n_clusters).filter(|&l| kept[l]) {
        let mut inside: Vec<bool> = owner.iter().map(|&o| o == label as u32).collect();
        let free: Vec<bool> = owner.iter().map(|&o| o == NONE).collect();
        close(&mut inside, &free, w, h, params.close_radius_px);
        fill_enclosed(&mut inside, &free, w, h);
        let area = inside.iter().filter(|&&v| v).count();
        if area < params.min_area_px {
            continue;
        }
        // Later segments cannot take what this one filled.
        for (o, &v) in owner.iter_mut().zip(&inside) {
            if v && *o == NONE {
                *o = label as u32;
            }
        }
        let (mut sum, mut n) = (Vector3::zeros(), 0usize);
        let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
        for (i, _) in inside.iter().enumerate().filter(|(_, v)| **v) {
            let (x, y) = (i % w, i / w);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
            if let Some(p) = points[i].filter(&in_band) {
                sum += p.coords;
                n += 1;
            }
        }
        if n == 0 {
            continue;
        }
        segments.push(Segment {
            mask: Mask {
                width_px: w as u32,
                height_px: h as u32,
                inside,
            },
            bbox_px: BoxPx {
                x_min_px: x0 as f32,
                y_min_px: y0 as f32,
                x_max_px: x1 as f32,
                y_max_px: y1 as f32,
            },
            centroid_base_m: Point3::from(sum / n as f64),
            top_height_m: top_m[label],
            bottom_height_m: bottom_m[label],
            n_points: size[label],
        });
    }
    segments.sort_by_key(|s| std::cmp::Reverse(s.mask.area_px()));
    tracing::debug!("{} clusters, {} segments kept", n_clusters, segments.len());
    Ok(Tabletop { plane, segments })
}

/// Row-major indices of every `stride`-th pixel in x and y.
fn grid(w: usize, h: usize, stride: usize) -> impl Iterator<Item = usize> {
    (0..h)
        .step_by(stride)
        .flat_map(move |y| (0..w).step_by(stride).map(move |x| y * w + x))
}

/// RANSAC over planes through three candidates, the normal within the tilt of up; the best
/// refined by least squares (the normal is the covariance's smallest eigenvector) on its inliers.
fn fit_plane(points: &[Point3<f64>], params: &TabletopParams) -> Result<SupportPlane, DepthError> {
    // Fewer inliers than this is no support plane (a few stray points are not a table).
    let min_inliers = 50.max(points.len() / 20);
    let no_plane = || DepthError::NoSupportPlane {
        n_points: points.len(),
        n_iterations: params.ransac_iterations,
        max_tilt_deg: params.max_plane_tilt_rad.to_degrees(),
        min_inliers,
    };
    if points.len() < 3 {
        return Err(no_plane());
    }
    let up = base_up();
    let cos_tilt = params.max_plane_tilt_rad.cos();
    let tol = params.plane_tolerance_m;
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let mut pick = || (rng.next_u64() % points.len() as u64) as usize;
    let mut best: Option<(Vector3<f64>, f64, usize)> = None;
    for _ in 0..params.ransac_iterations {
        let (a, b, c) = (points[pick()], points[pick()], points[pick()]);
        let Some(mut n) = (b - a).cross(&(c - a)).try_normalize(1e-12) else {
            continue;
        };
        if n.dot(&up) < 0.0 {
            n = -n;
        }
        if n.dot(&up) < cos_tilt {
            continue;
        }
        let d = -n.dot(&a.coords);
        let count = points
            .iter()
            .filter(|p| (n.dot(&p.coords) + d).abs() <= tol)
            .count();
        if best.is_none_or(|(_, _, c)| count > c) {
            best = Some((n, d, count));
        }
    }
    let Some((n, d, count)) = best.filter(|b| b.2 >= min_inliers) else {
        return Err(no_plane());
    };
    let inliers: Vec<&Point3<f64>> = points
        .iter()
        .filter(|p| (n.dot(&p.coords) + d).abs() <= tol)
        .collect();
    let mean = inliers.iter().map(|p| p.coords).sum::<Vector3<f64>>() / inliers.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in &inliers {
        let e = p.coords - mean;
        cov += e * e.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let k = eig.eigenvalues.imin();
    let mut refined: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
    if refined.dot(&up) < 0.0 {
        refined = -refined;
    }
    // Keep RANSAC's plane if the refinement is degenerate or leaves the allowed tilt.
    let (normal, offset_m) = match refined.try_normalize(1e-12) {
        Some(r) if r.dot(&up) >= cos_tilt => (r, -r.dot(&mean)),
        _ => (n, d),
    };
    Ok(SupportPlane {
        normal,
        offset_m,
        n_inliers: count,
    })
}

/// A hash grid over points with cells `cell_m` wide: radius searches look at the 27 cells
/// around a point. Written here rather than taken from a k-d tree crate: for radius queries no
/// larger than a cell it is exact, O(1) per query, and some forty lines.
struct Grid {
    cell_m: f64,
    cells: HashMap<[i64; 3], Vec<usize>>,
}

impl Grid {
    fn new(points: &[Point3<f64>], cell_m: f64) -> Grid {
        let mut cells: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(p, cell_m)).or_default().push(i);
        }
        Grid { cell_m, cells }
    }

    fn key(p: &Point3<f64>, cell_m: f64) -> [i64; 3] {
        [p.x, p.y, p.z].map(|v| (v / cell_m).floor() as i64)
    }

    fn around<'a>(&'a self, p: &Point3<f64>) -> impl Iterator<Item = usize> + 'a {
        let [kx, ky, kz] = Self::key(p, self.cell_m);
        (-1..=1)
            .flat_map(move |dx| (-1..=1).flat_map(move |dy| (-1..=1).map(move |dz| (dx, dy, dz))))
            .filter_map(move |(dx, dy, dz)| self.cells.get(&[kx + dx, ky + dy, kz + dz]))
            .flatten()
            .copied()
    }

    /// Connected components of "nearer than `tolerance_m`" (≤ the cell): a label per point,
    /// labels 0.. in order of first point.
    fn clusters(&self, points: &[Point3<f64>], tolerance_m: f64) -> Vec<usize> {
        const UNSEEN: usize = usize::MAX;
        let tol2 = tolerance_m.powi(2);
        let mut label = vec![UNSEEN; points.len()];
        let mut next = 0;
        let mut queue = VecDeque::new();
        for start in 0..points.len() {
            if label[start] != UNSEEN {
                continue;
            }
            label[start] = next;
            queue.push_back(start);
            while let Some(i) = queue.pop_front() {
                for j in self.around(&points[i]) {
                    if label[j] == UNSEEN && (points[j] - points[i]).norm_squared() <= tol2 {
                        label[j] = next;
                        queue.push_back(j);
                    }
                }
            }
            next += 1;
        }
        label
    }

    /// The nearest point within `sqrt(radius2)` (≤ the cell) that `keep` accepts.
    fn nearest(
        &self,
        points: &[Point3<f64>],
        p: &Point3<f64>,
        radius2: f64,
        keep: impl Fn(usize) -> bool,
    ) -> Option<usize> {
        self.around(p)
            .filter(|&j| keep(j))
            .map(|j| (j, (points[j] - p).norm_squared()))
            .filter(|&(_, d2)| d2 <= radius2)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(j, _)| j)
    }
}

fn mean_rgb(rgb: &[u8], pixels: impl Iterator<Item = usize>) -> Option<[f64; 3]> {
    let (mut sum, mut n) = ([0.0; 3], 0usize);
    for i in pixels {
        for (c, s) in sum.iter_mut().enumerate() {
            *s += f64::from(rgb[3 * i + c]);
        }
        n += 1;
    }
    (n > 0).then(|| sum.map(|s| s / n as f64))
}

fn rgb_dist(rgb: &[u8], i: usize, c: [f64; 3]) -> f64 {
    (0..3)
        .map(|k| (f64::from(rgb[3 * i + k]) - c[k]).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Grow every mask, a ring at a time, into free pixels without usable depth whose colour is
/// within the tolerance of a neighbouring mask pixel's and nearer to it than to the plane's.
fn grow_by_colour(
    owner: &mut [u32],
    rgb: &[u8],
    unusable: &[bool],
    plane_rgb: Option<[f64; 3]>,
    w: usize,
    h: usize,
    params: &TabletopParams,
) {
    for _ in 0..params.fill_iterations {
        let before = owner.to_vec();
        let mut changed = false;
        for i in 0..w * h {
            if before[i] != u32::MAX || !unusable[i] {
                continue;
            }
            let (x, y) = (i % w, i / w);
            let neighbours = [
                (x > 0).then(|| i - 1),
                (x + 1 < w).then(|| i + 1),
                (y > 0).then(|| i - w),
                (y + 1 < h).then(|| i + w),
            ];
            let best = neighbours
                .into_iter()
                .flatten()
                .filter(|&j| before[j] != u32::MAX)
                .map(|j| {
                    let c = [0, 1, 2].map(|k| f64::from(rgb[3 * j + k]));
                    (j, rgb_dist(rgb, i, c))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((j, d)) = best {
                let like_plane = plane_rgb.is_some_and(|p| rgb_dist(rgb, i, p) <= d);
                if d <= params.color_tolerance && !like_plane {
                    owner[i] = before[j];
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
}

/// Morphological close (dilate, then erode) of `inside`, adding only `free` pixels.
fn close(inside: &mut [bool], free: &[bool], w: usize, h: usize, radius_px: usize) {
    if radius_px == 0 {
        return;
    }
    let grown = dilate(inside, w, h, radius_px);
    // Erode = not dilate(not grown); the image's border counts as outside.
    let outside: Vec<bool> = grown.iter().map(|&v| !v).collect();
    let eroded = dilate(&outside, w, h, radius_px);
    for i in 0..w * h {
        let border = {
            let (x, y) = (i % w, i / w);
            x < radius_px || y < radius_px || x + radius_px >= w || y + radius_px >= h
        };
        if !inside[i] && free[i] && !eroded[i] && !border {
            inside[i] = true;
        }
    }
}

/// Free pixels inside the mask's box that the box's border cannot reach through non-mask pixels
/// are holes in it: fill them.
fn fill_enclosed(inside: &mut [bool], free: &[bool], w: usize, h: usize) {
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
    for (i, _) in inside.iter().enumerate().filter(|(_, v)| **v) {
        let (x, y) = (i % w, i / w);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    if x0 > x1 {
        return;
    }
    // The box grown by one (clipped): its border ring seeds the flood of the outside.
    let (x0, y0, x1, y1) = (
        x0.saturating_sub(1),
        y0.saturating_sub(1),
        (x1 + 1).min(w - 1),
        (y1 + 1).min(h - 1),
    );
    let bw = x1 - x0 + 1;
    let at = |x: usize, y: usize| (y - y0) * bw + (x - x0);
    let mut reached = vec![false; bw * (y1 - y0 + 1)];
    let mut queue = VecDeque::new();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let on_border = x == x0 || x == x1 || y == y0 || y == y1;
            if on_border && !inside[y * w + x] {
                reached[at(x, y)] = true;
                queue.push_back((x, y));
            }
        }
    }
    while let Some((x, y)) = queue.pop_front() {
        let steps = [
            (x > x0).then(|| (x - 1, y)),
            (x < x1).then(|| (x + 1, y)),
            (y > y0).then(|| (x, y - 1)),
            (y < y1).then(|| (x, y + 1)),
        ];
        for (nx, ny) in steps.into_iter().flatten() {
            if !reached[at(nx, ny)] && !inside[ny * w + nx] {
                reached[at(nx, ny)] = true;
                queue.push_back((nx, ny));
            }
        }
    }
    for y in y0..=y1 {
        for x in x0..=x1 {
            let i = y * w + x;
            if !inside[i] && !reached[at(x, y)] && free[i] {
                inside[i] = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    const W: usize = 160;
    const H: usize = 120;

    fn intrinsics() -> Intrinsics {
        Intrinsics {
            fx_px: 150.0,
            fy_px: 150.0,
            cx_px: (W as f64 - 1.0) / 2.0,
            cy_px: (H as f64 - 1.0) / 2.0,
        }
    }

    /// A camera 1 m above the base's origin looking straight down.
    fn looking_down() -> Isometry3<f64> {
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), down)
    }

    /// A table at z = 0 with two boxes 5 cm tall, drawn by hand: depth 1 m on the table, 0.95 m
    /// on the boxes (looking straight down, a box's top is all one sees of it).
    fn frame() -> (Vec<u8>, Vec<f32>, Vec<bool>, Vec<bool>) {
        let mut rgb = vec![0u8; W * H * 3];
        let mut depth = vec![1.0f32; W * H];
        let (mut a, mut b) = (vec![false; W * H], vec![false; W * H]);
        for y in 0..H {
            for x in 0..W {
                let i = y * W + x;
                let colour = if (20..50).contains(&x) && (30..70).contains(&y) {
                    a[i] = true;
                    depth[i] = 0.95;
                    [200, 30, 30]
                } else if (90..130).contains(&x) && (50..80).contains(&y) {
                    b[i] = true;
                    depth[i] = 0.95;
                    [30, 30, 200]
                } else {
                    [150, 120, 80]
                };
                rgb[3 * i..3 * i + 3].copy_from_slice(&colour);
            }
        }
        (rgb, depth, a, b)
    }

    /// No self-filter: the hand-drawn boxes are near the base frame's origin.
    fn params() -> TabletopParams {
        TabletopParams {
            robot_footprint_radius_m: 0.0,
            ..TabletopParams::default()
        }
    }

    fn iou(a: &[bool], b: &[bool]) -> f64 {
        let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
        let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
        inter as f64 / union.max(1) as f64
    }

    #[test]
    fn two_boxes_on_a_table_are_two_segments() {
        let (rgb, mut depth, a, b) = frame();
        // Holes along box a's left edge and in its middle: colour fills them back.
        for y in 30..70 {
            depth[y * W + 20] = f32::NAN;
            depth[y * W + 35] = 0.0;
        }
        let t = segment_tabletop_with_plane(
            &rgb,
            &depth,
            W,
            H,
            &intrinsics(),
            &looking_down(),
            &params(),
        )
        .unwrap();
        assert!(t.plane.normal.z > 0.999 && t.plane.offset_m.abs() < 1e-6);
        assert_eq!(t.segments.len(), 2);
        let (big, small) = (&t.segments[0], &t.segments[1]);
        // Box a is 30×40 = 1200 px, b 40×30 = 1200 px: either order; match by colour side.
        let (sa, sb) = if big.bbox_px.x_min_px < small.bbox_px.x_min_px {
            (big, small)
        } else {
            (small, big)
        };
        assert!(
            iou(&sa.mask.inside, &a) > 0.99,
            "{}",
            iou(&sa.mask.inside, &a)
        );
        assert!(iou(&sb.mask.inside, &b) > 0.99);
        assert_eq!((sa.bbox_px.x_min_px, sa.bbox_px.x_max_px), (20.0, 50.0));
        // The centroid is of the pixels with depth: columns 21..50 but 35 (mean u 35), rows
        // 30..70 (v 49.5); z = 0.05.
        let c = sa.centroid_base_m;
        let expected = looking_down() * intrinsics().deproject(35.0, 49.5, 0.95);
        assert!((c - expected).norm() < 1e-5, "{c} vs {expected}");
        assert!((sa.top_height_m - 0.05).abs() < 1e-6);
        let scene = to_raw_scene(&rgb, W as u32, H as u32, &t.segments);
        assert_eq!(scene.objects[1].object_id, "segment_2");
        assert_eq!(scene.objects[0].inside, t.segments[0].mask.inside);
    }

    #[test]
    fn a_floating_thing_is_not_on_the_table() {
        let (rgb, mut depth, _, b) = frame();
        // Box a's top 30 cm above the table with nothing under it (a gripper, seen from above).
        for d in depth.iter_mut().filter(|d| **d < 1.0) {
            *d = 0.7;
        }
        for (i, d) in depth.iter_mut().enumerate() {
            if b[i] {
                *d = 0.95;
            }
        }
        let segments = segment_tabletop(
            &rgb,
            &depth,
            W,
            H,
            &intrinsics(),
            &looking_down(),
            &params(),
        )
        .unwrap();
        assert_eq!(segments.len(), 1);
        assert!(iou(&segments[0].mask.inside, &b) > 0.99);
        assert!((segments[0].bottom_height_m - 0.05).abs() < 1e-6);
    }

    #[test]
    fn bad_input_is_an_error_naming_the_field() {
        let (rgb, depth, _, _) = frame();
        let p = params();
        let run = |rgb: &[u8], depth: &[f32], k: &Intrinsics, pose: &Isometry3<f64>, p| {
            segment_tabletop(rgb, depth, W, H, k, pose, p)
        };
        let k = intrinsics();
        let pose = looking_down();
        assert!(matches!(
            run(&rgb[3..], &depth, &k, &pose, &p),
            Err(DepthError::SizeMismatch { field: "rgb", .. })
        ));
        assert!(matches!(
            run(&rgb, &depth[..10], &k, &pose, &p),
            Err(DepthError::SizeMismatch {
                field: "depth_m",
                ..
            })
        ));
        let nan_k = Intrinsics {
            cx_px: f64::NAN,
            ..k
        };
        assert!(matches!(
            run(&rgb, &depth, &nan_k, &pose, &p),
            Err(DepthError::BadIntrinsics { field: "cx_px", .. })
        ));
        let bad = TabletopParams {
            stride_px: 0,
            ..p.clone()
        };
        assert!(matches!(
            run(&rgb, &depth, &k, &pose, &bad),
            Err(DepthError::BadParam {
                field: "stride_px",
                ..
            })
        ));
        // All NaN, and a wall seen face on (no plane with the right normal): no support plane.
        let nan = vec![f32::NAN; W * H];
        assert!(matches!(
            run(&rgb, &nan, &k, &pose, &p),
            Err(DepthError::NoSupportPlane { n_points: 0, .. })
        ));
        let facing_wall = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2),
        );
        assert!(matches!(
            run(&rgb, &vec![1.0; W * H], &k, &facing_wall, &p),
            Err(DepthError::NoSupportPlane { .. })
        ));
        assert!(matches!(
            segment_tabletop(&[], &[], 0, 0, &k, &pose, &p),
            Err(DepthError::EmptyImage { .. })
        ));
    }
}
