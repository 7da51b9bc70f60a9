//! `vigil.Episode`, `vigil.read_rollouts`, `vigil.Scorer` and `vigil.Detector`: every policy-free score
//! of `vigil-monitor` (STAC, output variance, temporal min, RND, elapsed time) from Python, offline over
//! episodes and streaming in a control loop.
//!
//! The model-based scores (DDPM loss, reconstruction, the embedding baseline) need vigil's own
//! diffusion policy through [`vigil_core::DiffusionScoring`]; they are refused here with the error that
//! says so (`vigil monitor calibrate --policy` computes them from recorded rollouts).

use std::path::PathBuf;

use numpy::{PyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use vigil_monitor::{
    Calibration, ChunkShape, QuantileRule, RolloutEpisode, ScoreConfig, ScoreDetector, ScoreKind,
    Scorer, StepInput, Verdict,
};

use crate::arrays::{self, Dim};
use crate::error::{self, BindingError};
use crate::monitor::{PyCalibration, PyVerdict, parse_rule};

/// A monitor error, with the model-based scores' "needs the policy" said for Python.
fn score_error(e: &vigil_monitor::MonitorError) -> PyErr {
    match e {
        vigil_monitor::MonitorError::NeedsPolicy { score } => BindingError::argument(
            "score",
            format!(
                "score {score} needs vigil's diffusion policy, which the Python package does not \
                 load: compute it from recorded rollouts with `vigil monitor calibrate --score \
                 {score} --policy DIR`"
            ),
        )
        .into(),
        other => error::monitor(other),
    }
}

/// One episode of a policy's inference steps, as the scores read it: the sampled chunks of every step,
/// the executed chunk and the observation window.
///
/// `samples`: float32 `[T, B, h, A]`; `executed`: float32 `[T, h, A]` (default: each step's first
/// sample); `obs_windows`: float32 `[T, W]` (default: none, so the scores that read it refuse the
/// episode); `execution_horizon` `k`: actions executed per step; `env_steps`: default `t * k`;
/// `success`: the label (a failure is a positive); `seed`: the reset seed.
#[pyclass(name = "Episode", module = "vigil", frozen)]
#[derive(Clone)]
pub struct PyEpisode {
    pub(crate) inner: RolloutEpisode,
    has_window: bool,
}

fn read_f32(
    obj: &Bound<'_, PyAny>,
    argument: &str,
    dims: &[Dim],
) -> Result<(Vec<f32>, Vec<usize>), BindingError> {
    let array: PyReadonlyArrayDyn<'_, f32> = arrays::borrow(obj, argument, "float32", dims)?;
    let shape = array.shape().to_vec();
    let values = arrays::slice(&array, argument)?;
    arrays::check_finite(values, &shape, argument)?;
    Ok((values.to_vec(), shape))
}

#[pymethods]
impl PyEpisode {
    #[new]
    #[pyo3(signature = (samples, *, executed = None, obs_windows = None, execution_horizon = 8, success = true, env_steps = None, seed = None, control_period_secs = 0.1))]
    #[allow(clippy::too_many_arguments, clippy::needless_pass_by_value)]
    fn new(
        samples: &Bound<'_, PyAny>,
        executed: Option<&Bound<'_, PyAny>>,
        obs_windows: Option<&Bound<'_, PyAny>>,
        execution_horizon: usize,
        success: bool,
        env_steps: Option<Vec<usize>>,
        seed: Option<u64>,
        control_period_secs: f64,
    ) -> PyResult<Self> {
        let (samples, shape) = read_f32(
            samples,
            "samples",
            &[Dim::Any("T"), Dim::Any("B"), Dim::Any("h"), Dim::Any("A")],
        )?;
        let [t_len, batch, h, a] = [shape[0], shape[1], shape[2], shape[3]];
        if t_len == 0 || batch == 0 || h == 0 || a == 0 {
            return Err(BindingError::argument(
                "samples",
                format!(
                    "expected every size >= 1, got shape {}",
                    arrays::shape_str(&shape)
                ),
            )
            .into());
        }
        if execution_horizon == 0 || execution_horizon > h {
            return Err(BindingError::argument(
                "execution_horizon",
                format!("expected 1..={h} (the horizon), got {execution_horizon}"),
            )
            .into());
        }
        let chunks = match executed {
            Some(obj) => {
                read_f32(
                    obj,
                    "executed",
                    &[Dim::Is("T", t_len), Dim::Is("h", h), Dim::Is("A", a)],
                )?
                .0
            }
            None => (0..t_len)
                .flat_map(|t| {
                    let start = t * batch * h * a;
                    samples[start..start + h * a].to_vec()
                })
                .collect(),
        };
        let (obs_windows, window_len) = match obs_windows {
            Some(obj) => {
                let (values, shape) =
                    read_f32(obj, "obs_windows", &[Dim::Is("T", t_len), Dim::Any("W")])?;
                (values, shape[1])
            }
            None => (Vec::new(), 0),
        };
        let env_steps = match env_steps {
            Some(steps) if steps.len() != t_len => {
                return Err(BindingError::argument(
                    "env_steps",
                    format!(
                        "expected {t_len} entries (one per step), got {}",
                        steps.len()
                    ),
                )
                .into());
            }
            Some(steps) => steps,
            None => (0..t_len).map(|t| t * execution_horizon).collect(),
        };
        if !(control_period_secs.is_finite() && control_period_secs > 0.0) {
            return Err(BindingError::argument(
                "control_period_secs",
                format!("expected a positive number, got {control_period_secs}"),
            )
            .into());
        }
        Ok(Self {
            has_window: window_len > 0,
            inner: RolloutEpisode {
                dataset: "<python>".into(),
                index: 0,
                control_period_secs,
                seed,
                variation: String::new(),
                success,
                horizon: h,
                action_dim: a,
                batch,
                window_len,
                execution_horizon,
                env_steps,
                obs_windows,
                chunks,
                samples,
                state_dim: 0,
                states: Vec::new(),
                coverage: Vec::new(),
                success_env_step: None,
                fixed_length: false,
            },
        })
    }

    /// Inference steps `T`.
    #[getter]
    fn steps(&self) -> usize {
        self.inner.steps()
    }

    /// Sampled chunks per step `B`.
    #[getter]
    fn batch(&self) -> usize {
        self.inner.batch
    }

    /// Prediction horizon `h`.
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.horizon
    }

    /// Actions executed per step `k`.
    #[getter]
    fn execution_horizon(&self) -> usize {
        self.inner.execution_horizon
    }

    /// Action dimension `A`.
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.action_dim
    }

    /// Whether the policy succeeded.
    #[getter]
    fn success(&self) -> bool {
        self.inner.success
    }

    /// The reset seed, when known.
    #[getter]
    fn seed(&self) -> Option<u64> {
        self.inner.seed
    }

    /// The environment step of each inference step.
    #[getter]
    fn env_steps(&self) -> Vec<usize> {
        self.inner.env_steps.clone()
    }

    /// The dataset the episode was read from (`"<python>"` for one made here) and its index there.
    #[getter]
    fn source(&self) -> (String, usize) {
        (self.inner.dataset.display().to_string(), self.inner.index)
    }

    fn __repr__(&self) -> String {
        let ep = &self.inner;
        format!(
            "Episode(steps={}, batch={}, horizon={}, execution_horizon={}, action_dim={}, success={})",
            ep.steps(),
            ep.batch,
            ep.horizon,
            ep.execution_horizon,
            ep.action_dim,
            if ep.success { "True" } else { "False" }
        )
    }
}

