//! `vigil.VlmMonitor`, `vigil.Sentinel` and `vigil.JointCalibration`: the VLM task-progress monitor
//! and STAC OR VLM from Python, over the same backends, configuration file and API-key handling as the
//! CLI (`VIGIL_VLM_API_KEY`, else `OPENAI_API_KEY` / `ANTHROPIC_API_KEY`; a key is never logged,
//! recorded or shown).
//!
//! Verdicts come back as plain dicts (the JSON of `vigil_monitor::VlmVerdict`, the records the CLI
//! writes with `--vlm-record`).

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use numpy::{PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use vigil_models::{VisionLanguageModel, VlmImage};
use vigil_monitor::{
    Detector, Frame, JointCalibration, PromptTemplate, Sentinel, StacDetector, VlmFileConfig,
    VlmMonitor, VlmOverrides, VlmVerdict,
};

use crate::arrays::{self, Dim};
use crate::error::{self, BindingError};
use crate::monitor::{PyCalibration, PyStacDetector, PyVerdict};

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

/// A frame argument as the PNG the backends send: PNG bytes as given, or a uint8 `[H, W, 3]` (RGB) or
/// `[H, W, 4]` (RGBA) array encoded.
fn frame_image(frame: &Bound<'_, PyAny>, argument: &str) -> PyResult<VlmImage> {
    if let Ok(bytes) = frame.cast::<PyBytes>() {
        let bytes = bytes.as_bytes();
        if !bytes.starts_with(PNG_MAGIC) {
            return Err(BindingError::argument(
                argument,
                format!(
                    "expected PNG bytes (they start with \\x89PNG), got {} bytes starting {:?}",
                    bytes.len(),
                    &bytes[..bytes.len().min(8)]
                ),
            )
            .into());
        }
        return Ok(VlmImage::png(bytes.to_vec()));
    }
    let array: PyReadonlyArrayDyn<'_, u8> = arrays::borrow(
        frame,
        argument,
        "uint8",
        &[Dim::Any("H"), Dim::Any("W"), Dim::Any("C")],
    )?;
    let shape = array.shape().to_vec();
    let (h, w, c) = (shape[0], shape[1], shape[2]);
    let colour = match c {
        3 => png::ColorType::Rgb,
        4 => png::ColorType::Rgba,
        _ => {
            return Err(BindingError::argument(
                argument,
                format!(
                    "expected 3 (RGB) or 4 (RGBA) channels, got shape {}",
                    arrays::shape_str(&shape)
                ),
            )
            .into());
        }
    };
    let (Ok(width), Ok(height)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(BindingError::argument(argument, "image too large").into());
    };
    if w == 0 || h == 0 {
        return Err(BindingError::argument(
            argument,
            format!(
                "expected a non-empty image, got shape {}",
                arrays::shape_str(&shape)
            ),
        )
        .into());
    }
    let pixels = arrays::slice(&array, argument)?;
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(colour);
        encoder.set_depth(png::BitDepth::Eight);
        let encoded = encoder
            .write_header()
            .and_then(|mut writer| writer.write_image_data(pixels));
        encoded
            .map_err(|e| BindingError::argument(argument, format!("PNG encoding failed: {e}")))?;
    }
    Ok(VlmImage::png(out))
}

fn verdicts_to_py(py: Python<'_>, verdicts: &[VlmVerdict]) -> PyResult<Vec<Py<PyAny>>> {
    let json = py.import("json")?;
    verdicts
        .iter()
        .map(|v| {
            let text = serde_json::to_string(v).expect("VlmVerdict serialises");
            Ok(json.call_method1("loads", (text,))?.unbind())
        })
        .collect()
}

fn json_to_py(py: Python<'_>, value: &serde_json::Value) -> PyResult<Py<PyAny>> {
    Ok(py
        .import("json")?
        .call_method1("loads", (value.to_string(),))?
        .unbind())
}

