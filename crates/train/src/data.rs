//! Training data (SPEC §13, §1.1–1.2): pairs folders and the sources a run draws from
//! ([`PairSource`]), GeoTransformer's point limit and augmentation, and the per-step randomness
//! that makes worker threads and resumed runs draw what an uninterrupted run draws.

use crate::trainer::TrainError;
use nalgebra::{Matrix3, Rotation3, Vector3};
use sgnet_geom::Rigid;
use sgnet_model::config::ModelConfig;
use std::path::Path;

/// One training pair: ref (target), src, and T mapping src into ref.
#[derive(Debug, Clone)]
pub struct Sample {
    pub name: String,
    pub ref_points: Vec<[f32; 3]>,
    pub src_points: Vec<[f32; 3]>,
    pub transform: Rigid,
}

/// Reads a pairs folder (the layout of shared/data/pairs).
pub fn load_pair(dir: &Path) -> Result<Sample, TrainError> {
    let pick = |names: &[&str]| names.iter().map(|n| dir.join(n)).find(|p| p.exists());
    let (Some(r), Some(s), Some(g)) =
        (pick(&["ref.npy", "tgt_xyz.ply"]), pick(&["src.npy", "src_xyz.ply"]), pick(&["gt.txt"]))
    else {
        return Err(TrainError::NotAPair(dir.to_path_buf()));
    };
    Ok(Sample {
        name: dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        ref_points: sgnet_io::read_point_cloud(r)?.points,
        src_points: sgnet_io::read_point_cloud(s)?.points,
        transform: Rigid::from_rows(&sgnet_io::read_transform(g)?),
    })
}

/// Every pairs folder at or below `root`, sorted.
pub fn find_pairs(root: &Path) -> Result<Vec<Sample>, TrainError> {
    let mut dirs = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        if d.join("gt.txt").exists() {
            dirs.push(d);
            continue;
        }
        if let Ok(rd) = std::fs::read_dir(&d) {
            for e in rd.flatten() {
                if e.path().is_dir() {
                    stack.push(e.path());
                }
            }
        }
    }
    dirs.sort();
    if dirs.is_empty() {
        return Err(TrainError::NoData(root.to_path_buf()));
    }
    dirs.iter().map(|d| load_pair(d)).collect()
}

/// splitmix64: the run's only source of randomness (seeded, so a run is reproducible).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Training augmentation (GeoTransformer's datasets, SPEC §1.1 / §1.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Augment {
    None,
    /// 3DMatch: Euler rotation, then uniform noise ±noise/2 per coordinate.
    Indoor {
        noise: f64,
        /// Largest rotation in radians; ≥ π is the reference's Euler sampling (any orientation),
        /// less a random axis with an angle in [0, max] (a curriculum for small models).
        rotation: f64,
    },
    /// KITTI: noise first, rotation, scale s ~ U[lo, hi] of both clouds, shifts U[−shift, shift]³.
    Outdoor {
        noise: f64,
        scale: (f64, f64),
        shift: f64,
        rotation: f64,
    },
}

impl Augment {
    pub fn indoor() -> Self {
        Augment::Indoor { noise: 0.005, rotation: std::f64::consts::PI }
    }
    pub fn outdoor() -> Self {
        Augment::Outdoor { noise: 0.01, scale: (0.8, 1.2), shift: 2.0, rotation: std::f64::consts::PI }
    }
    /// The dataset's rule for a model configuration: outdoor for LiDAR-scale inputs (v₀ ≥ 0.1 m).
    pub fn for_config(cfg: &ModelConfig) -> Self {
        if cfg.backbone.init_voxel_size >= 0.1 {
            Self::outdoor()
        } else {
            Self::indoor()
        }
    }
    /// The same augmentation with rotations up to `max` radians.
    pub fn with_rotation(self, max: f64) -> Self {
        match self {
            Augment::None => Augment::None,
            Augment::Indoor { noise, .. } => Augment::Indoor { noise, rotation: max },
            Augment::Outdoor { noise, scale, shift, .. } => Augment::Outdoor { noise, scale, shift, rotation: max },
        }
    }
}

