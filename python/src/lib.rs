//! Python bindings of the facade (`sgnet::Registrar`, `sgnet::read_cloud`): numpy arrays in and
//! out, the GIL released while registering, library errors as Python exceptions.

use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

create_exception!(_sgnet, RegistrationError, PyRuntimeError, "Registration could not run on these clouds.");

/// The bundled weights, compiled in so that a wheel works away from its source tree.
const BUNDLED: &[u8] = include_bytes!("../../assets/weights/sgnet-small.safetensors");

/// The bundled weights on disk: the source tree's file, else the compiled-in copy written once
/// to a cache folder (atomically, named by its size and hash).
fn bundled_path() -> PyResult<PathBuf> {
    if let Some(p) = sgnet::bundled_weights() {
        return Ok(p);
    }
    let hash = BUNDLED.iter().fold(0xcbf29ce484222325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100000001b3));
    let dir = std::env::temp_dir().join(format!("sgnet-weights-{hash:016x}"));
    let path = dir.join("sgnet-small.safetensors");
    if std::fs::metadata(&path).map(|m| m.len() as usize).ok() != Some(BUNDLED.len()) {
        std::fs::create_dir_all(&dir).map_err(|e| PyOSError::new_err(format!("{}: {e}", dir.display())))?;
        write_bundled(&path)?;
    }
    Ok(path)
}

fn write_bundled(path: &std::path::Path) -> PyResult<()> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, BUNDLED)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| PyOSError::new_err(format!("{}: {e}", path.display())))
}

/// Library errors as the Python exceptions a caller expects.
fn to_py(e: sgnet::Error) -> PyErr {
    let msg = e.to_string();
    match &e {
        sgnet::Error::InvalidInput(_) | sgnet::Error::Config(_) | sgnet::Error::Weights(_) => {
            PyValueError::new_err(msg)
        }
        sgnet::Error::Io(io) => {
            let not_found = std::error::Error::source(io)
                .and_then(|s| s.downcast_ref::<std::io::Error>())
                .is_some_and(|s| s.kind() == std::io::ErrorKind::NotFound);
            if not_found {
                PyFileNotFoundError::new_err(msg)
            } else if std::error::Error::source(io).is_some_and(|s| s.is::<std::io::Error>()) {
                PyOSError::new_err(msg)
            } else {
                // a file that is not a valid cloud
                PyValueError::new_err(msg)
            }
        }
        _ => RegistrationError::new_err(msg),
    }
}

/// An (N, 3) float64 array as points; ValueError for anything else.
fn points(a: &PyReadonlyArray2<'_, f64>, name: &str) -> PyResult<Vec<[f32; 3]>> {
    let shape = a.shape();
    if shape[1] != 3 {
        return Err(PyValueError::new_err(format!("{name}: expected an (N, 3) array, got shape {shape:?}")));
    }
    let v = a.as_array();
    Ok(v.rows().into_iter().map(|r| [r[0] as f32, r[1] as f32, r[2] as f32]).collect())
}

fn to_array<'py>(py: Python<'py>, pts: &[[f32; 3]]) -> Bound<'py, PyArray2<f64>> {
    let flat: Vec<f64> = pts.iter().flat_map(|p| p.iter().map(|&x| x as f64)).collect();
    let arr = Array2::from_shape_vec((pts.len(), 3), flat).expect("n × 3 values");
    PyArray2::from_owned_array(py, arr)
}

/// The result of `Registrar.register`.
#[pyclass(frozen, module = "sgnet._sgnet")]
struct RegistrationResult {
    inner: sgnet::RegistrationResult,
}

#[pymethods]
impl RegistrationResult {
    /// 4×4 float64 matrix mapping the source into the target's frame.
    #[getter]
    fn transform<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let m = self.inner.matrix();
        let arr = Array2::from_shape_fn((4, 4), |(i, j)| m[i][j]);
        PyArray2::from_owned_array(py, arr)
    }
    /// The shared verification of the final pose on the two clouds (0..1), the same measure for
    /// every method.
    #[getter]
    fn confidence(&self) -> f64 {
        self.inner.confidence
    }
    /// The method whose pose was kept: "sgnet" or "fpfh".
    #[getter]
    fn method(&self) -> &'static str {
        self.inner.method.as_str()
    }
    /// Every method that ran: a list of dicts with "method", "confidence", "fitness",
    /// "inlier_rmse", "transform" (4×4 nested lists) and "time_s".
    #[getter]
    fn candidates<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.inner
            .candidates
            .iter()
            .map(|c| {
                let d = PyDict::new(py);
                d.set_item("method", c.method.as_str())?;
                d.set_item("confidence", c.verification.confidence)?;
                d.set_item("fitness", c.verification.fitness)?;
                d.set_item("inlier_rmse", c.verification.overlap.inlier_rmse)?;
                d.set_item("transform", c.transform.to_rows().iter().map(|r| r.to_vec()).collect::<Vec<_>>())?;
                d.set_item("time_s", c.time_s)?;
                Ok(d)
            })
            .collect()
    }
    /// "ok" or "failed".
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status.as_str()
    }
    /// Why the status is "failed" (None when ok).
    #[getter]
    fn failure_reason(&self) -> Option<String> {
        self.inner.status.reason().map(str::to_string)
    }
    /// (source points, target points): two (M, 3) float64 arrays, row i matching row i.
    #[getter]
    fn correspondences<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>) {
        (to_array(py, &self.inner.src_corr_points), to_array(py, &self.inner.tgt_corr_points))
    }
    /// Matching score of each correspondence, (M,) float32.
    #[getter]
    fn scores<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_vec(py, self.inner.corr_scores.clone())
    }
    /// Seconds per stage ("preprocess", "backbone", ..., "lgr", "total").
    #[getter]
    fn timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let v = serde_json::to_value(&self.inner.timings).unwrap_or_default();
        for (k, x) in v.as_object().into_iter().flatten() {
            if let Some(f) = x.as_f64() {
                d.set_item(k, f)?;
            }
        }
        Ok(d)
    }
    /// The factor both clouds were multiplied by before the network.
    #[getter]
    fn scale(&self) -> f64 {
        self.inner.scale
    }
    #[getter]
    fn num_superpoint_correspondences(&self) -> usize {
        self.inner.num_superpoint_correspondences
    }
    fn __repr__(&self) -> String {
        format!(
            "RegistrationResult(status={:?}, method={:?}, confidence={:.3}, correspondences={})",
            self.inner.status.as_str(),
            self.inner.method.as_str(),
            self.inner.confidence,
            self.inner.src_corr_points.len()
        )
    }
}