/// The VLM task-progress monitor (thesis ch. 2): it keeps the episode's frames, queries the VLM on its
/// schedule from worker threads (never blocking the caller) and returns each completed query's
/// verdict.
///
/// `config`: a TOML file with `[backend]` and `[monitor]` tables, as `vigil rollout --vlm-config`
/// reads; the keyword arguments override it as the CLI's `--vlm-*` flags do (`backend`: `"openai"`,
/// any OpenAI-compatible server, or `"anthropic"`). `task` / `time_limit_secs` describe the task to
/// the prompts (default PushT's). The API key is read from the environment.
#[pyclass(name = "VlmMonitor", module = "vigil")]
pub struct PyVlmMonitor {
    inner: Mutex<Option<VlmMonitor>>,
    describe: serde_json::Value,
    control_period_secs: f64,
    step: usize,
}

/// The object's lock without waiting: a thread that blocked here would hold the GIL while the
/// holder, its GIL released, waits to take it back.
fn try_lock<'m, T>(mutex: &'m Mutex<T>, what: &str) -> PyResult<MutexGuard<'m, T>> {
    mutex.try_lock().map_err(|e| match e {
        std::sync::TryLockError::WouldBlock => PyRuntimeError::new_err(format!(
            "this {what} is in use by another thread: one thread at a time"
        )),
        std::sync::TryLockError::Poisoned(_) => {
            PyRuntimeError::new_err(format!("this {what}'s lock is poisoned (a call panicked)"))
        }
    })
}

fn taken(what: &str) -> PyErr {
    PyRuntimeError::new_err(format!(
        "this {what} was moved into a vigil.Sentinel: use the Sentinel"
    ))
}

#[allow(clippy::too_many_arguments, clippy::needless_pass_by_value)]
fn build_monitor(
    config: Option<PathBuf>,
    backend: Option<&str>,
    base_url: Option<String>,
    model: Option<String>,
    templates: Option<Vec<String>>,
    task: Option<String>,
    time_limit_secs: Option<f64>,
    schedule: (Option<usize>, Option<f64>, Option<Vec<f64>>, Option<bool>),
    frame_stride: Option<usize>,
    max_requests: Option<u64>,
    timeout_secs: Option<f64>,
    unparseable_as_failure: bool,
) -> PyResult<(VlmMonitor, serde_json::Value)> {
    let file: VlmFileConfig = match &config {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| error::io(path, &e))?;
            toml::from_str(&text)
                .map_err(|e| BindingError::argument("config", format!("{}: {e}", path.display())))?
        }
        None => VlmFileConfig::default(),
    };
    let backend = backend
        .map(|name| {
            name.parse()
                .map_err(|e| BindingError::argument("backend", format!("{name:?}: {e}")))
        })
        .transpose()?;
    let templates = templates
        .map(|names| {
            names
                .iter()
                .map(|n| {
                    PromptTemplate::from_name(n).map_err(|e| BindingError::argument("templates", e))
                })
                .collect::<Result<Vec<_>, _>>()
        })
        .transpose()?;
    let (every_inference_steps, every_secs, at_fractions, end_query) = schedule;
    let overrides = VlmOverrides {
        backend,
        base_url,
        model,
        max_requests,
        timeout_secs,
        templates,
        every_inference_steps,
        every_secs,
        at_fractions,
        end_query,
        frame_stride,
        unparseable_as_failure,
    };
    let (backend, mut monitor) = overrides.apply(file);
    if let Some(description) = task {
        monitor.task.description = description;
    }
    if let Some(limit) = time_limit_secs {
        monitor.task.time_limit_secs = limit;
    }
    monitor.validate().map_err(|e| error::monitor(&e))?;
    let model: Arc<dyn VisionLanguageModel> =
        Arc::from(vigil_models::connect(&backend).map_err(|e| error::models(&e))?);
    let describe = serde_json::json!({
        "model": model.name(),
        "backend": backend,
        "monitor": monitor,
        "frame_px": serde_json::Value::Null,
    });
    let monitor = VlmMonitor::new(model, monitor).map_err(|e| error::monitor(&e))?;
    Ok((monitor, describe))
}

