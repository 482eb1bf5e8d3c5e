//! [`Registrar`]: the registration pipeline of SPEC §6.6 behind one call — input checks, scale,
//! input resolution, network, local-to-global registration, optional ICP, a status with reason.

use crate::pipeline::{choose_scale, prepare_cloud, refine_icp, scale_points, Timings};
use crate::weights::{load_model, LoadedModel};
use crate::{Error, Result};
use burn::prelude::Device;
use sgnet_geom::Rigid;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use std::path::{Path, PathBuf};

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
    pub scale: Scale,
    pub refine: Refine,
    /// Below this confidence the result's status is [`Status::Failed`].
    pub min_confidence: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options { scale: Scale::Auto, refine: Refine::None, min_confidence: 0.1 }
    }
}

/// Whether a registration can be trusted.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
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
#[derive(Debug, Clone, serde::Serialize)]
pub struct Refinement {
    pub fitness: f64,
    pub inlier_rmse: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// The result of [`Registrar::register`]. Points are in the caller's units.
#[derive(Debug, Clone)]
pub struct RegistrationResult {
    /// Maps the source into the target's frame.
    pub transform: Rigid,
    /// Share of the dense correspondences the final pose explains (0..1).
    pub confidence: f64,
    pub status: Status,
    /// Dense correspondences: source points and the target points they match.
    pub src_corr_points: Vec<[f32; 3]>,
    pub tgt_corr_points: Vec<[f32; 3]>,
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
    if !(0.0..=1.0).contains(&o.min_confidence) {
        return Err(Error::InvalidInput(format!("min_confidence {}: expected a value in [0, 1]", o.min_confidence)));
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
        let scale = self.scale_for(src, tgt);
        let cfg = &self.loaded.config;
        let v0 = cfg.backbone.init_voxel_size;
        let (mut s_sc, mut t_sc) = (scale_points(src, scale), scale_points(tgt, scale));
        perturb(&mut s_sc);
        perturb(&mut t_sc);
        let s_in = prepare_cloud(&s_sc, v0);
        let t_in = prepare_cloud(&t_sc, v0);
        let r = crate::pipeline::register(&self.loaded.model, cfg, &t_in, &s_in, &self.device)?;
        let mut out = RegistrationResult {
            transform: r.transform,
            confidence: r.confidence,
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
        out.transform.translation /= scale;
        let inv = 1.0 / scale as f32;
        for p in out.tgt_corr_points.iter_mut().chain(out.src_corr_points.iter_mut()) {
            for v in p.iter_mut() {
                *v *= inv;
            }
        }
        if self.options.refine == Refine::Icp {
            // on the (perturbed) clouds in the caller's units
            let (s_u, t_u) = (scale_points(&s_sc, 1.0 / scale), scale_points(&t_sc, 1.0 / scale));
            match refine_icp(&mut out.transform, &s_u, &t_u, v0, scale) {
                Ok(res) => {
                    out.refinement = Some(Refinement {
                        fitness: res.fitness,
                        inlier_rmse: res.inlier_rmse,
                        iterations: res.iterations,
                        converged: res.converged,
                    })
                }
                Err(e) => out.refinement_skipped = Some(e.to_string()),
            }
        }
        out.status = if out.src_corr_points.len() < 3 {
            Status::Failed("fewer than 3 dense correspondences".into())
        } else if out.confidence < self.options.min_confidence {
            Status::Failed(format!(
                "confidence {:.3} below {:.3}: the pose explains too few correspondences",
                out.confidence, self.options.min_confidence
            ))
        } else {
            Status::Ok
        };
        Ok(out)
    }
}
