//! Self-pairs of real scans (issue 12): two overlapping crops of one scan at the model's scale,
//! each re-voxelized on its own grid offset with its own noise, one of them moved; a new pair every
//! step, reproducible from (seed, step).

use crate::trainer::{Rng, Sample};
use nalgebra::{Rotation3, Unit, Vector3};
use sgnet_geom::{grid_subsample, Rigid, VoxelOrder};

/// Self-pairs: two overlapping crops of one real scan, each sampled on its own (its own voxel-grid
/// offset and sensor-like noise, so that no point of one view is a point of the other) and the
/// source moved by a random rigid motion, so the ground truth is exact. Every scan is brought to
/// the model's scale first — the inference-time rule, `sgnet_geom::stats::scale_for_superpoints`
/// — so LiDAR sweeps and large rooms train at the density the model sees at inference.
pub struct SelfPairs {
    /// (name, points in model units pre-voxelized at half the input voxel).
    pub scans: Vec<(String, Vec<[f32; 3]>)>,
    /// The factor each scan was multiplied by.
    pub scales: Vec<f64>,
    /// The model's input voxel v₀: each view is re-voxelized at it on its own random grid offset.
    pub voxel: f32,
    /// The superpoint voxel: crops shrink until they hold at most [`MAX_VIEW_SUPERPOINTS`].
    pub superpoint_voxel: f32,
    pub seed: u64,
    /// Steps per epoch (the schedule); every step cuts a new pair.
    pub epoch_len: usize,
    /// Largest rotation of the moved crop (radians; π: any orientation).
    pub max_angle: f64,
    /// Range of the distance between the two crops' centres, in crop radii ([`SEPARATION`] by
    /// default; about 1 gives pairs near 3DLoMatch's 20–40 % overlap).
    pub separation: (f64, f64),
}

/// The default crop-centre distance in radii: partial overlap at 3DMatch's level.
pub const SEPARATION: (f64, f64) = (0.2, 0.6);

/// Per-coordinate noise of each view, as a share of v₀ (Gaussian σ).
const VIEW_NOISE: f64 = 0.1;

/// The most superpoints a self-pair view may have: a 3DMatch fragment's extent (300–700), which
/// keeps the N² geometric embedding of a step at the size the model trains and infers at.
pub const MAX_VIEW_SUPERPOINTS: usize = 600;

impl SelfPairs {
    /// Scans (any units) brought to the model's scale: multiplied by the inference-time factor
    /// and pre-voxelized at v₀ / 2; scans with too few points to cut pairs from are dropped.
    pub fn from_scans(
        raw: Vec<(String, Vec<[f32; 3]>)>,
        cfg: &sgnet_model::config::ModelConfig,
        seed: u64,
    ) -> Result<Self, crate::trainer::TrainError> {
        let voxel = cfg.backbone.init_voxel_size as f32;
        let (mut scans, mut scales) = (Vec::new(), Vec::new());
        for (name, pts) in raw {
            let a = sgnet_geom::stats::scale_for_superpoints(&pts, &pts, cfg.superpoint_voxel());
            let scaled: Vec<[f32; 3]> = pts
                .iter()
                .map(|p| [(p[0] as f64 * a) as f32, (p[1] as f64 * a) as f32, (p[2] as f64 * a) as f32])
                .collect();
            let fine = grid_subsample(&scaled, 0.5 * voxel, VoxelOrder::Sorted);
            // crops of fewer than a few hundred points carry no superpoint structure
            if grid_subsample(&fine, voxel, VoxelOrder::Sorted).len() >= 2000 {
                scans.push((name, fine));
                scales.push(a);
            }
        }
        if scans.is_empty() {
            return Err(crate::trainer::TrainError::NoData(std::path::PathBuf::from("(no scan with enough points)")));
        }
        let superpoint_voxel = cfg.superpoint_voxel() as f32;
        Ok(SelfPairs {
            epoch_len: scans.len(),
            scans,
            scales,
            voxel,
            superpoint_voxel,
            seed,
            max_angle: std::f64::consts::PI,
            separation: SEPARATION,
        })
    }

    /// Every cloud of the pairs folders under `root` (both sides of each pair) becomes a scan.
    pub fn from_pairs(
        root: &std::path::Path,
        cfg: &sgnet_model::config::ModelConfig,
        seed: u64,
    ) -> Result<Self, crate::trainer::TrainError> {
        Self::from_scans(scans_of(crate::trainer::find_pairs(root)?), cfg, seed)
    }

