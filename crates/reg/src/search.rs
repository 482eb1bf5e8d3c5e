//! The wider hypothesis search at low overlap (issue 28 §1): where SC² on mutual FPFH matches
//! finds no pose that verifies, more correspondences (the 3 nearest descriptors both ways,
//! [`crate::matching::match_features_knn`]) and more generators (RANSAC with Open3D's prunes,
//! [`crate::ransac`]; MAC's maximal cliques, [`crate::mac`]) propose more poses. Each generator
//! returns its best few distinct poses through [`Estimator::hypotheses`]; the caller judges them
//! all by one verification on the two clouds, never by a generator's own inlier count.

use crate::global::{Described, GlobalConfig, GlobalError};
use crate::mac::{Mac, MacConfig};
use crate::matching::{match_features, match_features_knn};
use crate::ransac::{Ransac, RansacConfig};
use crate::sc2::{Sc2Config, Sc2Pcr};
use crate::Estimator;
use sgnet_geom::Rigid;

/// Which generator on which correspondences.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Generator {
    /// SC²-PCR on the mutual matches (the standard path's own set).
    Sc2Mutual,
    /// SC²-PCR on the k-nearest matches (the closest [`SearchConfig::max_knn_matches_sc2`]).
    Sc2Knn,
    /// RANSAC on the mutual matches (Open3D's input).
    RansacMutual,
    /// RANSAC on the k-nearest matches.
    RansacKnn,
    /// MAC on the mutual matches.
    MacMutual,
    /// MAC on the k-nearest matches (the closest [`SearchConfig::max_knn_matches_mac`]).
    MacKnn,
}

impl Generator {
    pub const ALL: [Generator; 6] = [
        Generator::Sc2Mutual,
        Generator::Sc2Knn,
        Generator::RansacMutual,
        Generator::RansacKnn,
        Generator::MacMutual,
        Generator::MacKnn,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            Generator::Sc2Mutual => "sc2_mutual",
            Generator::Sc2Knn => "sc2_knn",
            Generator::RansacMutual => "ransac_mutual",
            Generator::RansacKnn => "ransac_knn",
            Generator::MacMutual => "mac_mutual",
            Generator::MacKnn => "mac_knn",
        }
    }
}

/// One proposed pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypothesis {
    pub transform: Rigid,
    pub generator: Generator,
    /// Its rank among that generator's poses (0: the generator's best).
    pub rank: usize,
    /// Correspondences it explains (the generator's own measure).
    pub inliers: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SearchConfig {
    /// The generators that run.
    pub generators: Vec<Generator>,
    /// Poses each generator proposes.
    pub per_generator: usize,
    /// Most k-nearest matches kept (the closest in descriptor space) for RANSAC …
    pub max_knn_matches: usize,
    /// … and for SC² (its second-order compatibility grows as the cube of the matches).
    pub max_knn_matches_sc2: usize,
    /// … and for MAC (its graph is quadratic in them).
    pub max_knn_matches_mac: usize,
    /// RANSAC's inlier distance, in voxels (Open3D's 1.5).
    pub ransac_threshold: f64,
    pub ransac_iterations: usize,
}

impl Default for SearchConfig {
    fn default() -> Self {
        SearchConfig {
            generators: Generator::ALL.to_vec(),
            per_generator: 4,
            max_knn_matches: 12_000,
            max_knn_matches_sc2: 2_000,
            max_knn_matches_mac: 5_000,
            ransac_threshold: 1.5,
            ransac_iterations: 100_000,
        }
    }
}

/// The poses every configured generator proposes for clouds described at `cfg`.
pub fn search_hypotheses(
    src: &Described,
    tgt: &Described,
    cfg: &GlobalConfig,
    search: &SearchConfig,
) -> Result<Vec<Hypothesis>, GlobalError> {
    let v = cfg.voxel;
    let pairs = |m: &[crate::FeatureMatch]| -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<f32>) {
        (
            m.iter().map(|x| src.points[x.0 as usize]).collect(),
            m.iter().map(|x| tgt.points[x.1 as usize]).collect(),
            m.iter().map(|x| 1.0 / (1e-3 + x.2)).collect(),
        )
    };
    let uses = |g: &[Generator]| g.iter().any(|x| search.generators.contains(x));
    let mutual = uses(&[Generator::Sc2Mutual, Generator::RansacMutual, Generator::MacMutual])
        .then(|| pairs(&match_features(&src.features, &tgt.features, &cfg.matches)));
    let knn = uses(&[Generator::Sc2Knn, Generator::RansacKnn, Generator::MacKnn])
        .then(|| pairs(&match_features_knn(&src.features, &tgt.features, search.max_knn_matches)));
    let sc2 = Sc2Pcr::new(Sc2Config { inlier_threshold: cfg.inlier_threshold * v, ..cfg.sc2.clone() });
    let ransac = Ransac::new(RansacConfig {
        inlier_threshold: search.ransac_threshold * v,
        max_iterations: search.ransac_iterations,
        ..Default::default()
    });
    let mac = Mac::new(MacConfig { inlier_threshold: cfg.inlier_threshold * v, ..Default::default() });
    let mut out = Vec::new();
    for &g in &search.generators {
        let (set, est): (_, &dyn Estimator) = match g {
            Generator::Sc2Mutual => (&mutual, &sc2),
            Generator::Sc2Knn => (&knn, &sc2),
            Generator::RansacMutual => (&mutual, &ransac),
            Generator::RansacKnn => (&knn, &ransac),
            Generator::MacMutual => (&mutual, &mac),
            Generator::MacKnn => (&knn, &mac),
        };
        let Some((s, t, w)) = set else { continue };
        // the k-nearest matches are sorted by descriptor distance: SC² takes the closest
        let n = match g {
            Generator::Sc2Knn => s.len().min(search.max_knn_matches_sc2),
            Generator::MacKnn => s.len().min(search.max_knn_matches_mac),
            _ => s.len(),
        };
        if n < 3 {
            continue;
        }
        let found = est.hypotheses(&s[..n], &t[..n], Some(&w[..n]), search.per_generator)?;
        out.extend(found.into_iter().enumerate().map(|(rank, e)| Hypothesis {
            transform: e.transform,
            generator: g,
            rank,
            inliers: e.inliers.len(),
        }));
    }
    Ok(out)
}