impl PyEpisode {
    fn has_column(&self, column: &str) -> bool {
        column != vigil_data::columns::OBSERVATION_WINDOW || self.has_window
    }
}

/// Reads every episode of a rollout dataset (`vigil rollout pusht --out DIR`) as `Episode`s.
///
/// # Errors
/// `FileNotFoundError` / `OSError` / `ValueError` naming the dataset, column and episode.
#[pyfunction]
#[allow(clippy::needless_pass_by_value)] // PyO3 extracts arguments as owned values
pub fn read_rollouts(py: Python<'_>, path: PathBuf) -> PyResult<Vec<PyEpisode>> {
    let episodes = py
        .detach(|| vigil_monitor::read_rollouts(&path))
        .map_err(|e| error::monitor(&e))?;
    Ok(episodes
        .into_iter()
        .map(|inner| PyEpisode {
            has_window: inner.window_len > 0,
            inner,
        })
        .collect())
}

fn episodes_arg(episodes: &Bound<'_, PyAny>, argument: &str) -> PyResult<Vec<PyEpisode>> {
    let mut out = Vec::new();
    for (i, item) in episodes
        .try_iter()
        .map_err(|_| BindingError::argument(argument, "expected a sequence of vigil.Episode"))?
        .enumerate()
    {
        let item = item?;
        let episode = item.cast::<PyEpisode>().map_err(|_| {
            BindingError::argument(
                format!("{argument}[{i}]"),
                format!(
                    "expected a vigil.Episode (the scores other than STAC read the executed chunks and \
                     windows it holds), got a {}",
                    item.get_type()
                        .name()
                        .map_or_else(|_| "?".to_owned(), |n| n.to_string())
                ),
            )
        })?;
        out.push(episode.get().clone());
    }
    Ok(out)
}

