//! The one error type of the facade: every failure a caller can act on, each saying what to fix.

/// Why a call into the library failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written, or is not a valid point cloud / transform.
    #[error(transparent)]
    Io(#[from] sgnet_io::Error),
    /// Preprocessing (voxel grids, neighbours) rejected the clouds.
    #[error(transparent)]
    Pyramid(#[from] sgnet_geom::PyramidError),
    /// The clouds do not fit the model's scale (too few or too many superpoints).
    #[error(transparent)]
    Pipeline(#[from] crate::pipeline::PipelineError),
    /// The classical path (FPFH + SC²) cannot describe these clouds (too sparse, a line, too few
    /// correspondences).
    #[error(transparent)]
    Classical(#[from] sgnet_reg::GlobalError),
    /// A configuration name or TOML file is unknown or invalid.
    #[error(transparent)]
    Config(#[from] sgnet_model::config::ConfigError),
    /// A checkpoint is unreadable or does not fit its configuration.
    #[error(transparent)]
    Weights(#[from] sgnet_model::weights::WeightsError),
    /// Training failed.
    #[error(transparent)]
    Train(#[from] sgnet_train::trainer::TrainError),
    /// An argument or an input array is invalid (wrong shape, NaN, too few points, bad option).
    #[error("{0}")]
    InvalidInput(String),
    /// Something this installation does not contain (bundled weights, a backend).
    #[error("{0}")]
    NotAvailable(String),
}

/// `Result` with the facade's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
