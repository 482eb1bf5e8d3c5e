//! The options of [`crate::Registrar`] (SPEC §6.6, issues 18 and 28): method, estimator, normal
//! signs, scale, refinement and the confidence threshold, each parsed from its CLI/Python name.

use crate::{Error, Result};

/// How the clouds are scaled before they reach the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scale {
    /// Bring them to the model's trained superpoint density (1 for data like the training data).
    Auto,
    /// Multiply both clouds by this factor.
    Factor(f64),
    /// The clouds' input resolution in their own units: scaled so that it becomes the model's
    /// input voxel.
    Voxel(f64),
}

/// Refinement of the kept pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Refine {
    None,
    /// The fine finish (default): multi-scale point-to-plane ICP from the verification voxel down
    /// to the clouds' full resolution, kept only as a refinement ([`sgnet_reg::finish`]).
    #[default]
    Fine,
    /// One point-to-plane ICP from the kept pose at the method's resolution.
    Icp,
}

impl std::str::FromStr for Refine {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "none" => Ok(Refine::None),
            "fine" => Ok(Refine::Fine),
            "icp" => Ok(Refine::Icp),
            other => Err(Error::InvalidInput(format!("refine {other:?}: expected \"fine\", \"none\" or \"icp\""))),
        }
    }
}

impl Refine {
    pub fn as_str(self) -> &'static str {
        match self {
            Refine::None => "none",
            Refine::Fine => "fine",
            Refine::Icp => "icp",
        }
    }
}

/// Which registration runs (issue 18 §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// FPFH + SC², and unless its pose is confidently verified the network too; the pose the
    /// shared verification scores higher is kept.
    #[default]
    Auto,
    /// The paper's pipeline: SGNet / GeoTransformer, then LGR (or SC² on its correspondences).
    Sgnet,
    /// FPFH + SC²-PCR: no learned weights, the same at any rotation.
    Fpfh,
}

impl Method {
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Auto => "auto",
            Method::Sgnet => "sgnet",
            Method::Fpfh => "fpfh",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(Method::Auto),
            "sgnet" => Ok(Method::Sgnet),
            "fpfh" => Ok(Method::Fpfh),
            other => Err(Error::InvalidInput(format!("method {other:?}: expected \"auto\", \"sgnet\" or \"fpfh\""))),
        }
    }
}

/// The estimator on the network's dense correspondences.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Estimator {
    /// Local-to-global registration (SPEC §7): the paper's.
    #[default]
    Lgr,
    /// SC²-PCR on LGR's dense correspondences.
    Sc2,
}

impl std::str::FromStr for Estimator {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "lgr" => Ok(Estimator::Lgr),
            "sc2" => Ok(Estimator::Sc2),
            other => Err(Error::InvalidInput(format!("estimator {other:?}: expected \"lgr\" or \"sc2\""))),
        }
    }
}

/// How the classical path signs its normals (FPFH depends on the sign).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Normals {
    /// Towards each cloud's centroid: moves with the cloud, so any pose gives the same features.
    #[default]
    Centroid,
    /// Towards the origin: the sensor of raw scans and 3DMatch fragments; better there, but only
    /// while each cloud's sensor really is at its origin.
    Origin,
    /// The eigen-solver's sign.
    None,
}

impl std::str::FromStr for Normals {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "centroid" => Ok(Normals::Centroid),
            "origin" => Ok(Normals::Origin),
            "none" => Ok(Normals::None),
            other => {
                Err(Error::InvalidInput(format!("normals {other:?}: expected \"centroid\", \"origin\" or \"none\"")))
            }
        }
    }
}

impl Normals {
    pub fn orientation(self) -> sgnet_geom::Orientation {
        match self {
            Normals::Centroid => sgnet_geom::Orientation::TowardsCentroid,
            Normals::Origin => sgnet_geom::Orientation::TowardsPoint([0.0; 3]),
            Normals::None => sgnet_geom::Orientation::None,
        }
    }
}

impl std::str::FromStr for Scale {
    type Err = Error;
    /// `auto` or a positive factor.
    fn from_str(s: &str) -> Result<Self> {
        if s == "auto" {
            return Ok(Scale::Auto);
        }
        s.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x > 0.0)
            .map(Scale::Factor)
            .ok_or_else(|| Error::InvalidInput(format!("scale {s:?}: expected `auto` or a positive number")))
    }
}

/// The classical path's wider search (issue 28 §1): which hypothesis generators run when the
/// standard FPFH + SC² pose verifies below `SEARCH_BELOW` (0.25) (a low-overlap pair, or a wrong pose).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Search {
    /// SC² on the mutual matches, its best few poses (not only its best).
    pub sc2_mutual: bool,
    /// SC² on the 3 nearest descriptors both ways.
    pub sc2_knn: bool,
    /// RANSAC with Open3D's prunes on the mutual matches.
    pub ransac_mutual: bool,
    /// RANSAC on the 3 nearest descriptors both ways.
    pub ransac_knn: bool,
    /// MAC (maximal cliques of the compatibility graph) on the mutual matches.
    pub mac_mutual: bool,
    /// MAC on the 3 nearest descriptors both ways.
    pub mac_knn: bool,
}

