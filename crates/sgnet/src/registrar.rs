//! [`Registrar`]: the registration pipeline of SPEC §6.6 behind one call — input checks, scale,
//! input resolution, network, local-to-global registration, optional ICP, a status with reason.

use crate::pipeline::{choose_scale, prepare_cloud, refine_icp, scale_points, Timings};
use crate::verify::{Verification, Verifier};
use crate::weights::{load_model, LoadedModel};
use crate::{Error, Result};
use burn::prelude::Device;
use sgnet_geom::Rigid;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_reg::{Estimator as _, Sc2Config, Sc2Pcr};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The fewest points a cloud may have: the coarsest level needs a patch of neighbours.
pub const MIN_POINTS: usize = 16;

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

/// Refinement after the network's pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refine {
    None,
    /// Point-to-plane ICP from the network's pose on the caller's clouds.
    Icp,
}

impl std::str::FromStr for Refine {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "none" => Ok(Refine::None),
            "icp" => Ok(Refine::Icp),
            other => Err(Error::InvalidInput(format!("refine {other:?}: expected \"none\" or \"icp\""))),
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

/// Options of [`Registrar::register`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    pub method: Method,
    pub estimator: Estimator,
    pub normals: Normals,
    pub scale: Scale,
    pub refine: Refine,
    /// Below this confidence the result's status is [`Status::Failed`].
    pub min_confidence: f64,
    /// `auto` skips the network when the classical pose verifies at this confidence.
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
            refine: Refine::None,
            min_confidence: MIN_CONFIDENCE,
            accept_confidence: 0.5,
        }
    }
}

/// Whether a registration can be trusted.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "status", content = "reason", rename_all = "lowercase")]
pub enum Status {
    Ok,
    /// The pose is returned but should not be used; the reason says why.
    Failed(String),
}

impl Status {
    pub fn is_ok(&self) -> bool {
        matches!(self, Status::Ok)
    }
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Failed(_) => "failed",
        }
    }
    pub fn reason(&self) -> Option<&str> {
        match self {
            Status::Ok => None,
            Status::Failed(r) => Some(r),
        }
    }
}

/// What ICP refinement did.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Refinement {
    pub fitness: f64,
    pub inlier_rmse: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// One method's pose and how it verified.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Candidate {
    pub method: Method,
    #[serde(with = "crate::serial::rigid_rows")]
    pub transform: Rigid,
    pub verification: Verification,
    pub time_s: f64,
}

pub(crate) fn rows<S: serde::Serializer>(t: &Rigid, s: S) -> std::result::Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&t.to_rows(), s)
}

/// The result of [`Registrar::register`]. Points are in the caller's units. It serialises
/// whole (serde), so a result can travel between processes.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RegistrationResult {
    /// Maps the source into the target's frame.
    #[serde(with = "crate::serial::rigid_rows")]
    pub transform: Rigid,
    /// The shared verification of the final pose on the two clouds (0..1), the same for every
    /// method (see [`crate::verify`]).
    pub confidence: f64,
    pub verification: Verification,
    /// The method whose pose was kept.
    pub method: Method,
    /// Every method that ran, in order, with its pose and score (before ICP).
    pub candidates: Vec<Candidate>,
    /// Why a method of `auto` did not give a pose (e.g. the network refused the clouds' scale).
    pub skipped: Vec<(Method, String)>,
    /// Share of the winner's own correspondences its pose explains (method-specific).
    pub inlier_ratio: f64,
    pub status: Status,
    /// Dense correspondences: source points and the target points they match.
    pub src_corr_points: Vec<[f32; 3]>,
    pub tgt_corr_points: Vec<[f32; 3]>,
    /// The network's confidence per correspondence; for the classical path 1 for SC²'s inliers, 0
    /// for the other mutual FPFH matches.
    pub corr_scores: Vec<f32>,
    pub num_superpoint_correspondences: usize,
    /// The factor both clouds were multiplied by before the network.
    pub scale: f64,
    /// Points per cloud after input-resolution subsampling: (source, target).
    pub input_points: (usize, usize),
    /// Superpoints per cloud: (source, target).
    pub superpoints: (usize, usize),
    pub refinement: Option<Refinement>,
    /// ICP was asked for but did not run (why).
    pub refinement_skipped: Option<String>,
    pub timings: Timings,
}