fn jitter(pts: &mut [[f32; 3]], rng: &mut Rng, noise: f64) {
    for p in pts.iter_mut() {
        for v in p.iter_mut() {
            *v += ((rng.uniform() - 0.5) * noise) as f32;
        }
    }
}

/// Euler rotation A = Rx(c)·Ry(b)·Rz(a), angles in [0, 2π), applied to ref or src with probability
/// ½ each, pose updated (SPEC §1.1).
fn rotate(out: &mut Sample, rng: &mut Rng, max: f64) {
    let tau = std::f64::consts::TAU;
    let r =
        |axis: Vector3<f64>, ang: f64| *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), ang).matrix();
    let rot: Matrix3<f64> = if max >= std::f64::consts::PI {
        let (a, b, c) = (rng.uniform() * tau, rng.uniform() * tau, rng.uniform() * tau);
        r(Vector3::x(), c) * r(Vector3::y(), b) * r(Vector3::z(), a)
    } else {
        // a uniform axis (normalised Gaussian) and an angle in [0, max]
        let mut g = || (-2.0 * rng.uniform().max(1e-300).ln()).sqrt() * (tau * rng.uniform()).cos();
        let axis = Vector3::new(g(), g(), g());
        let angle = rng.uniform() * max;
        if axis.norm() < 1e-9 {
            Matrix3::identity()
        } else {
            r(axis, angle)
        }
    };
    let rot_t = Rigid::new(rot, Vector3::zeros());
    if rng.uniform() > 0.5 {
        out.ref_points = rot_t.apply_all(&out.ref_points);
        out.transform = Rigid::new(rot * out.transform.rotation, rot * out.transform.translation);
    } else {
        out.src_points = rot_t.apply_all(&out.src_points);
        out.transform = Rigid::new(out.transform.rotation * rot.transpose(), out.transform.translation);
    }
}

/// Applies the augmentation to a copy of the sample.
pub fn augment(s: &Sample, rng: &mut Rng, aug: Augment) -> Sample {
    let mut out = s.clone();
    match aug {
        Augment::None => {}
        Augment::Indoor { noise, rotation } => {
            rotate(&mut out, rng, rotation);
            jitter(&mut out.ref_points, rng, noise);
            jitter(&mut out.src_points, rng, noise);
        }
        Augment::Outdoor { noise, scale, shift, rotation } => {
            jitter(&mut out.ref_points, rng, noise);
            jitter(&mut out.src_points, rng, noise);
            rotate(&mut out, rng, rotation);
            let k = scale.0 + (scale.1 - scale.0) * rng.uniform();
            let mut shift3 = || Vector3::from_fn(|_, _| (rng.uniform() * 2.0 - 1.0) * shift);
            let (a_ref, a_src) = (shift3(), shift3());
            let move_all = |pts: &mut [[f32; 3]], a: &Vector3<f64>| {
                for p in pts.iter_mut() {
                    for d in 0..3 {
                        p[d] = (p[d] as f64 * k + a[d]) as f32;
                    }
                }
            };
            move_all(&mut out.ref_points, &a_ref);
            move_all(&mut out.src_points, &a_src);
            // ref' = k·ref + a_ref, src' = k·src + a_src, ref = R·src + t ⇒ t' = k·t + a_ref − R·a_src
            let r = out.transform.rotation;
            out.transform = Rigid::new(r, out.transform.translation * k + a_ref - r * a_src);
        }
    }
    out
}

/// Training pairs, read when needed (a benchmark's 20,642 pairs do not fit in memory).
pub trait PairSource: Sync {
    /// Pairs per epoch.
    fn len(&self) -> usize;
    fn get(&self, i: usize) -> Result<Sample, TrainError>;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The item drawn at a global step: the epoch's order by default; generators override it to
    /// draw a new pair every step.
    fn item_of_step(&self, iter: usize) -> usize {
        iter % self.len()
    }
}