    /// Scans from paths: a pairs-folder tree (both clouds of each pair), a folder of cloud files
    /// (any format sgnet-io reads; NaN points of organised depth images dropped), or one file.
    pub fn from_paths(
        paths: &[std::path::PathBuf],
        cfg: &sgnet_model::config::ModelConfig,
        seed: u64,
    ) -> Result<Self, crate::trainer::TrainError> {
        let read = |p: &std::path::Path| -> Result<(String, Vec<[f32; 3]>), crate::trainer::TrainError> {
            let opts = sgnet_io::ReadOptions { drop_non_finite: true, ..Default::default() };
            let pts = sgnet_io::read_point_cloud_with(p, opts)?.points;
            let name = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            Ok((name, pts))
        };
        let mut raw = Vec::new();
        for p in paths {
            if p.is_file() {
                raw.push(read(p)?);
                continue;
            }
            // pairs folders load once; a folder without any is read as cloud files
            match crate::trainer::find_pairs(p) {
                Ok(pairs) => raw.extend(scans_of(pairs)),
                Err(crate::trainer::TrainError::NoData(_)) => {
                    let mut files: Vec<_> = std::fs::read_dir(p)
                        .map_err(|source| sgnet_io::Error::Read { path: p.clone(), source })?
                        .flatten()
                        .map(|e| e.path())
                        .filter(|f| {
                            let ext = f.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
                            f.is_file()
                                && matches!(ext.as_deref(), Some("ply" | "pcd" | "npy" | "pth" | "bin" | "xyz" | "pts"))
                        })
                        .collect();
                    files.sort();
                    for f in files {
                        raw.push(read(&f)?);
                    }
                }
                Err(e) => return Err(e),
            }
        }
        Self::from_scans(raw, cfg, seed).map_err(|e| match e {
            crate::trainer::TrainError::NoData(_) => {
                crate::trainer::TrainError::NoData(paths.first().cloned().unwrap_or_default())
            }
            e => e,
        })
    }

    /// One view of a crop: sensor-like noise, then the v₀ grid at a random offset (centroids).
    fn view(&self, crop: Vec<[f32; 3]>, rng: &mut Rng) -> Vec<[f32; 3]> {
        let v = self.voxel as f64;
        let off = [rng.uniform() * v, rng.uniform() * v, rng.uniform() * v];
        let mut gauss = || {
            let (u1, u2) = (rng.uniform().max(1e-300), rng.uniform());
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let moved: Vec<[f32; 3]> = crop
            .iter()
            .map(|p| {
                let mut q = [0f32; 3];
                for k in 0..3 {
                    q[k] = (p[k] as f64 + off[k] + VIEW_NOISE * v * gauss()) as f32;
                }
                q
            })
            .collect();
        grid_subsample(&moved, self.voxel, VoxelOrder::Sorted)
            .into_iter()
            .map(|p| [(p[0] as f64 - off[0]) as f32, (p[1] as f64 - off[1]) as f32, (p[2] as f64 - off[2]) as f32])
            .collect()
    }

    /// The self-pair of step `i`.
    pub fn pair(&self, i: usize) -> Sample {
        let (name, pts) = &self.scans[i % self.scans.len()];
        let mut rng = crate::trainer::step_rng(self.seed ^ 0x5E1F, i);
        let (lo, hi) = sgnet_geom::stats::bounds(pts).unwrap_or(([0.0; 3], [0.0; 3]));
        let ext = Vector3::new((hi[0] - lo[0]) as f64, (hi[1] - lo[1]) as f64, (hi[2] - lo[2]) as f64);
        // crop radius ~ 40% of the largest extent, shrunk (area ∝ r²) until a crop holds at most
        // MAX_VIEW_SUPERPOINTS; centres `separation` radii apart → partial overlap
        let mut radius = 0.4 * ext.max();
        let c_a = Vector3::from(pts[(rng.next_u64() % pts.len() as u64) as usize]).cast::<f64>();
        let crop = |c: &Vector3<f64>, r: f64| -> Vec<[f32; 3]> {
            pts.iter().filter(|p| (Vector3::from(**p).cast::<f64>() - c).norm() < r).copied().collect()
        };
        for _ in 0..4 {
            let n = grid_subsample(&crop(&c_a, radius), self.superpoint_voxel, VoxelOrder::Sorted).len();
            if n <= MAX_VIEW_SUPERPOINTS {
                break;
            }
            radius *= 0.95 * (MAX_VIEW_SUPERPOINTS as f64 / n as f64).sqrt();
        }
        let dir = random_unit(&mut rng);
        let (lo, hi) = self.separation;
        let c_b = c_a + dir * radius * (lo + (hi - lo) * rng.uniform());
        let ref_points = self.view(crop(&c_a, radius), &mut rng);
        let src_world = self.view(crop(&c_b, radius), &mut rng);
        let angle = rng.uniform() * self.max_angle;
        let motion = Rigid::new(
            *Rotation3::from_axis_angle(&Unit::new_normalize(random_unit(&mut rng)), angle).matrix(),
            random_unit(&mut rng) * radius * rng.uniform(),
        );
        let src_points = motion.apply_all(&src_world);
        Sample { name: format!("self_{name}_{i}"), ref_points, src_points, transform: motion.inverse() }
    }
}

fn random_unit(rng: &mut Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0);
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    }
}

