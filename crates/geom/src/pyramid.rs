//! The stacked multi-level batch (SPEC §2.1, §2.3) and neighbour-limit calibration (SPEC §2.4).
//! Level 0 is the input as given; level l ≥ 1 subsamples level l−1 with voxel v₀·2^l, per cloud.
//! Per level: `neighbors` (radius r_l, limit_l), `subsampling` (level l+1 → l, r_l, limit_l) and
//! `upsampling` (level l → l+1, 2·r_l, limit_{l+1}).

use crate::grid::{grid_subsample_stacked, VoxelOrder};
use crate::neighbors::{radius_search, NeighborMatrix};
use std::time::Instant;

/// Geometry of the pyramid; radii and voxels double per level, computed in f64 like the reference.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PyramidConfig {
    pub num_stages: usize,
    /// v₀: the input resolution (the input must already be voxelized at it).
    pub init_voxel_size: f64,
    /// r₀ = base_radius · v₀.
    pub init_radius: f64,
    /// Per-level neighbour limits (0 = unlimited).
    pub neighbor_limits: Vec<usize>,
    pub voxel_order: VoxelOrder,
}

impl PyramidConfig {
    /// The 3DMatch configuration with the released limits [38, 36, 36, 38].
    pub fn threedmatch() -> Self {
        PyramidConfig {
            num_stages: 4,
            init_voxel_size: 0.025,
            init_radius: 2.5 * 0.025,
            neighbor_limits: vec![38, 36, 36, 38],
            voxel_order: VoxelOrder::Reference,
        }
    }

    pub fn voxel_size(&self, level: usize) -> f64 {
        self.init_voxel_size * (1u64 << level) as f64
    }