/// A score function over episodes: per-step values, cumulative scores, and calibration.
///
/// `score`: `stac-mmd`, `stac-fkl`, `stac-rkl`, `output-variance`, `temporal-min`, `rnd` or
/// `elapsed-time` (the model-based scores need vigil's policy: see the module docs); `dims`: the
/// action dimensions to keep; `batch_limit`: use only the first this many samples of each step; `seed`:
/// the seed of fitted scores (rnd).
#[pyclass(name = "Scorer", module = "vigil", frozen)]
pub struct PyScorer {
    inner: Scorer<'static>,
}

fn check_columns(scorer: &Scorer<'_>, episode: &PyEpisode, argument: &str) -> PyResult<()> {
    if let Some(column) = scorer
        .score()
        .columns()
        .iter()
        .find(|c| !episode.has_column(c))
    {
        return Err(BindingError::argument(
            argument,
            format!(
                "score {} reads {column}: make the Episode with obs_windows=",
                scorer.name()
            ),
        )
        .into());
    }
    Ok(())
}

fn to_array<'py>(py: Python<'py>, values: &[Option<f64>]) -> Bound<'py, PyArray1<f64>> {
    let v: Vec<f64> = values.iter().map(|s| s.unwrap_or(f64::NAN)).collect();
    PyArray1::from_vec(py, v)
}

#[pymethods]
impl PyScorer {
    #[new]
    #[pyo3(signature = (score = "stac-mmd", *, dims = None, batch_limit = None, seed = 0))]
    fn new(
        score: &str,
        dims: Option<Vec<usize>>,
        batch_limit: Option<usize>,
        seed: u64,
    ) -> PyResult<Self> {
        let kind = ScoreKind::from_name(score).map_err(|e| error::monitor(&e))?;
        let config = ScoreConfig {
            dims,
            batch_limit,
            seed,
            ..ScoreConfig::of(kind)
        };
        let inner = Scorer::new(config, None).map_err(|e| score_error(&e))?;
        Ok(Self { inner })
    }

    /// The scorer a calibration describes (its score, settings and what it fitted).
    #[staticmethod]
    fn from_calibration(calibration: &PyCalibration) -> PyResult<Self> {
        let inner =
            Scorer::from_calibration(&calibration.inner, None).map_err(|e| score_error(&e))?;
        Ok(Self { inner })
    }

    /// The score's name.
    #[getter]
    fn score_name(&self) -> &str {
        self.inner.name()
    }

    /// The value at every inference step of `episode`, float64 `[T]` (NaN where undefined, e.g. the
    /// first step of a temporal score). A fitted score (rnd) needs `from_calibration` first.
    fn step_scores<'py>(
        &self,
        py: Python<'py>,
        episode: &PyEpisode,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        check_columns(&self.inner, episode, "episode")?;
        let scorer = &self.inner;
        let values = py
            .detach(|| scorer.step_scores(&episode.inner))
            .map_err(|e| error::monitor(&e))?;
        Ok(to_array(py, &values))
    }

    /// The cumulative score at every inference step of `episode`, float64 `[T]`.
    fn cumulative<'py>(
        &self,
        py: Python<'py>,
        episode: &PyEpisode,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        check_columns(&self.inner, episode, "episode")?;
        let scorer = &self.inner;
        let values = py
            .detach(|| scorer.cumulative(&episode.inner))
            .map_err(|e| error::monitor(&e))?;
        Ok(PyArray1::from_vec(py, values))
    }

    /// Calibrates the score on successful `episodes` at level `delta`: a conformal threshold on each
    /// episode's maximum cumulative score (fitted scores are fitted leave-one-episode-out). With
    /// `path`, the calibration is also written there, atomically.
    #[pyo3(signature = (episodes, delta = 0.05, *, rule = "conformal", path = None))]
    #[allow(clippy::needless_pass_by_value)] // PyO3 extracts arguments as owned values
    fn calibrate(
        &self,
        py: Python<'_>,
        episodes: &Bound<'_, PyAny>,
        delta: f64,
        rule: &str,
        path: Option<PathBuf>,
    ) -> PyResult<PyCalibration> {
        let rule: QuantileRule = parse_rule(rule)?;
        let episodes = episodes_arg(episodes, "episodes")?;
        for (i, ep) in episodes.iter().enumerate() {
            check_columns(&self.inner, ep, &format!("episodes[{i}]"))?;
        }
        let config = self.inner.fitted().score.clone();
        let calibration = py.detach(|| -> PyResult<Calibration> {
            let refs: Vec<&RolloutEpisode> = episodes.iter().map(|e| &e.inner).collect();
            let scorer = Scorer::new(config, None).map_err(|e| error::monitor(&e))?;
            let calibration = scorer
                .calibrate(&refs, delta, rule)
                .map_err(|e| error::monitor(&e))?;
            if let Some(path) = &path {
                calibration.save(path).map_err(|e| error::monitor(&e))?;
            }
            Ok(calibration)
        })?;
        Ok(PyCalibration { inner: calibration })
    }

    fn __repr__(&self) -> String {
        format!("Scorer({:?})", self.inner.name())
    }
}