/// Registers point clouds with a loaded model (bundled weights by default).
#[pyclass(frozen, module = "sgnet._sgnet")]
struct Registrar {
    inner: sgnet::Registrar,
}

#[pymethods]
impl Registrar {
    #[new]
    #[pyo3(signature = (weights=None, config=None, refine="fine", backend="flex", scale=None, min_confidence=sgnet::MIN_CONFIDENCE, method="auto", estimator="lgr", normals="centroid"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        weights: Option<PathBuf>,
        config: Option<String>,
        refine: &str,
        backend: &str,
        scale: Option<f64>,
        min_confidence: f64,
        method: &str,
        estimator: &str,
        normals: &str,
    ) -> PyResult<Self> {
        let weights = match weights {
            Some(w) => w,
            None => bundled_path()?,
        };
        let refine: sgnet::Refine = refine.parse().map_err(to_py)?;
        let method: sgnet::Method = method.parse().map_err(to_py)?;
        let estimator: sgnet::Estimator = estimator.parse().map_err(to_py)?;
        let normals: sgnet::Normals = normals.parse().map_err(to_py)?;
        let scale = match scale {
            None => sgnet::Scale::Auto,
            Some(f) => sgnet::Scale::Factor(f),
        };
        let mut b = sgnet::Registrar::builder()
            .weights(weights)
            .refine(refine)
            .method(method)
            .estimator(estimator)
            .normals(normals)
            .backend(backend)
            .scale(scale)
            .min_confidence(min_confidence);
        if let Some(c) = config {
            b = b.config(c);
        }
        let inner = py.detach(|| b.build()).map_err(to_py)?;
        Ok(Registrar { inner })
    }

    /// The configuration's name (e.g. "sgnet-small").
    #[getter]
    fn config(&self) -> String {
        self.inner.config().name.clone()
    }

    /// Registers `src` onto `tgt` ((N, 3) float64 arrays): the pose mapping `src` into `tgt`'s frame.
    fn register(
        &self,
        py: Python<'_>,
        src: PyReadonlyArray2<'_, f64>,
        tgt: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<RegistrationResult> {
        let (s, t) = (points(&src, "src")?, points(&tgt, "tgt")?);
        let inner = py.detach(|| self.inner.register(&s, &t)).map_err(to_py)?;
        Ok(RegistrationResult { inner })
    }

    /// Reconstructs a map from `clouds` (a list of (N, 3) float64 arrays, scan 0 the map frame):
    /// poses, edges and timings as JSON (the Python wrapper turns it into dicts and arrays).
    fn reconstruct_json(&self, py: Python<'_>, clouds: Vec<PyReadonlyArray2<'_, f64>>) -> PyResult<String> {
        let clouds: Vec<Vec<[f32; 3]>> =
            clouds.iter().enumerate().map(|(k, c)| points(c, &format!("clouds[{k}]"))).collect::<PyResult<_>>()?;
        let opts = sgnet::ReconstructOptions::default();
        let rec = py.detach(|| sgnet::reconstruct(&self.inner, &clouds, &opts, |_, _| {})).map_err(to_py)?;
        let v = serde_json::json!({
            "poses": rec.poses.iter().map(|p| p.map(|p| p.to_rows())).collect::<Vec<_>>(),
            "edges": rec.edges,
            "unlinked": rec.unlinked,
            "scan_to_map": rec.map_attempts,
            "max_correspondence_distance": rec.max_correspondence_distance,
            "timings": rec.timings,
        });
        Ok(v.to_string())
    }
}

/// Reads a point cloud file (PLY, PCD, NPY, .pth, KITTI .bin, XYZ/TXT/CSV) as an (N, 3) float64 array.
#[pyfunction]
#[pyo3(signature = (path, drop_invalid=false))]
fn read_cloud<'py>(py: Python<'py>, path: PathBuf, drop_invalid: bool) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let pts = py
        .detach(|| if drop_invalid { sgnet::read_cloud_dropping_invalid(&path) } else { sgnet::read_cloud(&path) })
        .map_err(to_py)?;
    Ok(to_array(py, &pts))
}

#[pymodule]
fn _sgnet(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Registrar>()?;
    m.add_class::<RegistrationResult>()?;
    m.add_function(wrap_pyfunction!(read_cloud, m)?)?;
    m.add("RegistrationError", m.py().get_type::<RegistrationError>())?;
    m.add("MIN_POINTS", sgnet::MIN_POINTS)?;
    Ok(())
}
