//! The GeoTransformer configuration (SPEC §2.1, §4–§7; GeoTransformer's `config.py`), read from TOML
//! with 3DMatch defaults: a file names only what differs, unknown keys are errors.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BackboneConfig {
    pub num_stages: usize,
    pub init_voxel_size: f64,
    pub kernel_size: usize,
    pub base_radius: f64,
    pub base_sigma: f64,
    pub group_norm: usize,
    pub input_dim: usize,
    pub init_dim: usize,
    pub output_dim: usize,
    /// What each input point carries into the first KPConv: `ones` (GeoTransformer: a constant),
    /// `shape` (rotation-invariant local shape features, `input_dim` = 7) or `fpfh` (each point's
    /// FPFH in unit blocks, `input_dim` = 33).
    pub input_features: InputFeatures,
}

/// Per-point inputs of the backbone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputFeatures {
    #[default]
    Ones,
    Shape,
    Fpfh,
}

impl InputFeatures {
    /// The `backbone.input_dim` these inputs need; None: any (ones).
    pub fn required_dim(self) -> Option<usize> {
        match self {
            InputFeatures::Ones => None,
            InputFeatures::Shape => Some(sgnet_geom::SHAPE_FEATURES),
            InputFeatures::Fpfh => Some(sgnet_geom::FPFH_DIM),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            InputFeatures::Ones => "ones",
            InputFeatures::Shape => "shape",
            InputFeatures::Fpfh => "fpfh",
        }
    }
}

impl Default for BackboneConfig {
    fn default() -> Self {
        BackboneConfig {
            num_stages: 4,
            init_voxel_size: 0.025,
            kernel_size: 15,
            base_radius: 2.5,
            base_sigma: 2.0,
            group_norm: 32,
            input_dim: 1,
            init_dim: 64,
            output_dim: 256,
            input_features: InputFeatures::Ones,
        }
    }
}