impl RegistrationResult {
    /// The transform as a row-major 4×4 matrix.
    pub fn matrix(&self) -> [[f64; 4]; 4] {
        self.transform.to_rows()
    }
}

/// Checks one input cloud: enough points, all finite.
pub fn check_cloud(points: &[[f32; 3]], name: &str) -> Result<()> {
    if points.len() < MIN_POINTS {
        return Err(Error::InvalidInput(format!(
            "the {name} cloud has {} points; at least {MIN_POINTS} are needed",
            points.len()
        )));
    }
    if let Some(i) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        let count = points.iter().filter(|p| p.iter().any(|v| !v.is_finite())).count();
        return Err(Error::InvalidInput(format!(
            "the {name} cloud has {count} point(s) with NaN or infinite coordinates (first at index {i}); remove them"
        )));
    }
    Ok(())
}

/// Builds a [`Registrar`]: weights, configuration, backend and options, each optional.
#[derive(Debug, Clone, Default)]
pub struct RegistrarBuilder {
    weights: Option<PathBuf>,
    config: Option<String>,
    backend: Option<String>,
    options: Options,
}

impl RegistrarBuilder {
    /// A checkpoint: official GeoTransformer `.pth.tar`, safetensors with official keys, or `.bpk`
    /// (default: the bundled weights).
    pub fn weights(mut self, path: impl AsRef<Path>) -> Self {
        self.weights = Some(path.as_ref().to_path_buf());
        self
    }
    /// A built-in configuration name or a TOML file (default: the checkpoint's own).
    pub fn config(mut self, name_or_path: impl Into<String>) -> Self {
        self.config = Some(name_or_path.into());
        self
    }
    /// `flex` (CPU, default), or `wgpu` / `cuda` / `tch` when compiled in.
    pub fn backend(mut self, name: impl Into<String>) -> Self {
        self.backend = Some(name.into());
        self
    }
    pub fn scale(mut self, scale: Scale) -> Self {
        self.options.scale = scale;
        self
    }
    pub fn refine(mut self, refine: Refine) -> Self {
        self.options.refine = refine;
        self
    }
    pub fn method(mut self, method: Method) -> Self {
        self.options.method = method;
        self
    }
    pub fn estimator(mut self, estimator: Estimator) -> Self {
        self.options.estimator = estimator;
        self
    }
    pub fn normals(mut self, normals: Normals) -> Self {
        self.options.normals = normals;
        self
    }
    pub fn min_confidence(mut self, c: f64) -> Self {
        self.options.min_confidence = c;
        self
    }
    pub fn options(mut self, options: Options) -> Self {
        self.options = options;
        self
    }
    /// Loads the model.
    pub fn build(self) -> Result<Registrar> {
        validate_options(&self.options)?;
        let device = crate::device::device(self.backend.as_deref().unwrap_or("flex"))?;
        let loaded = load_model(self.weights.as_deref(), self.config.as_deref(), &device)?;
        Ok(Registrar { loaded, device, options: self.options })
    }
}

fn validate_options(o: &Options) -> Result<()> {
    match o.scale {
        Scale::Factor(f) | Scale::Voxel(f) if !(f.is_finite() && f > 0.0) => {
            return Err(Error::InvalidInput(format!("scale/voxel {f}: expected a positive number")))
        }
        _ => {}
    }
    for (name, c) in [("min_confidence", o.min_confidence), ("accept_confidence", o.accept_confidence)] {
        if !(0.0..=1.0).contains(&c) {
            return Err(Error::InvalidInput(format!("{name} {c}: expected a value in [0, 1]")));
        }
    }
    Ok(())
}