impl crate::trainer::PairSource for SelfPairs {
    fn len(&self) -> usize {
        self.epoch_len.max(1)
    }
    fn get(&self, i: usize) -> Result<Sample, crate::trainer::TrainError> {
        Ok(self.pair(i))
    }
    fn item_of_step(&self, iter: usize) -> usize {
        iter
    }
}

/// Both clouds of each pair as scans.
fn scans_of(pairs: Vec<Sample>) -> Vec<(String, Vec<[f32; 3]>)> {
    pairs
        .into_iter()
        .flat_map(|p| [(format!("{}_ref", p.name), p.ref_points), (format!("{}_src", p.name), p.src_points)])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Mixed;
    use crate::synth::{overlap, synth_pair, SceneKind, SynthSource};

    #[test]
    fn self_pairs_overlap_at_their_ground_truth() {
        let mut rng = Rng(4);
        let s = synth_pair(SceneKind::Indoor, &mut rng, 0.2, 0.9).unwrap();
        let cfg = sgnet_model::config::ModelConfig::load("small").unwrap();
        // both views of a synthetic pair in one frame: a room scan of a few thousand points
        let mut scan = s.ref_points.clone();
        scan.extend(s.transform.apply_all(&s.src_points));
        let sp = SelfPairs::from_scans(vec![("scan".into(), scan.clone())], &cfg, 1).unwrap();
        assert!((0.5..2.0).contains(&sp.scales[0]), "a room at 3DMatch scale stays near 1: {:?}", sp.scales);
        for i in 0..4 {
            let p = sp.pair(i);
            let at_gt = overlap(&p.src_points, &p.ref_points, &p.transform, 0.05);
            let at_id = overlap(&p.src_points, &p.ref_points, &Rigid::identity(), 0.05);
            eprintln!(
                "self-pair {i}: {} / {} points, overlap at GT {at_gt:.3}, identity {at_id:.3}",
                p.src_points.len(),
                p.ref_points.len()
            );
            assert!(at_gt > 0.3 && at_gt > 3.0 * at_id.max(0.01), "self-pair {i}: GT {at_gt} identity {at_id}");
            // the views sample the surface independently: (almost) no point of one is a point of the other
            let same = overlap(&p.src_points, &p.ref_points, &p.transform, 1e-4);
            assert!(same < 0.02, "self-pair {i}: {same} of the points are shared");
        }
        // a scan 20× too large (a LiDAR-sized scene) is brought to the model's superpoint scale
        let big: Vec<[f32; 3]> = scan.iter().map(|p| [p[0] * 20.0, p[1] * 20.0, p[2] * 20.0]).collect();
        let sp = SelfPairs::from_scans(vec![("big".into(), big)], &cfg, 1).unwrap();
        assert!(sp.scales[0] < 0.2, "{:?}", sp.scales);
        let p = sp.pair(0);
        let sp_count = grid_subsample(&p.ref_points, cfg.superpoint_voxel() as f32, VoxelOrder::Sorted).len();
        assert!((20..=MAX_VIEW_SUPERPOINTS + 50).contains(&sp_count), "{sp_count} superpoints");
    }
    #[test]
    fn mixed_sources_alternate_and_self_pairs_read_cloud_files() {
        use crate::trainer::PairSource;
        let dir = std::env::temp_dir().join(format!("sgnet-scans-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut rng = Rng(8);
        let s = synth_pair(SceneKind::Indoor, &mut rng, 0.2, 0.9).unwrap();
        sgnet_io::write_ply(dir.join("scan.ply"), &s.ref_points).unwrap();
        std::fs::write(dir.join("notes.txt"), "not a cloud").unwrap();
        let cfg = sgnet_model::config::ModelConfig::load("small").unwrap();
        let sp = SelfPairs::from_paths(std::slice::from_ref(&dir), &cfg, 3).unwrap();
        assert_eq!(sp.scans.len(), 1, "only the cloud file is a scan");
        let synth = SynthSource { kind: SceneKind::Indoor, seed: 2, epoch_len: 10, overlap: (0.2, 0.9) };
        let mixed = Mixed { sources: vec![Box::new(synth), Box::new(sp)], weights: vec![], epoch_len: 10 };
        let names: Vec<String> = (0..4).map(|i| mixed.get(mixed.item_of_step(i)).unwrap().name).collect();
        assert!(names[0].starts_with("synth") && names[2].starts_with("synth"), "{names:?}");
        assert!(names[1].starts_with("self_scan_0") && names[3].starts_with("self_scan_1"), "{names:?}");
        assert!(SelfPairs::from_paths(&[dir.join("missing")], &cfg, 3).is_err());
    }
}