impl BackboneConfig {
    pub fn init_radius(&self) -> f64 {
        self.base_radius * self.init_voxel_size
    }
    pub fn init_sigma(&self) -> f64 {
        self.base_sigma * self.init_voxel_size
    }
    /// Width of the coarsest (superpoint) features: init_dim · 2^S.
    pub fn coarse_dim(&self) -> usize {
        self.init_dim << self.num_stages
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BlockKind {
    #[serde(rename = "self")]
    SelfAttention,
    Cross,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AngleReduction {
    Max,
    Mean,
}

/// How the geometric structure embedding is evaluated (SPEC §5.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EmbeddingMode {
    /// SinEmb(x)·W + b evaluated for every pair, as the reference does.
    Exact,
    /// The same function of a scalar, tabulated per forward pass at step 1/512 and linearly
    /// interpolated (error ≤ h²/8·max|g''| ≈ 4e-6; gradients reach W through the table).
    Table,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeoTransformerConfig {
    pub input_dim: usize,
    pub hidden_dim: usize,
    pub output_dim: usize,
    pub num_heads: usize,
    pub blocks: Vec<BlockKind>,
    pub sigma_d: f64,
    pub sigma_a: f64,
    pub angle_k: usize,
    pub reduction_a: AngleReduction,
    pub embedding: EmbeddingMode,
}

impl Default for GeoTransformerConfig {
    fn default() -> Self {
        use BlockKind::*;
        GeoTransformerConfig {
            input_dim: 1024,
            hidden_dim: 256,
            output_dim: 256,
            num_heads: 4,
            blocks: vec![SelfAttention, Cross, SelfAttention, Cross, SelfAttention, Cross],
            sigma_d: 0.2,
            sigma_a: 15.0,
            angle_k: 3,
            reduction_a: AngleReduction::Max,
            embedding: EmbeddingMode::Table,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MatchingConfig {
    /// GT patch matching radius (SPEC §6.2).
    pub ground_truth_matching_radius: f64,
    /// K points per patch (SPEC §6.1).
    pub num_points_in_patch: usize,
    pub num_sinkhorn_iterations: usize,
    /// Superpoint correspondences kept (SPEC §6.3).
    pub num_correspondences: usize,
    pub dual_normalization: bool,
    /// Training targets (SPEC §6.4).
    pub num_targets: usize,
    pub overlap_threshold: f64,
}

impl Default for MatchingConfig {
    fn default() -> Self {
        MatchingConfig {
            ground_truth_matching_radius: 0.05,
            num_points_in_patch: 64,
            num_sinkhorn_iterations: 100,
            num_correspondences: 256,
            dual_normalization: true,
            num_targets: 128,
            overlap_threshold: 0.1,
        }
    }
}

/// Local-to-global registration (SPEC §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FineMatchingConfig {
    pub topk: usize,
    pub acceptance_radius: f64,
    pub mutual: bool,
    pub confidence_threshold: f64,
    pub use_dustbin: bool,
    pub use_global_score: bool,
    pub correspondence_threshold: usize,
    pub correspondence_limit: Option<usize>,
    pub num_refinement_steps: usize,
}

impl Default for FineMatchingConfig {
    fn default() -> Self {
        FineMatchingConfig {
            topk: 3,
            acceptance_radius: 0.1,
            mutual: true,
            confidence_threshold: 0.05,
            use_dustbin: false,
            use_global_score: false,
            correspondence_threshold: 3,
            correspondence_limit: None,
            num_refinement_steps: 5,
        }
    }
}

/// A whole GEO-mode model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    pub name: String,
    pub backbone: BackboneConfig,
    pub geotransformer: GeoTransformerConfig,
    pub matching: MatchingConfig,
    pub fine_matching: FineMatchingConfig,
    /// Per-level neighbour limits (SPEC §2.4).
    pub neighbor_limits: Vec<usize>,
    /// SGNet's modules (SPEC §12); all off = GeoTransformer.
    pub sgn: crate::sgn::SgnConfig,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            name: "3dmatch".into(),
            backbone: BackboneConfig::default(),
            geotransformer: GeoTransformerConfig::default(),
            matching: MatchingConfig::default(),
            fine_matching: FineMatchingConfig::default(),
            neighbor_limits: vec![38, 36, 36, 38],
            sgn: crate::sgn::SgnConfig::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("{path}: {source}")]
    Parse { path: String, source: toml::de::Error },
    #[error("{path}: {msg}")]
    Invalid { path: String, msg: String },
    #[error("unknown configuration {0:?}; use one of 3dmatch, kitti, small, sgnet-3dmatch, sgnet-kitti, sgnet-small, or a path to a .toml file")]
    Unknown(String),
}

const BUILTIN: &[(&str, &str)] = &[
    ("3dmatch", include_str!("../../../configs/3dmatch.toml")),
    ("kitti", include_str!("../../../configs/kitti.toml")),
    ("small", include_str!("../../../configs/small.toml")),
    ("sgnet-3dmatch", include_str!("../../../configs/sgnet-3dmatch.toml")),
    ("sgnet-kitti", include_str!("../../../configs/sgnet-kitti.toml")),
    ("sgnet-small", include_str!("../../../configs/sgnet-small.toml")),
];

impl ModelConfig {
    /// The superpoint voxel: v₀ · 2^(stages − 1).
    pub fn superpoint_voxel(&self) -> f64 {
        self.backbone.init_voxel_size * (1u64 << (self.backbone.num_stages - 1)) as f64
    }

    /// The names of the built-in configurations (`configs/*.toml`).
    pub fn builtin_names() -> impl Iterator<Item = &'static str> {
        BUILTIN.iter().map(|(n, _)| *n)
    }

    /// Parses TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: ModelConfig =
            toml::from_str(text).map_err(|source| ConfigError::Parse { path: origin.into(), source })?;
        cfg.validate().map_err(|msg| ConfigError::Invalid { path: origin.into(), msg })?;
        Ok(cfg)
    }

    /// A built-in name (`3dmatch`, `kitti`, `small`) or a TOML file.
    pub fn load(name_or_path: &str) -> Result<Self, ConfigError> {
        if let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_toml(text, name_or_path);
        }
        let p = std::path::Path::new(name_or_path);
        if p.extension().is_some_and(|e| e == "toml") || p.exists() {
            let text =
                std::fs::read_to_string(p).map_err(|source| ConfigError::Read { path: name_or_path.into(), source })?;
            return Self::from_toml(&text, name_or_path);
        }
        Err(ConfigError::Unknown(name_or_path.into()))
    }