/// Registers point clouds with a loaded model.
///
/// ```no_run
/// let reg = sgnet::Registrar::new()?; // the bundled weights, their configuration
/// let src = sgnet::read_cloud("src.ply")?;
/// let tgt = sgnet::read_cloud("tgt.ply")?;
/// let res = reg.register(&src, &tgt)?;
/// println!("{:?} confidence {:.2} ({})", res.matrix(), res.confidence, res.status.as_str());
/// # Ok::<(), sgnet::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct Registrar {
    loaded: LoadedModel,
    device: Device,
    options: Options,
}

impl Registrar {
    /// The bundled weights with their configuration on the CPU, default options.
    pub fn new() -> Result<Self> {
        Self::builder().build()
    }

    pub fn builder() -> RegistrarBuilder {
        RegistrarBuilder::default()
    }

    /// A registrar around a model already loaded (e.g. a checkpoint of a training run).
    pub fn from_model(model: GeoTransformer, config: ModelConfig, device: Device, options: Options) -> Result<Self> {
        validate_options(&options)?;
        Ok(Registrar { loaded: LoadedModel { model, config, weights: PathBuf::new() }, device, options })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.loaded.config
    }
    pub fn model(&self) -> &GeoTransformer {
        &self.loaded.model
    }
    pub fn device(&self) -> &Device {
        &self.device
    }
    /// Where the weights came from (empty for [`Registrar::from_model`]).
    pub fn weights_path(&self) -> &Path {
        &self.loaded.weights
    }
    pub fn options(&self) -> &Options {
        &self.options
    }
    pub fn set_options(&mut self, options: Options) -> Result<()> {
        validate_options(&options)?;
        self.options = options;
        Ok(())
    }

    /// The factor both clouds are multiplied by under these options.
    pub fn scale_for(&self, src: &[[f32; 3]], tgt: &[[f32; 3]]) -> f64 {
        match self.options.scale {
            Scale::Auto => choose_scale(tgt, src, &self.loaded.config),
            Scale::Factor(f) => f,
            Scale::Voxel(v) => self.loaded.config.backbone.init_voxel_size / v,
        }
    }

    /// Registers `src` onto `tgt`: the transform mapping `src` into `tgt`'s frame. A pose the
    /// correspondences do not support comes back with [`Status::Failed`]; invalid input is an error.
    pub fn register(&self, src: &[[f32; 3]], tgt: &[[f32; 3]]) -> Result<RegistrationResult> {
        self.register_perturbed(src, tgt, |_| {})
    }