impl PyVlmMonitor {
    fn lock(&self) -> PyResult<MutexGuard<'_, Option<VlmMonitor>>> {
        try_lock(&self.inner, "VlmMonitor")
    }

    fn with<T>(&self, f: impl FnOnce(&mut VlmMonitor) -> T) -> PyResult<T> {
        let mut guard = self.lock()?;
        let monitor = guard.as_mut().ok_or_else(|| taken("VlmMonitor"))?;
        Ok(f(monitor))
    }
}

#[pymethods]
impl PyVlmMonitor {
    #[new]
    #[pyo3(signature = (config = None, *, backend = None, base_url = None, model = None, templates = None, task = None, time_limit_secs = None, every_inference_steps = None, every_secs = None, at_fractions = None, end_query = None, frame_stride = None, max_requests = None, timeout_secs = None, unparseable_as_failure = false, control_period_secs = 0.1))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        config: Option<PathBuf>,
        backend: Option<&str>,
        base_url: Option<String>,
        model: Option<String>,
        templates: Option<Vec<String>>,
        task: Option<String>,
        time_limit_secs: Option<f64>,
        every_inference_steps: Option<usize>,
        every_secs: Option<f64>,
        at_fractions: Option<Vec<f64>>,
        end_query: Option<bool>,
        frame_stride: Option<usize>,
        max_requests: Option<u64>,
        timeout_secs: Option<f64>,
        unparseable_as_failure: bool,
        control_period_secs: f64,
    ) -> PyResult<Self> {
        if !(control_period_secs.is_finite() && control_period_secs > 0.0) {
            return Err(BindingError::argument(
                "control_period_secs",
                format!("expected a positive number, got {control_period_secs}"),
            )
            .into());
        }
        let (monitor, describe) = build_monitor(
            config,
            backend,
            base_url,
            model,
            templates,
            task,
            time_limit_secs,
            (every_inference_steps, every_secs, at_fractions, end_query),
            frame_stride,
            max_requests,
            timeout_secs,
            unparseable_as_failure,
        )?;
        Ok(Self {
            inner: Mutex::new(Some(monitor)),
            describe,
            control_period_secs,
            step: 0,
        })
    }

    /// Feeds this inference step's frame (uint8 `[H, W, 3]` / `[H, W, 4]` or PNG bytes); issues the
    /// queries the schedule wants without waiting and returns the verdicts completed since the last
    /// call. `env_step` defaults to the inference step, `elapsed_secs` to `env_step` times the control
    /// period.
    #[pyo3(signature = (frame, *, env_step = None, elapsed_secs = None))]
    fn observe(
        &mut self,
        py: Python<'_>,
        frame: &Bound<'_, PyAny>,
        env_step: Option<usize>,
        elapsed_secs: Option<f64>,
    ) -> PyResult<Vec<Py<PyAny>>> {
        let frame = make_frame(
            frame,
            self.step,
            env_step,
            elapsed_secs,
            self.control_period_secs,
        )?;
        let verdicts = self.with(|m| py.detach(|| m.observe(frame)))?;
        self.step += 1;
        verdicts_to_py(py, &verdicts)
    }

    /// The verdicts completed since the last call, without waiting.
    fn poll(&self, py: Python<'_>) -> PyResult<Vec<Py<PyAny>>> {
        let verdicts = self.with(VlmMonitor::poll)?;
        verdicts_to_py(py, &verdicts)
    }

    /// Ends the episode: issues the end-of-episode query (when the schedule has one) and returns the
    /// verdicts completed so far.
    fn finish(&self, py: Python<'_>) -> PyResult<Vec<Py<PyAny>>> {
        let verdicts = self.with(|m| py.detach(|| m.finish()))?;
        verdicts_to_py(py, &verdicts)
    }

    /// Waits up to `timeout_secs` for the outstanding queries (never in a control loop).
    #[pyo3(signature = (timeout_secs = 60.0))]
    fn wait(&self, py: Python<'_>, timeout_secs: f64) -> PyResult<Vec<Py<PyAny>>> {
        let timeout = duration(timeout_secs)?;
        let verdicts = self.with(|m| py.detach(|| m.wait(timeout)))?;
        verdicts_to_py(py, &verdicts)
    }

    /// Starts a new episode (queries of the old one still complete, with its episode number).
    fn reset(&mut self) -> PyResult<()> {
        self.with(VlmMonitor::reset)?;
        self.step = 0;
        Ok(())
    }

    /// The backend's model name, e.g. `openai:gpt-4o`.
    #[getter]
    fn model_name(&self) -> PyResult<String> {
        self.with(|m| m.model_name().to_owned())
    }

    /// Faulty answers so far (unparseable or errors).
    #[getter]
    fn faults(&self) -> PyResult<usize> {
        self.with(|m| m.faults())
    }

    /// Queries skipped because too many were outstanding.
    #[getter]
    fn skipped_queries(&self) -> PyResult<usize> {
        self.with(|m| m.skipped_queries())
    }

    /// Queries issued and not yet answered.
    #[getter]
    fn in_flight(&self) -> PyResult<usize> {
        self.with(|m| m.in_flight())
    }

    /// What the verdicts depend on (model, backend settings without the key, monitor settings).
    fn describe(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        json_to_py(py, &self.describe)
    }
}

