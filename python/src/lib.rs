//! Python bindings of the facade (`sgnet::Registrar`, `sgnet::read_cloud`): numpy arrays in and
//! out, the GIL released while registering, library errors as Python exceptions. Results pickle
//! (MessagePack of the facade's serde form, exact to the bit), and the reconstruction's stages
//! and one pairs folder's evaluation are callable one by one for `sgnet.distributed` (issue 29).

use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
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
        write_atomic(&path, BUNDLED)?;
    }
    Ok(path)
}

/// Points of a notebook's page (`_repr_html_`): the page lives inside the notebook file.
const NOTEBOOK_POINTS: usize = 100_000;

/// Writes `bytes` to `path` atomically (a temporary file renamed).
fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> PyResult<()> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes)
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
    /// What its page needs: the clouds as registered, the estimator's inlier radius and the bar.
    page: PageInputs,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct PageInputs {
    src: Vec<[f32; 3]>,
    tgt: Vec<[f32; 3]>,
    inlier_radius: f64,
    min_confidence: f64,
}

impl RegistrationResult {
    fn page_html(
        &self,
        truth: Option<PyReadonlyArray2<'_, f64>>,
        points: usize,
        title: Option<String>,
    ) -> PyResult<String> {
        let p = &self.page;
        let mut view = sgnet::page::RegistrationView {
            title: title.unwrap_or_else(|| "registration".into()),
            source: &p.src,
            target: &p.tgt,
            result: &self.inner,
            inlier_radius: p.inlier_radius,
            min_confidence: p.min_confidence,
            truth: None,
            notes: Vec::new(),
        };
        if let Some(t) = truth {
            let v = t.as_array();
            if v.shape() != [4, 4] {
                return Err(PyValueError::new_err(format!("truth: expected a 4×4 matrix, got shape {:?}", v.shape())));
            }
            let rows: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| v[[i, j]]));
            view.truth = Some(sgnet::Rigid::from_rows(&rows).orthonormalized());
        }
        let (html, _) = view.page(points).and_then(|page| page.html()).map_err(to_py)?;
        Ok(html)
    }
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
    /// The shared verification of the kept pose: a dict with "confidence" (the ranking score),
    /// "reported" (after the flat-overlap, plausibility and rival discounts: `confidence` of the
    /// result before its status guards), "fitness", "fitness_source", "fitness_target",
    /// "inlier_rmse", "tau",
    /// "overlap_thickness" (voxels), "free_space_violation" (None when the target is not one
    /// view from its origin) and "rival" (None, or a dict with the "confidence", "ratio",
    /// "rotation_deg" and "displacement" of the best other proposed pose far from this one).
    #[getter]
    fn verification<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let v = &self.inner.verification;
        let d = PyDict::new(py);
        d.set_item("confidence", v.confidence)?;
        d.set_item("reported", v.reported())?;
        d.set_item("fitness", v.fitness)?;
        d.set_item("fitness_source", v.overlap.fitness_source)?;
        d.set_item("fitness_target", v.overlap.fitness_target)?;
        d.set_item("inlier_rmse", v.overlap.inlier_rmse)?;
        d.set_item("tau", v.overlap.tau)?;
        d.set_item("overlap_thickness", v.overlap_thickness)?;
        d.set_item("free_space_violation", v.free_space_violation)?;
        let rival = match v.rival {
            Some(r) => {
                let x = PyDict::new(py);
                x.set_item("confidence", r.confidence)?;
                x.set_item("ratio", r.ratio)?;
                x.set_item("rotation_deg", r.rotation_deg)?;
                x.set_item("displacement", r.displacement)?;
                Some(x)
            }
            None => None,
        };
        d.set_item("rival", rival)?;
        Ok(d)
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
    /// Writes an interactive page of this registration to `path` (one self-contained HTML file
    /// that opens offline): target and source, before / after (and truth when `truth`, a 4×4
    /// matrix, is given), the correspondences, every candidate's score; at most `points` points.
    #[pyo3(signature = (path, truth=None, points=sgnet::page::DEFAULT_POINTS, title=None))]
    fn to_html(
        &self,
        path: PathBuf,
        truth: Option<PyReadonlyArray2<'_, f64>>,
        points: usize,
        title: Option<String>,
    ) -> PyResult<()> {
        let html = self.page_html(truth, points, title)?;
        write_atomic(&path, html.as_bytes())
    }
    /// The page in a notebook (an iframe; 100,000 points at most).
    fn _repr_html_(&self) -> PyResult<String> {
        Ok(sgnet::page::iframe(&self.page_html(None, NOTEBOOK_POINTS, None)?, 560))
    }
    /// Pickling (and `copy.deepcopy`): the whole result (with its page inputs) as bytes, rebuilt by `_result_from_bytes`.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let bytes = rmp_serde::to_vec_named(&(&self.inner, &self.page))
            .map_err(|e| PyRuntimeError::new_err(format!("pickling: {e}")))?;
        let f = py.import("sgnet._sgnet")?.getattr("_result_from_bytes")?;
        Ok((f, (PyBytes::new(py, &bytes),)))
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
        let view = sgnet::page::RegistrationView::new(&self.inner, &s, &t, &inner);
        let (inlier_radius, min_confidence) = (view.inlier_radius, view.min_confidence);
        let page = PageInputs { src: s, tgt: t, inlier_radius, min_confidence };
        Ok(RegistrationResult { inner, page })
    }

    /// Reconstructs a map from `clouds` (a list of (N, 3) float64 arrays, scan 0 the map frame):
    /// poses, each scan's support, edges and timings as JSON (the Python wrapper turns it into
    /// dicts and arrays). `strict`: scans that rest on one unchecked edge stay unplaced.
    #[pyo3(signature = (clouds, strict=false))]
    fn reconstruct_json(
        &self,
        py: Python<'_>,
        clouds: Vec<PyReadonlyArray2<'_, f64>>,
        strict: bool,
    ) -> PyResult<String> {
        let clouds = clouds_of(&clouds)?;
        let opts = sgnet::ReconstructOptions::default();
        let mut rec = py.detach(|| sgnet::reconstruct(&self.inner, &clouds, &opts, |_, _| {})).map_err(to_py)?;
        if strict {
            rec.unplace_bridge_only();
        }
        Ok(reconstruction_json(&rec))
    }

    /// The reconstruction's edge stage for one pair (`t`: target scan, `s`: source scan) from its
    /// two clouds: the edge as JSON, for `reconstruct_solve_json`.
    fn reconstruct_edge(
        &self,
        py: Python<'_>,
        tgt: PyReadonlyArray2<'_, f64>,
        src: PyReadonlyArray2<'_, f64>,
        t: usize,
        s: usize,
    ) -> PyResult<String> {
        let (tc, sc) = (points(&tgt, "tgt")?, points(&src, "src")?);
        let e = py.detach(|| sgnet::reconstruct::stages::edge(&self.inner, &tc, &sc, (t, s))).map_err(to_py)?;
        serde_json::to_string(&e).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// `sgnet eval --pairs`'s row for the pairs folder `dir`, the `index`-th of the list (its
    /// noise and rotation draws), as JSON.
    #[pyo3(signature = (dir, index, rotate_deg=0.0, noise=0.0, seed=7351))]
    fn evaluate_pair_json(
        &self,
        py: Python<'_>,
        dir: PathBuf,
        index: usize,
        rotate_deg: f64,
        noise: f64,
        seed: u64,
    ) -> PyResult<String> {
        let opts = sgnet::evaluate::EvalOptions { noise, seed, rotate_deg };
        let (row, _) = py
            .detach(|| sgnet::evaluate::evaluate_pair(Some(&self.inner), &dir, index, &opts, &mut ()))
            .map_err(to_py)?;
        serde_json::to_string(&row).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
}

/// The JSON `Registrar.reconstruct_json` returns.
fn reconstruction_json(rec: &sgnet::Reconstruction) -> String {
    serde_json::json!({
        "poses": rec.poses.iter().map(|p| p.map(|p| p.to_rows())).collect::<Vec<_>>(),
        "support": rec.support(),
        "edges": rec.edges,
        "unlinked": rec.unlinked,
        "scan_to_map": rec.map_attempts,
        "max_correspondence_distance": rec.max_correspondence_distance,
        "timings": rec.timings,
    })
    .to_string()
}

fn clouds_of(clouds: &[PyReadonlyArray2<'_, f64>]) -> PyResult<Vec<Vec<[f32; 3]>>> {
    clouds.iter().enumerate().map(|(k, c)| points(c, &format!("clouds[{k}]"))).collect()
}

/// The reconstruction's plan stage: the candidate pairs (target, source) of `clouds`.
#[pyfunction]
fn reconstruct_plan(py: Python<'_>, clouds: Vec<PyReadonlyArray2<'_, f64>>) -> PyResult<Vec<(usize, usize)>> {
    let clouds = clouds_of(&clouds)?;
    let opts = sgnet::ReconstructOptions::default();
    py.detach(|| sgnet::reconstruct::stages::plan(&clouds, &opts)).map_err(to_py)
}

/// The reconstruction's solve stage on the edges of `Registrar.reconstruct_edge` (JSON, any
/// order) under the registrar's confidence bar and normals: `reconstruct_json`'s answer.
#[pyfunction]
#[pyo3(signature = (clouds, edges, min_confidence, normals, strict=false))]
fn reconstruct_solve_json(
    py: Python<'_>,
    clouds: Vec<PyReadonlyArray2<'_, f64>>,
    edges: Vec<String>,
    min_confidence: f64,
    normals: &str,
    strict: bool,
) -> PyResult<String> {
    let clouds = clouds_of(&clouds)?;
    let edges: Vec<sgnet::reconstruct::stages::PairEdge> = edges
        .iter()
        .enumerate()
        .map(|(k, e)| serde_json::from_str(e).map_err(|x| PyValueError::new_err(format!("edges[{k}]: {x}"))))
        .collect::<PyResult<_>>()?;
    let settings = sgnet::Options { min_confidence, normals: normals.parse().map_err(to_py)?, ..Default::default() };
    let opts = sgnet::ReconstructOptions::default();
    let mut rec = py.detach(|| sgnet::reconstruct::stages::solve(&settings, &clouds, &opts, edges)).map_err(to_py)?;
    if strict {
        rec.unplace_bridge_only();
    }
    Ok(reconstruction_json(&rec))
}

/// `sgnet eval`'s summary (pairs, successes, registration recall, mean RRE/RTE over successes) of
/// rows given by their kind ("indoor", "outdoor", "object"), success and errors.
#[pyfunction]
fn summarize_json(kinds: Vec<String>, success: Vec<bool>, rre_deg: Vec<f64>, rte_m: Vec<f64>) -> PyResult<String> {
    if success.len() != kinds.len() || rre_deg.len() != kinds.len() || rte_m.len() != kinds.len() {
        return Err(PyValueError::new_err("summarize: kinds, success, rre_deg and rte_m differ in length"));
    }
    let rows: Vec<sgnet::evaluate::PairResult> = (0..kinds.len())
        .map(|i| {
            let kind = ["indoor", "outdoor", "object"].into_iter().find(|k| *k == kinds[i]).ok_or_else(|| {
                PyValueError::new_err(format!("kind {:?}: expected indoor, outdoor or object", kinds[i]))
            })?;
            Ok(sgnet::evaluate::PairResult {
                name: String::new(),
                kind,
                success: success[i],
                rre_deg: rre_deg[i],
                rte_m: rte_m[i],
                rmse_m: f64::NAN,
                time_s: 0.0,
                confidence: None,
                status: None,
                winner: None,
                verification: None,
                transform: None,
            })
        })
        .collect::<PyResult<_>>()?;
    serde_json::to_string(&sgnet::evaluate::summarize(&rows)).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// A pickled `RegistrationResult` read back.
#[pyfunction]
fn _result_from_bytes(data: &[u8]) -> PyResult<RegistrationResult> {
    let (inner, page) =
        rmp_serde::from_slice(data).map_err(|e| PyValueError::new_err(format!("not a pickled result: {e}")))?;
    Ok(RegistrationResult { inner, page })
}

/// Sets the width of the Rust thread pool of this process (before its first registration):
/// one per Dask worker thread keeps a machine's cores from being oversubscribed. Returns the width
/// in effect (the pool's own where it already ran: its width stays).
#[pyfunction]
fn set_threads(n: usize) -> usize {
    let _ = rayon::ThreadPoolBuilder::new().num_threads(n.max(1)).build_global();
    rayon::current_num_threads()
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
    m.add_function(wrap_pyfunction!(reconstruct_plan, m)?)?;
    m.add_function(wrap_pyfunction!(reconstruct_solve_json, m)?)?;
    m.add_function(wrap_pyfunction!(summarize_json, m)?)?;
    m.add_function(wrap_pyfunction!(_result_from_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(set_threads, m)?)?;
    m.add("RegistrationError", m.py().get_type::<RegistrationError>())?;
    m.add("MIN_POINTS", sgnet::MIN_POINTS)?;
    Ok(())
}
