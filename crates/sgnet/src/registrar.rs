//! [`Registrar`]: the registration pipeline of SPEC §6.6 behind one call — input checks, scale,
//! input resolution, network, local-to-global registration, optional ICP, a status with reason.

use crate::classical::{judge, Classical};
pub use crate::options::{Estimator, Method, Normals, Options, Refine, Scale, Search, MIN_CONFIDENCE};
use crate::pipeline::{choose_scale, prepare_cloud, scale_points};
pub(crate) use crate::result::rows;
pub use crate::result::{Candidate, Refinement, RegistrationResult, SearchReport, Status};
use crate::verify::{Verification, Verifier};
use crate::weights::{load_model, LoadedModel};
use crate::{Error, Result};
use burn::prelude::Device;
use sgnet_geom::Rigid;
use sgnet_model::config::ModelConfig;
use sgnet_model::geotr::GeoTransformer;
use sgnet_reg::{Estimator as _, Sc2Config, Sc2Pcr};
use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::time::Instant;

type Point = [f32; 3];
type Cloud = Vec<Point>;
/// What evaluation does to both scaled clouds before a registration (its noise).
pub(crate) type Perturb<'a> = dyn FnMut(&mut [Point]) + 'a;

/// The fewest points a cloud may have: the coarsest level needs a patch of neighbours.
pub const MIN_POINTS: usize = 16;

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
    pub fn search(mut self, search: Search) -> Self {
        self.options.search = search;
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
        self.register_perturbed(src, tgt, None)
    }

    /// [`register`](Self::register) where `perturb` sees both scaled clouds (source first) before
    /// subsampling: evaluation adds its noise there.
    pub(crate) fn register_perturbed(
        &self,
        src: &[[f32; 3]],
        tgt: &[[f32; 3]],
        perturb: Option<&mut Perturb<'_>>,
    ) -> Result<RegistrationResult> {
        check_cloud(src, "source")?;
        check_cloud(tgt, "target")?;
        let t_all = Instant::now();
        // the model's scale and the scaled clouds: first where a perturbation (in model units)
        // needs them, else only once the network runs (its bisection grids both clouds ~80 times,
        // a cost the classical path alone never needs)
        let mut scaled: Option<(f64, Cloud, Cloud)> = None;
        let (s_u, t_u): (Cow<[Point]>, Cow<[Point]>) = match perturb {
            Some(perturb) => {
                let scale = self.scale_for(src, tgt);
                let (mut s_sc, mut t_sc) = (scale_points(src, scale), scale_points(tgt, scale));
                perturb(&mut s_sc);
                perturb(&mut t_sc);
                // the perturbed clouds in the caller's units: the classical path, verification and ICP
                let u = (scale_points(&s_sc, 1.0 / scale).into(), scale_points(&t_sc, 1.0 / scale).into());
                scaled = Some((scale, s_sc, t_sc));
                u
            }
            None => (src.into(), tgt.into()),
        };
        let (s_u, t_u) = (&*s_u, &*t_u);
        let t = Instant::now();
        let verifier = Verifier::new(s_u, t_u).ok_or_else(|| {
            Error::InvalidInput("the clouds have no measurable point spacing (all points at one spot?)".into())
        })?;
        let mut verify_s = t.elapsed().as_secs_f64();
        let method = self.options.method;
        let mut candidates: Vec<(Candidate, RegistrationResult)> = Vec::new();
        let mut skipped = Vec::new();
        // every other pose proposed on the way, as rivals to the kept one (with its verification
        // where it was polished and scored)
        let mut proposed: Vec<(Rigid, Option<Verification>)> = Vec::new();
        // auto: the classical path first (rotation invariant, and on 2 cores several times
        // cheaper than the network), the network only when that pose does not verify
        if method != Method::Sgnet {
            let clock = Instant::now();
            match self.classical(s_u, t_u, &verifier, clock, &mut verify_s, &mut proposed) {
                Ok(c) => candidates.push(c),
                Err(e @ Error::Classical(_)) if method == Method::Auto => skipped.push((Method::Fpfh, e.to_string())),
                Err(e) => return Err(e),
            }
        }
        let accepted = candidates.first().is_some_and(|(c, _)| c.verification.settled(self.options.accept_confidence));
        if method == Method::Sgnet || (method == Method::Auto && !accepted) {
            let clock = Instant::now();
            let (scale, s_sc, t_sc) = scaled.get_or_insert_with(|| {
                let scale = self.scale_for(src, tgt);
                (scale, scale_points(src, scale), scale_points(tgt, scale))
            });
            match self.register_network(s_sc, t_sc, *scale) {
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
        let scored = |c: &Candidate| (c.transform, (method == Method::Auto).then_some(c.verification));
        proposed.extend(list.iter().map(scored));
        // stage times of every method that ran
        let network =
            candidates.iter().find(|(c, _)| c.method == Method::Sgnet).map(|(_, r)| (r.timings.clone(), r.superpoints));
        let fpfh_time = candidates.iter().find(|(c, _)| c.method == Method::Fpfh).map_or(0.0, |(c, _)| c.time_s);
        let (winner, mut out) = candidates.swap_remove(best);
        // the network's stage times and superpoints also where the classical pose won
        if let Some((t, superpoints)) = network {
            out.timings = t;
            out.superpoints = superpoints;
        }
        out.timings.fpfh = fpfh_time;
        out.method = winner.method;
        out.candidates = list;
        out.skipped = skipped;
        out.verification = winner.verification;
        let t = Instant::now();
        // the single ICP at the network's input resolution, or at the classical voxel
        let icp_voxel = if out.method == Method::Sgnet {
            (self.loaded.config.backbone.init_voxel_size, scaled.as_ref().map_or(1.0, |x| x.0))
        } else {
            (verifier.voxel, 1.0)
        };
        // auto's poses were polished when they were scored; the other methods' were not
        let polish = method != Method::Auto;
        crate::refine::refine_kept(&mut out, s_u, t_u, &verifier, self.options.refine, icp_voxel, polish);
        out.timings.refine = t.elapsed().as_secs_f64();
        let t = Instant::now();
        out.verification.rival =
            verifier.rival_of(&out.transform, &out.verification, &proposed, self.options.min_confidence);
        verify_s += t.elapsed().as_secs_f64();
        out.confidence = out.verification.reported();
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
            let why = out.verification.discount_reason().unwrap_or_else(|| "the clouds may not overlap".into());
            Status::Failed(format!(
                "confidence {:.3} below {:.3}: {why} ({:.1}% of the clouds overlap within {:.3}, units of the input)",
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

    /// The classical path as a candidate: FPFH + SC², and where that pose verifies below
    /// [`crate::options::SEARCH_BELOW`] the wider search, whose best verified hypothesis
    /// replaces it when it verifies higher.
    fn classical(
        &self,
        src: &[[f32; 3]],
        tgt: &[[f32; 3]],
        verifier: &Verifier,
        clock: Instant,
        verify_s: &mut f64,
        proposed: &mut Vec<(Rigid, Option<Verification>)>,
    ) -> Result<(Candidate, RegistrationResult)> {
        let c = Classical::new(src, tgt, verifier.voxel, self.options.normals)?;
        let (r, alternatives) = c.register()?;
        proposed.extend(alternatives.into_iter().map(|p| (p, None)));
        let (mut cand, mut r) = self.candidate(verifier, Method::Fpfh, clock, r, verify_s);
        let search = self.options.search;
        if cand.verification.confidence >= crate::options::SEARCH_BELOW || search == Search::NONE {
            return Ok((cand, r));
        }
        let t = Instant::now();
        // a failed generator (too few matches) leaves the standard pose standing
        let hyps = c.hypotheses(search).unwrap_or_default();
        // judged polished, so the standard pose is compared polished too
        let standard = if self.options.method == Method::Auto {
            cand.verification.confidence
        } else {
            verifier.polish(&cand.transform).1.confidence
        };
        let mut report = SearchReport { hypotheses: hyps.len(), ..Default::default() };
        let judged = judge(verifier, &hyps);
        proposed.extend(judged.iter().map(|&(p, v, _)| (p, Some(v))));
        // the best polished hypothesis (the first on a tie)
        let best = judged.iter().copied().reduce(|a, b| if b.1.confidence > a.1.confidence { b } else { a });
        if let Some((pose, v, g)) = best {
            (report.polished, report.best_generator, report.best_confidence) = (judged.len(), Some(g), v.confidence);
            if v.confidence > standard {
                let polished = self.options.method == Method::Auto;
                proposed.push((cand.transform, polished.then_some(cand.verification)));
                (cand.transform, cand.verification, r.transform, report.replaced) = (pose, v, pose, true);
            }
        }
        report.time_s = t.elapsed().as_secs_f64();
        r.search = Some(report);
        cand.time_s = clock.elapsed().as_secs_f64();
        Ok((cand, r))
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
            search: None,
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