fn duration(secs: f64) -> PyResult<Duration> {
    Duration::try_from_secs_f64(secs).map_err(|_| {
        BindingError::argument(
            "timeout_secs",
            format!("expected a nonnegative number of seconds, got {secs}"),
        )
        .into()
    })
}

fn make_frame(
    frame: &Bound<'_, PyAny>,
    step: usize,
    env_step: Option<usize>,
    elapsed_secs: Option<f64>,
    control_period_secs: f64,
) -> PyResult<Frame> {
    let image = frame_image(frame, "frame")?;
    let env_step = env_step.unwrap_or(step);
    #[allow(clippy::cast_precision_loss)] // step counts are far below 2^52
    let elapsed_secs = elapsed_secs.unwrap_or(env_step as f64 * control_period_secs);
    if !(elapsed_secs.is_finite() && elapsed_secs >= 0.0) {
        return Err(BindingError::argument(
            "elapsed_secs",
            format!("expected a nonnegative number, got {elapsed_secs}"),
        )
        .into());
    }
    Ok(Frame {
        inference_step: step,
        env_step,
        elapsed_secs,
        image,
    })
}

/// A joint STAC + VLM calibration (`vigil monitor calibrate --vlm .. --joint-out FILE`): one
/// conformal threshold for the combination, so that its false-positive rate stays below `delta`.
#[pyclass(name = "JointCalibration", module = "vigil", frozen)]
#[derive(Clone)]
pub struct PyJointCalibration {
    inner: JointCalibration,
}

#[pymethods]
impl PyJointCalibration {
    /// Reads a joint calibration file and checks it.
    #[staticmethod]
    #[allow(clippy::needless_pass_by_value)] // PyO3 extracts arguments as owned values
    fn load(path: PathBuf) -> PyResult<Self> {
        JointCalibration::load(&path)
            .map(|inner| Self { inner })
            .map_err(|e| error::monitor(&e))
    }

    /// The joint miscoverage level.
    #[getter]
    fn delta(&self) -> f64 {
        self.inner.delta
    }

    /// STAC's threshold in the combination.
    #[getter]
    fn stac_threshold(&self) -> f64 {
        self.inner.stac_threshold
    }

    /// Calibration successes the VLM flagged.
    #[getter]
    fn vlm_false_alarms(&self) -> usize {
        self.inner.vlm_false_alarms
    }

    /// The STAC calibration alone.
    #[getter]
    fn stac(&self) -> PyCalibration {
        PyCalibration {
            inner: self.inner.stac.clone(),
        }
    }

    /// The VLM configuration the verdicts came from (the guarantee holds only for the same one).
    fn vlm(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        json_to_py(py, &self.inner.vlm)
    }
}

/// What `Sentinel.observe` concluded at one inference step.
#[pyclass(name = "SentinelVerdict", module = "vigil", frozen, get_all)]
pub struct PySentinelVerdict {
    /// STAC's verdict.
    stac: Py<PyVerdict>,
    /// The VLM verdicts that arrived at this step (dicts).
    vlm: Vec<Py<PyAny>>,
    /// Who raised the episode's first alarm so far: `"stac"`, `"vlm"` or `None`.
    alarm: Option<&'static str>,
    /// The inference step of that alarm.
    alarm_step: Option<usize>,
}