/// `vigil.calibrate` with `vigil.Episode`s or a score other than STAC: [`PyScorer`]'s calibration.
///
/// # Errors
/// `ValueError` for an unknown or model-based score, episodes that are not `vigil.Episode`s, and the
/// calibration's own errors.
#[allow(clippy::needless_pass_by_value)] // PyO3 extracts arguments as owned values
pub(crate) fn calibrate_episodes(
    py: Python<'_>,
    episodes: &Bound<'_, PyAny>,
    score: &str,
    delta: f64,
    rule: &str,
    dims: Option<Vec<usize>>,
    path: Option<PathBuf>,
) -> PyResult<PyCalibration> {
    let scorer = PyScorer::new(score, dims, None, 0)?;
    scorer.calibrate(py, episodes, delta, rule, path)
}

/// The streaming detector for any policy-free score: `observe` each inference step's samples (and the
/// executed chunk / observation window where the score reads them), `reset` between episodes. Its
/// verdicts equal `Scorer.step_scores` / `cumulative` of the same episode, step for step.
///
/// `calibration`: a `Calibration` or the path of its JSON file. `execution_horizon` `k` is needed
/// unless the calibration is a STAC one (which records the chunk shape); `h` and `A` are then read
/// from the first batch.
#[pyclass(name = "Detector", module = "vigil")]
pub struct PyDetector {
    calibration: Calibration,
    execution_horizon: Option<usize>,
    inner: Option<ScoreDetector<'static>>,
    seed: Option<u64>,
}

fn load_calibration(calibration: &Bound<'_, PyAny>) -> PyResult<Calibration> {
    if let Ok(c) = calibration.cast::<PyCalibration>() {
        return Ok(c.get().inner.clone());
    }
    let path: PathBuf = calibration.extract().map_err(|_| {
        BindingError::argument(
            "calibration",
            format!(
                "expected a vigil.Calibration or the path of its JSON file, got {}",
                calibration
                    .repr()
                    .map_or_else(|_| "?".to_owned(), |r| r.to_string())
            ),
        )
    })?;
    Calibration::load(&path).map_err(|e| error::monitor(&e))
}

impl PyDetector {
    /// The detector, made on the first step when the calibration does not record the chunk shape.
    fn detector(&mut self, h: usize, a: usize) -> PyResult<&mut ScoreDetector<'static>> {
        if self.inner.is_none() {
            let shape = self.execution_horizon.map(|k| ChunkShape {
                horizon: h,
                execution_horizon: k,
                action_dim: a,
            });
            let mut detector = ScoreDetector::new(&self.calibration, None, shape)
                .map_err(|e| error::monitor(&e))?;
            detector.reset(self.seed);
            self.inner = Some(detector);
        }
        Ok(self.inner.as_mut().expect("made above"))
    }
}

#[pymethods]
impl PyDetector {
    #[new]
    #[pyo3(signature = (calibration, *, execution_horizon = None))]
    fn new(calibration: &Bound<'_, PyAny>, execution_horizon: Option<usize>) -> PyResult<Self> {
        let calibration = load_calibration(calibration)?;
        // Refuse a model-based or unknown score now rather than at the first step.
        let inner = match ScoreDetector::new(&calibration, None, None) {
            Ok(detector) => {
                if let Some(k) = execution_horizon
                    && k != detector.shape().execution_horizon
                {
                    return Err(BindingError::argument(
                        "execution_horizon",
                        format!(
                            "the calibration was made with k = {}, got {k}",
                            detector.shape().execution_horizon
                        ),
                    )
                    .into());
                }
                Some(detector)
            }
            Err(vigil_monitor::MonitorError::InvalidConfig { field: "shape", .. }) => {
                if execution_horizon.is_none() {
                    return Err(BindingError::argument(
                        "execution_horizon",
                        format!(
                            "needed for score {}: its calibration does not record the chunk shape",
                            calibration.score_name
                        ),
                    )
                    .into());
                }
                None
            }
            Err(e) => return Err(score_error(&e)),
        };
        Ok(Self {
            calibration,
            execution_horizon,
            inner,
            seed: None,
        })
    }