    /// [`register`](Self::register) where `perturb` sees both scaled clouds (source first) before
    /// subsampling: evaluation adds its noise there.
    pub(crate) fn register_perturbed(
        &self,
        src: &[[f32; 3]],
        tgt: &[[f32; 3]],
        mut perturb: impl FnMut(&mut [[f32; 3]]),
    ) -> Result<RegistrationResult> {
        check_cloud(src, "source")?;
        check_cloud(tgt, "target")?;
        let t_all = Instant::now();
        let scale = self.scale_for(src, tgt);
        let (mut s_sc, mut t_sc) = (scale_points(src, scale), scale_points(tgt, scale));
        perturb(&mut s_sc);
        perturb(&mut t_sc);
        // the (perturbed) clouds in the caller's units: the classical path, verification and ICP
        let (s_u, t_u) = (scale_points(&s_sc, 1.0 / scale), scale_points(&t_sc, 1.0 / scale));
        let t = Instant::now();
        let verifier = Verifier::new(&s_u, &t_u).ok_or_else(|| {
            Error::InvalidInput("the clouds have no measurable point spacing (all points at one spot?)".into())
        })?;
        let mut verify_s = t.elapsed().as_secs_f64();
        let method = self.options.method;
        let mut candidates: Vec<(Candidate, RegistrationResult)> = Vec::new();
        let mut skipped = Vec::new();
        // auto: the classical path first (rotation invariant, and on 2 cores several times
        // cheaper than the network), the network only when that pose does not verify
        if method != Method::Sgnet {
            let clock = Instant::now();
            match crate::classical::register_fpfh(&s_u, &t_u, verifier.voxel, self.options.normals) {
                Ok(r) => candidates.push(self.candidate(&verifier, Method::Fpfh, clock, r, &mut verify_s)),
                Err(e @ Error::Classical(_)) if method == Method::Auto => skipped.push((Method::Fpfh, e.to_string())),
                Err(e) => return Err(e),
            }
        }
        let accepted =
            candidates.first().is_some_and(|(c, _)| c.verification.confidence >= self.options.accept_confidence);
        if method == Method::Sgnet || (method == Method::Auto && !accepted) {
            let clock = Instant::now();
            match self.register_network(&s_sc, &t_sc, scale) {
                Ok(r) => candidates.push(self.candidate(&verifier, Method::Sgnet, clock, r, &mut verify_s)),
                // auto keeps the classical pose when the network refuses the clouds
                Err(e @ (Error::Pipeline(_) | Error::Pyramid(_))) if !candidates.is_empty() => {
                    skipped.push((Method::Sgnet, e.to_string()))
                }
                Err(e) => return Err(e),
            }
        }
        // the pose the shared verification scores higher (the classical one on a tie: it ran first)
        let best = (0..candidates.len())
            .reduce(|a, b| {
                if candidates[b].0.verification.confidence > candidates[a].0.verification.confidence {
                    b
                } else {
                    a
                }
            })
            .ok_or_else(|| Error::InvalidInput("no registration method ran".into()))?;
        let list: Vec<Candidate> = candidates.iter().map(|(c, _)| c.clone()).collect();
        // stage times of every method that ran
        let network_times = candidates.iter().find(|(c, _)| c.method == Method::Sgnet).map(|(_, r)| r.timings.clone());
        let fpfh_time = candidates.iter().find(|(c, _)| c.method == Method::Fpfh).map_or(0.0, |(c, _)| c.time_s);
        let (winner, mut out) = candidates.swap_remove(best);
        if let Some(t) = network_times {
            out.timings = t;
        }
        out.timings.fpfh = fpfh_time;
        out.method = winner.method;
        out.candidates = list;
        out.skipped = skipped;
        out.verification = winner.verification;
        if self.options.refine == Refine::Icp {
            let v0 = self.loaded.config.backbone.init_voxel_size;
            // ICP at the network's input resolution, or at the classical voxel when the network did not run
            let (v, sc) = if out.method == Method::Sgnet { (v0, scale) } else { (verifier.voxel, 1.0) };
            match refine_icp(&mut out.transform, &s_u, &t_u, v, sc) {
                Ok(res) => {
                    out.refinement = Some(Refinement {
                        fitness: res.fitness,
                        inlier_rmse: res.inlier_rmse,
                        iterations: res.iterations,
                        converged: res.converged,
                    });
                    let t = Instant::now();
                    let after = verifier.verify(&out.transform);
                    verify_s += t.elapsed().as_secs_f64();
                    // ICP that slid off the overlap is undone
                    if after.confidence + 1e-9 >= out.verification.confidence {
                        out.verification = after;
                    } else {
                        out.transform = winner.transform;
                        out.refinement_skipped = Some(format!(
                            "ICP lowered the verified confidence ({:.3} → {:.3}); kept the pose before ICP",
                            out.verification.confidence, after.confidence
                        ));
                    }
                }
                Err(e) => out.refinement_skipped = Some(e.to_string()),
            }
        }
        out.confidence = out.verification.confidence;
        out.timings.verify = verify_s;
        out.timings.total = t_all.elapsed().as_secs_f64();
        let constraint = verifier.constraint();
        out.status = if !out.transform.rotation.iter().chain(out.transform.translation.iter()).all(|v| v.is_finite()) {
            Status::Failed("the pose is not finite".into())
        } else if let Some(sv) =
            Some(verifier.surface_variation()).filter(|&sv| sv > crate::verify::MAX_SURFACE_VARIATION)
        {
            out.confidence = 0.0;
            Status::Failed(format!(
                "the clouds do not look like scanned surfaces (median surface variation {sv:.2} > {:.2}: \
                 points scattered through a volume); nothing to align",
                crate::verify::MAX_SURFACE_VARIATION
            ))
        } else if constraint < crate::verify::MIN_CONSTRAINT {
            out.confidence = 0.0;
            Status::Failed(format!(
                "the target's geometry does not determine a pose (constraint {constraint:.1e} < {:.0e}): \
                 a plane, a line or a surface of revolution can slide or turn onto itself",
                crate::verify::MIN_CONSTRAINT
            ))
        } else if out.confidence < self.options.min_confidence {
            Status::Failed(format!(
                "confidence {:.3} below {:.3}: after the pose only {:.1}% of the clouds overlap within {:.3} \
                 (units of the input); the clouds may not overlap",
                out.confidence,
                self.options.min_confidence,
                100.0 * out.verification.fitness,
                out.verification.overlap.tau
            ))
        } else {
            Status::Ok
        };
        Ok(out)
    }