fn detector_name(d: Detector) -> &'static str {
    match d {
        Detector::Stac => "stac",
        Detector::Vlm => "vlm",
    }
}

/// Sentinel (thesis ch. 2): STAC every inference step OR the VLM monitor on its schedule, the
/// episode flagged at the first alarm of either.
///
/// `stac`: a `StacDetector`, a STAC `Calibration` or its path; `vlm`: a `VlmMonitor` (moved into the
/// Sentinel) or `None` for STAC alone. `Sentinel.joint(calibration, vlm)` runs STAC at a joint
/// calibration's threshold.
#[pyclass(name = "Sentinel", module = "vigil")]
pub struct PySentinel {
    inner: Mutex<Sentinel>,
    control_period_secs: f64,
    execution_horizon: usize,
    step: usize,
}

fn take_vlm(vlm: Option<&Bound<'_, PyVlmMonitor>>) -> PyResult<(Option<VlmMonitor>, f64)> {
    let Some(vlm) = vlm else {
        return Ok((None, 0.1));
    };
    let vlm = vlm.borrow();
    let monitor = vlm.lock()?.take().ok_or_else(|| taken("VlmMonitor"))?;
    Ok((Some(monitor), vlm.control_period_secs))
}

impl PySentinel {
    fn lock(&self) -> PyResult<MutexGuard<'_, Sentinel>> {
        try_lock(&self.inner, "Sentinel")
    }

    fn from_parts(stac: StacDetector, vlm: Option<&Bound<'_, PyVlmMonitor>>) -> PyResult<Self> {
        let (vlm, control_period_secs) = take_vlm(vlm)?;
        let execution_horizon = stac.config().execution_horizon;
        Ok(Self {
            inner: Mutex::new(Sentinel::new(stac, vlm)),
            control_period_secs,
            execution_horizon,
            step: 0,
        })
    }
}

#[pymethods]
impl PySentinel {
    #[new]
    #[pyo3(signature = (stac, vlm = None))]
    fn new(stac: &Bound<'_, PyAny>, vlm: Option<&Bound<'_, PyVlmMonitor>>) -> PyResult<Self> {
        let stac = if let Ok(d) = stac.cast::<PyStacDetector>() {
            d.borrow().detector().clone()
        } else {
            let calibration = if let Ok(c) = stac.cast::<PyCalibration>() {
                c.get().inner.clone()
            } else {
                let path: PathBuf = stac.extract().map_err(|_| {
                    BindingError::argument(
                        "stac",
                        "expected a vigil.StacDetector, a vigil.Calibration or its path",
                    )
                })?;
                vigil_monitor::Calibration::load(&path).map_err(|e| error::monitor(&e))?
            };
            StacDetector::new(&calibration).map_err(|e| error::monitor(&e))?
        };
        let mut stac = stac;
        stac.reset();
        Self::from_parts(stac, vlm)
    }

    /// Sentinel at a joint calibration's STAC threshold (a `JointCalibration` or its path). The
    /// guarantee needs the VLM configured as it was at calibration (`JointCalibration.vlm()`).
    #[staticmethod]
    #[pyo3(signature = (calibration, vlm = None))]
    fn joint(
        calibration: &Bound<'_, PyAny>,
        vlm: Option<&Bound<'_, PyVlmMonitor>>,
    ) -> PyResult<Self> {
        let joint = if let Ok(j) = calibration.cast::<PyJointCalibration>() {
            j.get().inner.clone()
        } else {
            let path: PathBuf = calibration.extract().map_err(|_| {
                BindingError::argument(
                    "calibration",
                    "expected a vigil.JointCalibration or the path of its JSON file",
                )
            })?;
            JointCalibration::load(&path).map_err(|e| error::monitor(&e))?
        };
        let stac = joint.stac_detector().map_err(|e| error::monitor(&e))?;
        Self::from_parts(stac, vlm)
    }