    pub fn radius(&self, level: usize) -> f64 {
        self.init_radius * (1u64 << level) as f64
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PyramidError {
    #[error("the {cloud} cloud is empty")]
    EmptyInput { cloud: &'static str },
    #[error(
        "the {cloud} cloud has no points at pyramid level {level} (voxel {voxel} m): it is too small \
         for this configuration; use a configuration with fewer stages or a smaller voxel size"
    )]
    EmptyLevel { cloud: &'static str, level: usize, voxel: f64 },
    #[error("{num_stages} stages need {num_stages} neighbour limits, {found} given")]
    Limits { num_stages: usize, found: usize },
}

/// The collated batch of one pair; ref first, src second at every level.
#[derive(Debug, Clone, PartialEq)]
pub struct Pyramid {
    /// (N_l, 3) stacked points per level.
    pub points: Vec<Vec<[f32; 3]>>,
    /// [N_ref_l, N_src_l] per level.
    pub lengths: Vec<[usize; 2]>,
    pub neighbors: Vec<NeighborMatrix>,
    /// S−1 matrices: level l+1 queries, level l supports.
    pub subsampling: Vec<NeighborMatrix>,
    /// S−1 matrices: level l queries, level l+1 supports (only column 0 is used).
    pub upsampling: Vec<NeighborMatrix>,
    /// Per-point inputs of level 0 computed ahead, e.g. by a training data thread while the model
    /// runs: (channels, row-major values). None: the model computes its inputs itself.
    pub inputs: Option<(usize, Vec<f32>)>,
    /// SGNet's salient superpoints of the top level (ref, src), computed ahead like `inputs`,
    /// with the ISS settings they were computed under. None: the model computes them itself.
    pub salient: Option<(crate::iss::IssConfig, [crate::iss::Augmented; 2])>,
}

/// Wall times of the pyramid's steps (seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StepTimes {
    pub subsample_s: f64,
    pub neighbors_s: f64,
    pub subsampling_s: f64,
    pub upsampling_s: f64,
}

impl StepTimes {
    pub fn total(&self) -> f64 {
        self.subsample_s + self.neighbors_s + self.subsampling_s + self.upsampling_s
    }
}

/// Stacked points and [N_ref, N_src] of every level.
type Levels = (Vec<Vec<[f32; 3]>>, Vec<[usize; 2]>);

fn levels(ref_: &[[f32; 3]], src: &[[f32; 3]], cfg: &PyramidConfig) -> Result<Levels, PyramidError> {
    if ref_.is_empty() {
        return Err(PyramidError::EmptyInput { cloud: "ref" });
    }
    if src.is_empty() {
        return Err(PyramidError::EmptyInput { cloud: "src" });
    }
    let mut points = vec![[ref_, src].concat()];
    let mut lengths = vec![[ref_.len(), src.len()]];
    for l in 1..cfg.num_stages {
        let v = cfg.voxel_size(l);
        let prev = &lengths[l - 1];
        let (p, n) = grid_subsample_stacked(&points[l - 1], &[prev[0], prev[1]], v as f32, cfg.voxel_order);
        for (c, name) in [(0, "ref"), (1, "src")] {
            if n[c] == 0 {
                return Err(PyramidError::EmptyLevel { cloud: name, level: l, voxel: v });
            }
        }
        points.push(p);
        lengths.push([n[0], n[1]]);
    }
    Ok((points, lengths))
}

/// Builds the pyramid of a pair, with the time of each step.
pub fn build_pyramid(
    ref_: &[[f32; 3]],
    src: &[[f32; 3]],
    cfg: &PyramidConfig,
) -> Result<(Pyramid, StepTimes), PyramidError> {
    if cfg.neighbor_limits.len() != cfg.num_stages {
        return Err(PyramidError::Limits { num_stages: cfg.num_stages, found: cfg.neighbor_limits.len() });
    }
    let mut times = StepTimes::default();
    let t = Instant::now();
    let (points, lengths) = levels(ref_, src, cfg)?;
    times.subsample_s = t.elapsed().as_secs_f64();
    let s = cfg.num_stages;
    let (mut neighbors, mut subsampling, mut upsampling) = (Vec::new(), Vec::new(), Vec::new());
    for l in 0..s {
        let r = cfg.radius(l);
        let ll = &lengths[l];
        let t = Instant::now();
        neighbors.push(radius_search(&points[l], ll, &points[l], ll, r as f32, cfg.neighbor_limits[l]));
        times.neighbors_s += t.elapsed().as_secs_f64();
        if l + 1 < s {
            let lu = &lengths[l + 1];
            let t = Instant::now();
            subsampling.push(radius_search(&points[l + 1], lu, &points[l], ll, r as f32, cfg.neighbor_limits[l]));
            times.subsampling_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            upsampling.push(radius_search(
                &points[l],
                ll,
                &points[l + 1],
                lu,
                (r * 2.0) as f32,
                cfg.neighbor_limits[l + 1],
            ));
            times.upsampling_s += t.elapsed().as_secs_f64();
        }
    }
    Ok((Pyramid { points, lengths, neighbors, subsampling, upsampling, inputs: None, salient: None }, times))
}

/// hist_n of the calibration: ceil(4/3·π·(r₀/v₀ + 1)³) (180 for 3DMatch, 607 for KITTI).
pub fn calibration_hist_size(init_voxel_size: f64, init_radius: f64) -> usize {
    (4.0 / 3.0 * std::f64::consts::PI * (init_radius / init_voxel_size + 1.0).powi(3)).ceil() as usize
}

/// `calibrate_neighbors_stack_mode` (SPEC §2.4): histograms of per-row neighbour counts over the
/// pairs in order, until every level holds more than `sample_threshold` (2,000) rows; the limit is
/// the smallest count whose CDF reaches `keep_ratio` (0.8). Pairs are (ref, src), already augmented.
pub fn calibrate_neighbor_limits<I>(
    pairs: I,
    cfg: &PyramidConfig,
    keep_ratio: f64,
    sample_threshold: usize,
) -> Result<Vec<usize>, PyramidError>
where
    I: IntoIterator<Item = (Vec<[f32; 3]>, Vec<[f32; 3]>)>,
{
    let hist_n = calibration_hist_size(cfg.init_voxel_size, cfg.init_radius);
    let s = cfg.num_stages;
    let mut hist = vec![vec![0u64; hist_n]; s];
    for (ref_, src) in pairs {
        let (points, lengths) = levels(&ref_, &src, cfg)?;
        for l in 0..s {
            let m = radius_search(&points[l], &lengths[l], &points[l], &lengths[l], cfg.radius(l) as f32, hist_n);
            for i in 0..m.rows {
                let c = m.count(i);
                if c < hist_n {
                    hist[l][c] += 1;
                }
            }
        }
        if hist.iter().all(|h| h.iter().sum::<u64>() > sample_threshold as u64) {
            break;
        }
    }
    Ok(hist
        .iter()
        .map(|h| {
            let total: u64 = h.iter().sum();
            let mut cum = 0u64;
            h.iter()
                .filter(|&&c| {
                    cum += c;
                    (cum as f64) < keep_ratio * total as f64
                })
                .count()
        })
        .collect())
}