    pub fn validate(&self) -> Result<(), String> {
        let b = &self.backbone;
        if b.num_stages < 2 {
            return Err("backbone.num_stages must be at least 2".into());
        }
        if self.neighbor_limits.len() != b.num_stages {
            return Err(format!("neighbor_limits needs {} entries (one per stage)", b.num_stages));
        }
        if let Some(dim) = b.input_features.required_dim().filter(|&d| d != b.input_dim) {
            return Err(format!(
                "backbone.input_features = \"{}\" needs backbone.input_dim = {dim}",
                b.input_features.name()
            ));
        }
        if b.group_norm == 0 || !(b.init_dim / 2).is_multiple_of(b.group_norm) {
            return Err(format!("group_norm {} must divide the bottleneck width {}", b.group_norm, b.init_dim / 2));
        }
        let g = &self.geotransformer;
        let want = b.coarse_dim() + if self.sgn.use_hse { self.sgn.hse.dim } else { 0 };
        if g.input_dim != want {
            return Err(format!(
                "geotransformer.input_dim {} must equal init_dim·2^num_stages{} = {want}",
                g.input_dim,
                if self.sgn.use_hse { " + sgn.hse.dim" } else { "" }
            ));
        }
        if g.num_heads == 0 || !g.hidden_dim.is_multiple_of(g.num_heads) || !g.hidden_dim.is_multiple_of(2) {
            return Err("geotransformer.hidden_dim must be even and divisible by num_heads".into());
        }
        Ok(())
    }

    /// The preprocessing geometry this model expects.
    pub fn pyramid(&self) -> sgnet_geom::PyramidConfig {
        sgnet_geom::PyramidConfig {
            num_stages: self.backbone.num_stages,
            init_voxel_size: self.backbone.init_voxel_size,
            init_radius: self.backbone.init_radius(),
            neighbor_limits: self.neighbor_limits.clone(),
            voxel_order: sgnet_geom::VoxelOrder::Reference,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_config_loads_and_validates() {
        for (name, _) in BUILTIN {
            let c = ModelConfig::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(&c.name, name);
        }
        let k = ModelConfig::load("sgnet-kitti").unwrap();
        assert_eq!((k.backbone.coarse_dim(), k.geotransformer.input_dim), (2048, 3072));
        assert_eq!(k.matching.ground_truth_matching_radius, 0.3);
    }

    #[test]
    fn partial_files_and_typos() {
        let c = ModelConfig::from_toml(
            "[backbone]\ninit_dim = 16\ngroup_norm = 8\n[geotransformer]\ninput_dim = 256\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.backbone.output_dim, 256, "unnamed keys keep the 3DMatch defaults");
        let e = ModelConfig::from_toml("[backbone]\ninit_dimm = 16\n", "t").unwrap_err();
        assert!(e.to_string().contains("init_dimm"), "{e}");
        let e = ModelConfig::from_toml("neighbor_limits = [1, 2]\n", "t").unwrap_err();
        assert!(e.to_string().contains("neighbor_limits"), "{e}");
        let e = ModelConfig::from_toml("[backbone]\ninput_features = \"shape\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("input_dim = 7"), "{e}");
        let e = ModelConfig::from_toml("[backbone]\ninput_features = \"fpfh\"\ninput_dim = 7\n", "t").unwrap_err();
        assert!(e.to_string().contains("input_dim = 33"), "{e}");
        let c = ModelConfig::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/sgnet-small-fpfh.toml")).unwrap();
        assert_eq!((c.backbone.input_features, c.backbone.input_dim), (InputFeatures::Fpfh, 33));
        let e = ModelConfig::from_toml("[backbone]\ninput_features = \"normals\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("normals"), "{e}");
        let c = ModelConfig::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/small-shape.toml")).unwrap();
        assert_eq!(c.backbone.input_features, InputFeatures::Shape);
        assert_eq!(ModelConfig::load("small").unwrap().backbone.input_features, InputFeatures::Ones);
        let e = ModelConfig::from_toml("[sgn]\nuse_hse = true\n", "t").unwrap_err();
        assert!(e.to_string().contains("sgn.hse.dim"), "{e}");
    }
}