impl Search {
    /// The default: SC² on the k-nearest matches and RANSAC on both sets (SC²'s runners-up on
    /// the mutual matches, `sc2_mutual`, add time and no pose on the development set).
    pub const WIDE: Search = Search {
        sc2_mutual: false,
        sc2_knn: true,
        ransac_mutual: true,
        ransac_knn: true,
        mac_mutual: false,
        mac_knn: false,
    };
    /// No wider search: the standard pose only.
    pub const NONE: Search = Search {
        sc2_mutual: false,
        sc2_knn: false,
        ransac_mutual: false,
        ransac_knn: false,
        mac_mutual: false,
        mac_knn: false,
    };

    /// The flag that turns generator `g` on.
    fn flag(&mut self, g: sgnet_reg::Generator) -> &mut bool {
        use sgnet_reg::Generator as G;
        match g {
            G::Sc2Mutual => &mut self.sc2_mutual,
            G::Sc2Knn => &mut self.sc2_knn,
            G::RansacMutual => &mut self.ransac_mutual,
            G::RansacKnn => &mut self.ransac_knn,
            G::MacMutual => &mut self.mac_mutual,
            G::MacKnn => &mut self.mac_knn,
        }
    }

    pub fn generators(mut self) -> Vec<sgnet_reg::Generator> {
        sgnet_reg::Generator::ALL.into_iter().filter(|&g| *self.flag(g)).collect()
    }
}

impl Default for Search {
    fn default() -> Self {
        Search::WIDE
    }
}

impl std::str::FromStr for Search {
    type Err = Error;
    /// `wide` (the default generators), `none`, or generator names joined by `+`: `sc2_mutual`,
    /// `sc2_knn`, `ransac_mutual`, `ransac_knn`, `mac_mutual`, `mac_knn`, and `wide` for the
    /// default ones (`wide+mac_knn`).
    fn from_str(s: &str) -> Result<Self> {
        if s == "none" {
            return Ok(Search::NONE);
        }
        let mut out = Search::NONE;
        for part in s.split('+') {
            let on = match part {
                "wide" => Search::WIDE.generators(),
                name => match sgnet_reg::Generator::ALL.into_iter().find(|g| g.as_str() == name) {
                    Some(g) => vec![g],
                    None => {
                        let names: Vec<&str> = sgnet_reg::Generator::ALL.iter().map(|g| g.as_str()).collect();
                        return Err(Error::InvalidInput(format!(
                            "search {name:?}: expected \"wide\", \"none\" or generators joined by '+' ({})",
                            names.join(", ")
                        )));
                    }
                },
            };
            for g in on {
                *out.flag(g) = true;
            }
        }
        Ok(out)
    }
}

/// The wider search runs where the standard classical pose verifies below this: the correct
/// poses of the development set's crops at 20–40 % overlap verify at 0.24–0.49, where a search
/// that judges by overlap alone finds over-covering wrong poses (flips of table tops and floors).
pub const SEARCH_BELOW: f64 = 0.25;

/// Options of [`crate::Registrar::register`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    pub method: Method,
    pub estimator: Estimator,
    pub normals: Normals,
    pub scale: Scale,
    pub refine: Refine,
    /// The classical path's wider search where its first pose does not verify.
    pub search: Search,
    /// Below this confidence the result's status is [`crate::Status::Failed`].
    pub min_confidence: f64,
    /// `auto` skips the network when the classical pose is settled at this confidence
    /// ([`crate::Verification::settled`]: it verifies there with no evidence against it; default
    /// `SEARCH_BELOW` (0.25): on the development set's crops the network's poses that out-verified a
    /// classical pose above it were flips, 4 of 4).
    pub accept_confidence: f64,
}

/// The default of [`Options::min_confidence`]: chosen on held-in self-pairs of the training scans
/// at any rotation (README "Methods"): correct registrations score 0.26–1, non-overlapping and
/// unrelated poses below 0.12; poses of symmetric scenes flipped onto themselves score high too,
/// and no measure on the clouds can tell those apart.
pub const MIN_CONFIDENCE: f64 = 0.2;

impl Default for Options {
    fn default() -> Self {
        Options {
            method: Method::Auto,
            estimator: Estimator::Lgr,
            normals: Normals::Centroid,
            scale: Scale::Auto,
            refine: Refine::Fine,
            search: Search::WIDE,
            min_confidence: MIN_CONFIDENCE,
            accept_confidence: SEARCH_BELOW,
        }
    }
}