    /// Feeds one inference step: the `[B, h, A]` float32 batch to STAC and, when given, the frame
    /// (uint8 `[H, W, 3|4]` or PNG bytes) to the VLM (which may issue a query and return earlier
    /// queries' verdicts; it never waits). `env_step` defaults to `step * k`, `elapsed_secs` to
    /// `env_step` times the VLM monitor's control period.
    #[pyo3(signature = (chunks, frame = None, *, env_step = None, elapsed_secs = None))]
    fn observe(
        &mut self,
        py: Python<'_>,
        chunks: &Bound<'_, PyAny>,
        frame: Option<&Bound<'_, PyAny>>,
        env_step: Option<usize>,
        elapsed_secs: Option<f64>,
    ) -> PyResult<PySentinelVerdict> {
        let step = self.step;
        let frame = frame
            .map(|f| {
                make_frame(
                    f,
                    step,
                    Some(env_step.unwrap_or(step * self.execution_horizon)),
                    elapsed_secs,
                    self.control_period_secs,
                )
            })
            .transpose()?;
        let mut sentinel = self.lock()?;
        let config = sentinel.stac().config().clone();
        let dims = [
            Dim::Any("B"),
            Dim::Is("h", config.horizon),
            Dim::Is("A", config.action_dim),
        ];
        let array: PyReadonlyArrayDyn<'_, f32> =
            arrays::borrow(chunks, "chunks", "float32", &dims)?;
        let shape = array.shape().to_vec();
        let values = arrays::slice(&array, "chunks")?;
        let s: &mut Sentinel = &mut sentinel;
        let verdict = py.detach(|| -> PyResult<_> {
            arrays::check_finite(values, &shape, "chunks")?;
            s.observe(values, shape[0], frame)
                .map_err(|e| error::monitor(&e))
        })?;
        drop(sentinel);
        self.step += 1;
        Ok(PySentinelVerdict {
            stac: Py::new(py, PyVerdict::from(verdict.stac))?,
            vlm: verdicts_to_py(py, &verdict.vlm)?,
            alarm: verdict.alarm.map(|a| detector_name(a.detector)),
            alarm_step: verdict.alarm.map(|a| a.inference_step),
        })
    }

    /// Ends the episode: the VLM's end query is issued; returns the VLM verdicts completed so far.
    fn finish(&self, py: Python<'_>) -> PyResult<Vec<Py<PyAny>>> {
        let verdicts = {
            let mut guard = self.lock()?;
            let s: &mut Sentinel = &mut guard;
            py.detach(|| s.finish())
        };
        verdicts_to_py(py, &verdicts)
    }

    /// Waits up to `timeout_secs` for the VLM's outstanding queries (after `finish`, never in a control
    /// loop); a failure among them raises the alarm as in `finish`.
    #[pyo3(signature = (timeout_secs = 60.0))]
    fn wait(&self, py: Python<'_>, timeout_secs: f64) -> PyResult<Vec<Py<PyAny>>> {
        let timeout = duration(timeout_secs)?;
        let verdicts = {
            let mut guard = self.lock()?;
            let s: &mut Sentinel = &mut guard;
            py.detach(|| s.wait(timeout))
        };
        verdicts_to_py(py, &verdicts)
    }

    /// The episode's first alarm so far: `(detector, inference_step)` or `None`.
    #[getter]
    fn alarm(&self) -> PyResult<Option<(&'static str, usize)>> {
        Ok(self
            .lock()?
            .alarm()
            .map(|a| (detector_name(a.detector), a.inference_step)))
    }

    /// STAC's threshold.
    #[getter]
    fn threshold(&self) -> PyResult<f64> {
        Ok(self.lock()?.stac().threshold())
    }

    /// Whether a VLM monitor runs beside STAC.
    #[getter]
    fn has_vlm(&self) -> PyResult<bool> {
        Ok(self.lock()?.vlm().is_some())
    }

    /// Starts a new episode for both detectors.
    fn reset(&mut self) -> PyResult<()> {
        self.lock()?.reset();
        self.step = 0;
        Ok(())
    }
}