    /// A method's result as a candidate: its pose verified (polished first under `auto`),
    /// `clock` started with the method; the verification's time is added to `verify_s`.
    fn candidate(
        &self,
        verifier: &Verifier,
        method: Method,
        clock: Instant,
        mut r: RegistrationResult,
        verify_s: &mut f64,
    ) -> (Candidate, RegistrationResult) {
        let t = Instant::now();
        let verification = self.score(verifier, &mut r.transform);
        *verify_s += t.elapsed().as_secs_f64();
        let c = Candidate { method, transform: r.transform, verification, time_s: clock.elapsed().as_secs_f64() };
        (c, r)
    }

    /// The shared verification of a method's pose; `auto` first polishes it (see
    /// [`Verifier::polish`]), so that both methods are compared at their basins' optima and the
    /// kept pose is the polished one. The other methods keep their own pose.
    fn score(&self, verifier: &Verifier, transform: &mut Rigid) -> Verification {
        if self.options.method == Method::Auto {
            let (t, v) = verifier.polish(transform);
            *transform = t;
            v
        } else {
            verifier.verify(transform)
        }
    }

    /// The network and LGR (or SC² on its correspondences) on clouds already scaled by `scale`;
    /// the result in the caller's units.
    fn register_network(&self, s_sc: &[[f32; 3]], t_sc: &[[f32; 3]], scale: f64) -> Result<RegistrationResult> {
        let cfg = &self.loaded.config;
        let v0 = cfg.backbone.init_voxel_size;
        let s_in = prepare_cloud(s_sc, v0);
        let t_in = prepare_cloud(t_sc, v0);
        let r = crate::pipeline::register(&self.loaded.model, cfg, &t_in, &s_in, &self.device)?;
        let mut out = RegistrationResult {
            transform: r.transform,
            confidence: 0.0,
            verification: Verification::default(),
            method: Method::Sgnet,
            candidates: Vec::new(),
            skipped: Vec::new(),
            inlier_ratio: r.confidence,
            status: Status::Ok,
            src_corr_points: r.src_corr_points,
            tgt_corr_points: r.ref_corr_points,
            corr_scores: r.corr_scores,
            num_superpoint_correspondences: r.num_superpoint_correspondences,
            scale,
            input_points: (s_in.len(), t_in.len()),
            superpoints: (r.superpoints[1], r.superpoints[0]),
            refinement: None,
            refinement_skipped: None,
            timings: r.timings,
        };
        if self.options.estimator == Estimator::Sc2 && out.src_corr_points.len() >= 3 {
            let t = Instant::now();
            let sc2 =
                Sc2Pcr::new(Sc2Config { inlier_threshold: cfg.fine_matching.acceptance_radius, ..Default::default() });
            let weights: Vec<f32> = out.corr_scores.clone();
            let est = sc2
                .estimate(&out.src_corr_points, &out.tgt_corr_points, Some(&weights))
                .map_err(|e| Error::InvalidInput(format!("SC² on the network's correspondences: {e}")))?;
            out.transform = est.transform;
            out.inlier_ratio = est.inlier_ratio();
            out.timings.lgr += t.elapsed().as_secs_f64();
        }
        out.transform.translation /= scale;
        let inv = 1.0 / scale as f32;
        for p in out.tgt_corr_points.iter_mut().chain(out.src_corr_points.iter_mut()) {
            for v in p.iter_mut() {
                *v *= inv;
            }
        }
        Ok(out)
    }
}