    /// Scores this inference step.
    ///
    /// `samples`: float32 C-contiguous `[B, h, A]` (`B` fixed within an episode); `executed`: float32
    /// `[h, A]`, the chunk the robot executes (temporal-min, rnd); `obs_window`: float32 1-D, the
    /// observation window the policy conditioned on (rnd); `env_step`: default `step * k`. The GIL is
    /// released while it is scored; a bad array raises `ValueError` and leaves the episode unchanged.
    #[pyo3(signature = (samples, executed = None, obs_window = None, *, env_step = None))]
    fn observe(
        &mut self,
        py: Python<'_>,
        samples: &Bound<'_, PyAny>,
        executed: Option<&Bound<'_, PyAny>>,
        obs_window: Option<&Bound<'_, PyAny>>,
        env_step: Option<usize>,
    ) -> PyResult<PyVerdict> {
        let (h, a) = match &self.inner {
            Some(d) => (
                Dim::Is("h", d.shape().horizon),
                Dim::Is("A", d.shape().action_dim),
            ),
            None => (Dim::Any("h"), Dim::Any("A")),
        };
        let array: PyReadonlyArrayDyn<'_, f32> =
            arrays::borrow(samples, "samples", "float32", &[Dim::Any("B"), h, a])?;
        let shape = array.shape().to_vec();
        let values = arrays::slice(&array, "samples")?;
        let executed = executed
            .map(|obj| {
                arrays::borrow::<f32>(
                    obj,
                    "executed",
                    "float32",
                    &[Dim::Is("h", shape[1]), Dim::Is("A", shape[2])],
                )
            })
            .transpose()?;
        let executed_values = executed
            .as_ref()
            .map(|e| arrays::slice(e, "executed"))
            .transpose()?;
        let window = obs_window
            .map(|obj| arrays::borrow::<f32>(obj, "obs_window", "float32", &[Dim::Any("W")]))
            .transpose()?;
        let window_values = window
            .as_ref()
            .map(|w| arrays::slice(w, "obs_window"))
            .transpose()?;
        let detector = self.detector(shape[1], shape[2])?;
        let verdict = py.detach(|| -> PyResult<Verdict> {
            arrays::check_finite(values, &shape, "samples")?;
            if let Some(e) = executed_values {
                arrays::check_finite(e, &shape[1..], "executed")?;
            }
            if let Some(w) = window_values {
                arrays::check_finite(w, &[w.len()], "obs_window")?;
            }
            detector
                .observe(StepInput {
                    samples: values,
                    batch: shape[0],
                    executed: executed_values,
                    obs_window: window_values,
                    env_step,
                })
                .map_err(|e| error::monitor(&e))
        })?;
        Ok(verdict.into())
    }

    /// Starts a new episode (`seed`: its reset seed, kept with the episode).
    #[pyo3(signature = (seed = None))]
    fn reset(&mut self, seed: Option<u64>) {
        self.seed = seed;
        if let Some(d) = &mut self.inner {
            d.reset(seed);
        }
    }

    /// The score's name.
    #[getter]
    fn score_name(&self) -> &str {
        &self.calibration.score_name
    }

    /// The alarm threshold.
    #[getter]
    fn threshold(&self) -> f64 {
        self.calibration.threshold
    }

    /// The cumulative score of the current episode.
    #[getter]
    fn cumulative(&self) -> f64 {
        self.inner.as_ref().map_or(0.0, ScoreDetector::cumulative)
    }

    /// Inference steps observed in the current episode.
    #[getter]
    fn steps(&self) -> usize {
        self.inner.as_ref().map_or(0, |d| d.episode().steps())
    }

    /// The calibration.
    #[getter]
    fn calibration(&self) -> PyCalibration {
        PyCalibration {
            inner: self.calibration.clone(),
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "Detector(score={:?}, threshold={}, steps={})",
            self.calibration.score_name,
            self.calibration.threshold,
            self.steps()
        )
    }
}
