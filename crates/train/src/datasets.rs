//! Benchmark datasets in their official layouts (SPEC §1.1, §1.2): 3DMatch/3DLoMatch
//! (`<root>/metadata/<split>.pkl` + `<root>/data/<pcd0|pcd1>`, Predator's `.pth` fragments) and
//! KITTI odometry (`<root>/metadata/<split>.pkl` + `<root>/<pcd0|pcd1>` downsampled `.npy`, or the
//! raw velodyne `.bin` under `<root>/sequences/<seq>/velodyne/`). Pairs whose files are not on disk
//! are skipped and counted.

use crate::trainer::{Sample, TrainError};
use sgnet_geom::Rigid;
use sgnet_io::metadata::{read_3dmatch_pkl, read_kitti_pkl};
use std::path::{Path, PathBuf};

/// A pair of a dataset: where its two clouds live and T (src → ref).
#[derive(Debug, Clone)]
pub struct PairEntry {
    pub name: String,
    pub ref_path: PathBuf,
    pub src_path: PathBuf,
    pub transform: Rigid,
    /// Scene (3DMatch) or sequence (KITTI).
    pub scene: String,
}

#[derive(Debug, Clone)]
pub struct Dataset {
    /// Pairs with both files present, in metadata order.
    pub pairs: Vec<PairEntry>,
    /// Pairs listed by the metadata.
    pub listed: usize,
    /// Listed pairs skipped because a file is missing (first few paths kept for the message).
    pub missing: usize,
    pub missing_examples: Vec<PathBuf>,
}

impl Dataset {
    /// A one-line account for users, e.g. "3DMatch: 1623 pairs listed, 1620 on disk, 3 skipped".
    pub fn summary(&self, name: &str) -> String {
        let mut s = format!("{name}: {} pairs listed, {} on disk", self.listed, self.pairs.len());
        if self.missing > 0 {
            s += &format!(", {} skipped (missing, e.g. {})", self.missing, self.missing_examples[0].display());
        }
        s
    }

    /// Loads pair `i` (clouds read in any supported format).
    pub fn load(&self, i: usize) -> Result<Sample, TrainError> {
        let p = &self.pairs[i];
        Ok(Sample {
            name: p.name.clone(),
            ref_points: sgnet_io::read_point_cloud(&p.ref_path)?.points,
            src_points: sgnet_io::read_point_cloud(&p.src_path)?.points,
            transform: p.transform,
        })
    }
}

fn collect(entries: Vec<PairEntry>) -> Dataset {
    let listed = entries.len();
    let mut pairs = Vec::new();
    let mut missing = 0;
    let mut examples = Vec::new();
    for e in entries {
        let absent: Vec<&PathBuf> = [&e.ref_path, &e.src_path].into_iter().filter(|p| !p.exists()).collect();
        if absent.is_empty() {
            pairs.push(e);
        } else {
            missing += 1;
            if examples.len() < 3 {
                examples.push(absent[0].clone());
            }
        }
    }
    Dataset { pairs, listed, missing, missing_examples: examples }
}

/// `split`: train, val, 3DMatch or 3DLoMatch.
pub fn threedmatch(root: &Path, split: &str) -> Result<Dataset, TrainError> {
    let meta = read_3dmatch_pkl(root.join("metadata").join(format!("{split}.pkl")))?;
    Ok(collect(
        meta.into_iter()
            .map(|m| PairEntry {
                name: format!("{}_{}_{}", m.scene_name, m.frag_id0, m.frag_id1),
                ref_path: root.join("data").join(&m.pcd0),
                src_path: root.join("data").join(&m.pcd1),
                transform: Rigid::from_rows(&m.transform()),
                scene: m.scene_name,
            })
            .collect(),
    ))
}