impl PairSource for [Sample] {
    fn len(&self) -> usize {
        <[Sample]>::len(self)
    }
    fn get(&self, i: usize) -> Result<Sample, TrainError> {
        Ok(self[i].clone())
    }
}

impl PairSource for Vec<Sample> {
    fn len(&self) -> usize {
        self.as_slice().len()
    }
    fn get(&self, i: usize) -> Result<Sample, TrainError> {
        Ok(self[i].clone())
    }
}

impl PairSource for crate::datasets::Dataset {
    fn len(&self) -> usize {
        self.pairs.len()
    }
    fn get(&self, i: usize) -> Result<Sample, TrainError> {
        self.load(i)
    }
}

/// GeoTransformer's training point limit: a random subset of 30,000 points per cloud.
pub const POINT_LIMIT: usize = 30000;

pub(crate) fn limit_points(points: &mut Vec<[f32; 3]>, rng: &mut Rng) {
    if points.len() <= POINT_LIMIT {
        return;
    }
    for i in 0..POINT_LIMIT {
        let j = i + (rng.next_u64() % (points.len() - i) as u64) as usize;
        points.swap(i, j);
    }
    points.truncate(POINT_LIMIT);
}

/// Per-step randomness derived from (seed, step), so worker threads and resumed runs draw exactly
/// what an uninterrupted run draws.
pub fn step_rng(seed: u64, iter: usize) -> Rng {
    let mut r = Rng(seed);
    let base = r.next_u64();
    let mut r = Rng(base ^ (iter as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
    r.next_u64();
    r
}

/// Several sources in turn: source j takes `weights[j]` steps of every round of Σ weights (all
/// ones: step n draws from source n mod k), each at its own step count, so every source keeps its
/// reproducible per-step stream.
pub struct Mixed {
    pub sources: Vec<Box<dyn PairSource>>,
    /// Steps per round of each source; empty means one each.
    pub weights: Vec<usize>,
    pub epoch_len: usize,
}

impl Mixed {
    /// The source of global step `i` and that source's own step count.
    fn route(&self, i: usize) -> (usize, usize) {
        let w: Vec<usize> = (0..self.sources.len()).map(|j| self.weights.get(j).copied().unwrap_or(1).max(1)).collect();
        let round: usize = w.iter().sum();
        let (r, mut pos) = (i / round, i % round);
        for (j, &wj) in w.iter().enumerate() {
            if pos < wj {
                return (j, r * wj + pos);
            }
            pos -= wj;
        }
        unreachable!("pos < round")
    }
}

impl PairSource for Mixed {
    fn len(&self) -> usize {
        self.epoch_len.max(1)
    }
    fn get(&self, i: usize) -> Result<Sample, TrainError> {
        let (j, n) = self.route(i);
        let s = &self.sources[j];
        s.get(s.item_of_step(n))
    }
    fn item_of_step(&self, iter: usize) -> usize {
        iter
    }
}

/// Pairs of another source brought to the size the model trains at: both clouds voxelized at the
/// input voxel v₀ (the self-pairs' views are), then cut down to at most `max_superpoints` per
/// cloud, a new cut every step: a ball around a random target point and the same ball in the
/// source's frame (the ground truth maps one onto the other), shrunk until both clouds fit. Whole
/// dense scans (e.g. `sgnet pseudo-pairs` folders) then cost a step what a self-pair does. A pair
/// whose cut keeps too few points is used whole (voxelized).
pub struct Cropped {
    pub inner: Box<dyn PairSource>,
    /// The model's input voxel v₀.
    pub voxel: f32,
    /// The model's superpoint voxel (the size the limit counts in).
    pub superpoint_voxel: f32,
    pub max_superpoints: usize,
    pub seed: u64,
}

/// Fewer points than this in either cut: the pair is used whole.
const MIN_CROP_POINTS: usize = 64;

impl Cropped {
    fn cut(&self, mut s: Sample, step: usize) -> Sample {
        if self.voxel > 0.0 {
            s.ref_points = sgnet_geom::grid_subsample(&s.ref_points, self.voxel, sgnet_geom::VoxelOrder::Sorted);
            s.src_points = sgnet_geom::grid_subsample(&s.src_points, self.voxel, sgnet_geom::VoxelOrder::Sorted);
        }
        let fits = |p: &[[f32; 3]]| {
            sgnet_geom::grid_subsample(p, self.superpoint_voxel, sgnet_geom::VoxelOrder::Sorted).len()
                <= self.max_superpoints
        };
        if s.ref_points.is_empty() || (fits(&s.ref_points) && fits(&s.src_points)) {
            return s;
        }
        let mut rng = step_rng(self.seed ^ 0xC809, step);
        let c = Vector3::from(s.ref_points[(rng.next_u64() % s.ref_points.len() as u64) as usize]).cast::<f64>();
        // the centre in the source's frame: p_ref = R·p_src + t
        let c_src = s.transform.inverse().apply(&[c.x as f32, c.y as f32, c.z as f32]);
        let c_src = Vector3::from(c_src).cast::<f64>();
        let (lo, hi) = sgnet_geom::stats::bounds(&s.ref_points).unwrap_or(([0.0; 3], [0.0; 3]));
        let mut radius = 0.4 * (0..3).map(|k| (hi[k] - lo[k]) as f64).fold(0.0, f64::max);
        let ball = |pts: &[[f32; 3]], c: &Vector3<f64>, r: f64| -> Vec<[f32; 3]> {
            pts.iter().filter(|p| (Vector3::from(**p).cast::<f64>() - c).norm() < r).copied().collect()
        };
        for _ in 0..8 {
            let (a, b) = (ball(&s.ref_points, &c, radius), ball(&s.src_points, &c_src, radius));
            if a.len() < MIN_CROP_POINTS || b.len() < MIN_CROP_POINTS {
                break;
            }
            if fits(&a) && fits(&b) {
                return Sample { name: format!("{}_cut{step}", s.name), ref_points: a, src_points: b, ..s };
            }
            radius *= 0.85;
        }
        s
    }
}

impl PairSource for Cropped {
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn get(&self, step: usize) -> Result<Sample, TrainError> {
        Ok(self.cut(self.inner.get(self.inner.item_of_step(step))?, step))
    }
    /// A new cut every step: the step itself is the item.
    fn item_of_step(&self, iter: usize) -> usize {
        iter
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// After augmentation the pose still maps src onto ref, up to the per-point noise.
    #[test]
    fn augmentations_keep_the_ground_truth() {
        let mut rng = Rng(11);
        let src: Vec<[f32; 3]> = (0..200)
            .map(|_| [rng.uniform() as f32 * 10.0, rng.uniform() as f32 * 10.0, rng.uniform() as f32])
            .collect();
        let t = Rigid::new(*Rotation3::from_euler_angles(0.1, -0.2, 0.7).matrix(), Vector3::new(3.0, -1.0, 0.5));
        let s = Sample { name: "x".into(), ref_points: t.apply_all(&src), src_points: src, transform: t };
        for (aug, tol) in [
            (Augment::None, 1e-5),
            (Augment::indoor(), 0.005 * 3f64.sqrt()),
            (Augment::indoor().with_rotation(0.5), 0.005 * 3f64.sqrt()),
            (Augment::outdoor(), 1.2 * 0.01 * 3f64.sqrt()),
        ] {
            for k in 0..8 {
                let a = augment(&s, &mut Rng(k), aug);
                let moved = a.transform.apply_all(&a.src_points);
                let err = moved
                    .iter()
                    .zip(&a.ref_points)
                    .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
                    .fold(0f32, f32::max) as f64;
                assert!(err <= tol + 1e-4, "{aug:?}: {err}");
                if aug != Augment::None {
                    assert!(a.ref_points != s.ref_points || a.src_points != s.src_points);
                }
                if let Augment::Indoor { rotation, .. } = aug {
                    // the applied rotation: T'·T⁻¹ on one side or T⁻¹·T' on the other
                    let d1 = a.transform.rotation * t.rotation.transpose();
                    let d2 = t.rotation.transpose() * a.transform.rotation;
                    let ang = |m: Matrix3<f64>| ((m.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
                    if rotation < 3.0 {
                        assert!(ang(d1).min(ang(d2)) <= rotation + 1e-6, "{aug:?}: {}", ang(d1).min(ang(d2)));
                    }
                }
            }
        }
    }

    #[test]
    fn step_rng_depends_on_seed_and_step_only() {
        assert_eq!(step_rng(5, 10).next_u64(), step_rng(5, 10).next_u64());
        assert_ne!(step_rng(5, 10).next_u64(), step_rng(5, 11).next_u64());
        assert_ne!(step_rng(5, 10).next_u64(), step_rng(6, 10).next_u64());
    }

    #[test]
    fn weighted_mix_routes_each_source_its_own_consecutive_steps() {
        let none = || Box::new(Vec::<Sample>::new()) as Box<dyn crate::trainer::PairSource>;
        let even = Mixed { sources: vec![none(), none()], weights: vec![], epoch_len: 10 };
        let routes: Vec<_> = (0..4).map(|i| even.route(i)).collect();
        assert_eq!(routes, [(0, 0), (1, 0), (0, 1), (1, 1)], "no weights: alternate as before");
        let mix = Mixed { sources: vec![none(), none()], weights: vec![3, 1], epoch_len: 10 };
        let routes: Vec<_> = (0..9).map(|i| mix.route(i)).collect();
        assert_eq!(routes, [(0, 0), (0, 1), (0, 2), (1, 0), (0, 3), (0, 4), (0, 5), (1, 1), (0, 6)]);
    }

    #[test]
    fn cropped_pairs_fit_keep_their_ground_truth_and_change_every_step() {
        use crate::synth::{overlap, synth_pair, SceneKind};
        let mut rng = Rng(21);
        let pair = synth_pair(SceneKind::Indoor, &mut rng, 0.5, 0.95).expect("a synthetic pair");
        let count = |p: &[[f32; 3]]| sgnet_geom::grid_subsample(p, 0.2, sgnet_geom::VoxelOrder::Sorted).len();
        let whole = count(&pair.ref_points).max(count(&pair.src_points));
        let max = whole / 3;
        let c = Cropped {
            inner: Box::new(vec![pair.clone()]),
            voxel: 0.0,
            superpoint_voxel: 0.2,
            max_superpoints: max,
            seed: 4,
        };
        let (a, b) = (c.get(c.item_of_step(0)).unwrap(), c.get(c.item_of_step(1)).unwrap());
        for s in [&a, &b] {
            assert!(count(&s.ref_points) <= max && count(&s.src_points) <= max, "{whole} → at most {max}");
            assert!(s.ref_points.len() >= MIN_CROP_POINTS && s.ref_points.len() < pair.ref_points.len());
            // the ground truth still aligns the cuts
            let at_gt = overlap(&s.src_points, &s.ref_points, &s.transform, 0.05);
            assert!(at_gt > 0.3, "overlap at GT {at_gt}");
        }
        assert_ne!(a.ref_points, b.ref_points, "a new cut every step");
        assert_eq!(c.get(1).unwrap().ref_points, b.ref_points, "the cut of a step is reproducible");
        // a pair that already fits is used whole
        let roomy = |voxel: f32| Cropped {
            inner: Box::new(vec![pair.clone()]),
            voxel,
            superpoint_voxel: 0.2,
            max_superpoints: whole,
            seed: 4,
        };
        assert_eq!(roomy(0.0).get(0).unwrap().ref_points, pair.ref_points);
        // with v₀ the clouds are voxelized first
        let grid = sgnet_geom::grid_subsample(&pair.ref_points, 0.05, sgnet_geom::VoxelOrder::Sorted);
        assert!(grid.len() < pair.ref_points.len());
        assert_eq!(roomy(0.05).get(0).unwrap().ref_points, grid);
    }
}