/// `split`: train, val or test. Uses `<root>/<pcd>` (downsampled npy) when present, else the raw
/// scan `<root>/sequences/<seq>/velodyne/<frame>.bin`.
pub fn kitti(root: &Path, split: &str) -> Result<Dataset, TrainError> {
    let meta = read_kitti_pkl(root.join("metadata").join(format!("{split}.pkl")))?;
    let path = |pcd: &str, seq: usize, frame: usize| {
        let p = root.join(pcd);
        if p.exists() {
            p
        } else {
            root.join(format!("sequences/{seq:02}/velodyne/{frame:06}.bin"))
        }
    };
    Ok(collect(
        meta.into_iter()
            .map(|m| PairEntry {
                name: format!("{:02}_{}_{}", m.seq_id, m.frame0, m.frame1),
                ref_path: path(&m.pcd0, m.seq_id, m.frame0),
                src_path: path(&m.pcd1, m.seq_id, m.frame1),
                transform: Rigid::from_rows(&m.transform),
                scene: format!("{:02}", m.seq_id),
            })
            .collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threedmatch_layout_lists_and_skips() {
        let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
        // a dataset root with the metadata and the five redkitchen fragments shared/data has
        let root = std::env::temp_dir().join(format!("sgnet-3dm-{}", std::process::id()));
        let scene = root.join("data/test/7-scenes-redkitchen");
        std::fs::create_dir_all(&scene).unwrap();
        std::fs::create_dir_all(root.join("metadata")).unwrap();
        for f in ["3DMatch.pkl", "3DLoMatch.pkl"] {
            std::fs::copy(s.join("data/3DMatch/metadata").join(f), root.join("metadata").join(f)).unwrap();
        }
        let p = s.join("data/pairs");
        for (src, k) in [
            ("3dm_kitchen_6to0_geotr/ref.npy", 0),
            ("3dm_kitchen_6to0_geotr/src.npy", 6),
            ("3dm_kitchen_6to5/cloud_bin_5.pth", 5),
            ("3dlm_kitchen_34to21_predator/cloud_bin_21.pth", 21),
            ("3dlm_kitchen_34to21_predator/cloud_bin_34.pth", 34),
        ] {
            // the readers detect NPY by its magic, whatever the extension
            std::fs::copy(p.join(src), scene.join(format!("cloud_bin_{k}.pth"))).unwrap();
        }
        let d = threedmatch(&root, "3DMatch").unwrap();
        assert_eq!(d.listed, 1623);
        let names: Vec<&str> = d.pairs.iter().map(|p| p.name.as_str()).collect();
        let want = ["0_5", "0_6", "5_6", "5_21", "6_21"].map(|p| format!("7-scenes-redkitchen_{p}"));
        assert_eq!(names, want);
        assert_eq!(d.missing, 1618);
        assert!(d.summary("3DMatch").contains("1618 skipped"));
        let lo = threedmatch(&root, "3DLoMatch").unwrap();
        assert_eq!(lo.listed, 1781);
        assert!(lo.pairs.iter().any(|p| p.name == "7-scenes-redkitchen_21_34"));
        // the pkl pose aligns the loaded pair
        let sample = d.load(1).unwrap();
        assert_eq!((sample.ref_points.len(), sample.src_points.len()), (18977, 15953));
        let gt = sgnet_io::read_transform(p.join("3dm_kitchen_6to0_geotr/gt.txt")).unwrap();
        let t = sample.transform.to_rows();
        assert!((0..3).all(|i| (0..4).all(|j| (t[i][j] - gt[i][j]).abs() < 1e-3)), "pkl vs gt.log: {t:?}");
        assert!(matches!(threedmatch(&root, "train"), Err(TrainError::Io(_))), "missing metadata is an error");
    }

    #[test]
    fn kitti_layout_lists_and_skips() {
        let Some(s) = sgnet_io::shared_dir(env!("CARGO_MANIFEST_DIR")) else { return };
        let d = kitti(&s.join("data/Kitti"), "test").unwrap();
        assert_eq!((d.listed, d.pairs.len(), d.missing), (555, 0, 555));
        assert!(d.summary("KITTI").contains("downsampled/08/") || d.summary("KITTI").contains("velodyne"));
    }
}
