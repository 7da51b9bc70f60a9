//! `vigil.StacDetector`, `vigil.Calibration`, `vigil.Verdict` and `vigil.calibrate`: STAC from Python.

use std::path::PathBuf;

use numpy::{PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use rayon::prelude::*;
use vigil_monitor::{Calibration, QuantileRule, StacConfig, StacDetector, Statistic, Verdict};

use crate::arrays::{self, Dim};
use crate::error::{self, BindingError};

/// A calibrated STAC threshold with its provenance (the JSON file of `vigil monitor calibrate`).
///
/// Load one with `Calibration.load(path)`, make one with `vigil.calibrate(...)`.
#[pyclass(name = "Calibration", module = "vigil", frozen)]
#[derive(Clone)]
pub struct PyCalibration {
    pub(crate) inner: Calibration,
}

fn rule_name(rule: QuantileRule) -> &'static str {
    match rule {
        QuantileRule::Conformal => "conformal",
        QuantileRule::Plain => "plain",
    }
}

pub(crate) fn parse_rule(rule: &str) -> Result<QuantileRule, BindingError> {
    match rule {
        "conformal" => Ok(QuantileRule::Conformal),
        "plain" => Ok(QuantileRule::Plain),
        other => Err(BindingError::argument(
            "rule",
            format!("expected \"conformal\" or \"plain\", got {other:?}"),
        )),
    }
}

#[pymethods]
impl PyCalibration {
    /// Reads a calibration JSON file and checks it (version, counts, the threshold against its scores).
    ///
    /// Raises `FileNotFoundError`/`OSError` when the file cannot be read and `ValueError` naming the file
    /// and field when it does not parse or is inconsistent.
    #[staticmethod]
    #[allow(clippy::needless_pass_by_value)] // PyO3 extracts arguments as owned values
    fn load(path: PathBuf) -> PyResult<Self> {
        Calibration::load(&path)
            .map(|inner| Self { inner })
            .map_err(|e| error::monitor(&e))
    }

    /// Writes the calibration as JSON, atomically (the old file or the complete new one).
    #[allow(clippy::needless_pass_by_value)] // PyO3 extracts arguments as owned values
    fn save(&self, path: PathBuf) -> PyResult<()> {
        self.inner.save(&path).map_err(|e| error::monitor(&e))
    }

    /// The score's name, e.g. `"stac-mmd"`.
    #[getter]
    fn score_name(&self) -> &str {
        &self.inner.score_name
    }

    /// The alarm threshold: the detector alarms when the cumulative score exceeds it (strictly).
    #[getter]
    fn threshold(&self) -> f64 {
        self.inner.threshold
    }

    /// The miscoverage level `delta` (the false-positive rate bound of the conformal rule).
    #[getter]
    fn delta(&self) -> f64 {
        self.inner.delta
    }

    /// The quantile rule: `"conformal"` or `"plain"`.
    #[getter]
    fn rule(&self) -> &'static str {
        rule_name(self.inner.rule)
    }

    /// The number of calibration episodes.
    #[getter]
    fn episodes(&self) -> usize {
        self.inner.episodes
    }

    /// The final cumulative score of each calibration episode, in the order given.
    #[getter]
    fn scores(&self) -> Vec<f64> {
        self.inner.scores.clone()
    }

    /// The score's config as JSON text (a STAC config: horizon, execution_horizon, action_dim, dims,
    /// statistic).
    fn config_json(&self) -> String {
        self.inner.config.to_string()
    }

    fn __repr__(&self) -> String {
        format!(
            "Calibration(score_name={:?}, threshold={}, delta={}, rule={:?}, episodes={})",
            self.inner.score_name,
            self.inner.threshold,
            self.inner.delta,
            rule_name(self.inner.rule),
            self.inner.episodes
        )
    }
}

/// What the detector concluded at one inference step.
///
/// Unpacks as `score, cumulative, alarm = detector.observe(chunks)`.
#[pyclass(name = "Verdict", module = "vigil", frozen, get_all)]
pub struct PyVerdict {
    /// The inference step within the episode, from 0.
    step: usize,
    /// The STAC distance to the previous step's batch; `None` at step 0.
    score: Option<f64>,
    /// The running sum of the episode's distances so far (0 at step 0).
    cumulative: f64,
    /// Whether the cumulative score has exceeded the threshold at this or an earlier step (latched until
    /// `reset`).
    alarm: bool,
    /// The first step at which the cumulative score exceeded the threshold, if any.
    first_alarm_step: Option<usize>,
}

impl From<Verdict> for PyVerdict {
    fn from(v: Verdict) -> Self {
        Self {
            step: v.step,
            score: v.score,
            cumulative: v.cumulative,
            alarm: v.alarm,
            first_alarm_step: v.first_alarm_step,
        }
    }
}

#[pymethods]
impl PyVerdict {
    /// `(score, cumulative, alarm)`, so that a verdict unpacks like a tuple.
    fn __iter__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let tuple = PyTuple::new(
            py,
            [
                self.score.into_pyobject(py)?.into_any(),
                self.cumulative.into_pyobject(py)?.into_any(),
                pyo3::types::PyBool::new(py, self.alarm)
                    .to_owned()
                    .into_any(),
            ],
        )?;
        tuple.try_iter().map(Bound::into_any)
    }

    fn __repr__(&self) -> String {
        let opt = |v: Option<String>| v.unwrap_or_else(|| "None".to_owned());
        format!(
            "Verdict(step={}, score={}, cumulative={}, alarm={}, first_alarm_step={})",
            self.step,
            opt(self.score.map(|s| s.to_string())),
            self.cumulative,
            if self.alarm { "True" } else { "False" },
            opt(self.first_alarm_step.map(|s| s.to_string()))
        )
    }
}

/// The streaming STAC failure detector: call `observe` with each inference step's batch of sampled
/// chunks, `reset` between episodes.
#[pyclass(name = "StacDetector", module = "vigil")]
pub struct PyStacDetector {
    inner: StacDetector,
    calibration: Option<Calibration>,
}

fn stac_config(
    score: &str,
    horizon: usize,
    execution_horizon: usize,
    action_dim: usize,
    dims: Option<Vec<usize>>,
) -> PyResult<StacConfig> {
    let statistic = Statistic::from_name(score).map_err(|e| error::monitor(&e))?;
    let config = StacConfig {
        horizon,
        execution_horizon,
        action_dim,
        dims,
        statistic,
    };
    config.validate().map_err(|e| error::monitor(&e))?;
    Ok(config)
}

impl PyStacDetector {
    /// The Rust detector.
    pub(crate) fn detector(&self) -> &StacDetector {
        &self.inner
    }
}

#[pymethods]
impl PyStacDetector {
    /// A detector with the config and threshold of a STAC calibration: a `Calibration` or the path of
    /// its JSON file.
    ///
    /// Raises `ValueError` when the calibration is of another score (not a STAC statistic).
    #[new]
    fn new(calibration: &Bound<'_, PyAny>) -> PyResult<Self> {
        let calibration = if let Ok(c) = calibration.cast::<PyCalibration>() {
            c.get().inner.clone()
        } else {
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
            Calibration::load(&path).map_err(|e| error::monitor(&e))?
        };
        let inner = StacDetector::new(&calibration).map_err(|e| error::monitor(&e))?;
        Ok(Self {
            inner,
            calibration: Some(calibration),
        })
    }

    /// A detector without a calibration file: the STAC statistic `score` over chunks of `horizon`
    /// actions of `action_dim` values, `execution_horizon` of them executed between two inference steps,
    /// alarming above `threshold` (default: never).
    #[staticmethod]
    #[pyo3(signature = (*, horizon, execution_horizon, action_dim, score = "stac-mmd", threshold = f64::INFINITY, dims = None))]
    fn from_config(
        horizon: usize,
        execution_horizon: usize,
        action_dim: usize,
        score: &str,
        threshold: f64,
        dims: Option<Vec<usize>>,
    ) -> PyResult<Self> {
        let config = stac_config(score, horizon, execution_horizon, action_dim, dims)?;
        let inner = StacDetector::from_config(config, threshold).map_err(|e| error::monitor(&e))?;
        Ok(Self {
            inner,
            calibration: None,
        })
    }

    /// Scores this inference step's batch of sampled chunks against the previous step's.
    ///
    /// `chunks`: a float32, C-contiguous numpy array of shape `[B, h, A]` (read in place, not copied;
    /// `B` may change between steps). The GIL is released while it is scored. Raises `ValueError` naming
    /// the argument and the value for a wrong type, dtype, shape or layout, or a NaN / infinite value.
    fn observe(&mut self, py: Python<'_>, chunks: &Bound<'_, PyAny>) -> PyResult<PyVerdict> {
        let config = self.inner.config();
        let dims = [
            Dim::Any("B"),
            Dim::Is("h", config.horizon),
            Dim::Is("A", config.action_dim),
        ];
        let array: PyReadonlyArrayDyn<'_, f32> =
            arrays::borrow(chunks, "chunks", "float32", &dims)?;
        let shape = array.shape().to_vec();
        if shape[0] == 0 {
            return Err(BindingError::argument(
                "chunks",
                "expected at least one chunk (B >= 1), got shape (0, ...)",
            )
            .into());
        }
        let values = arrays::slice(&array, "chunks")?;
        let detector = &mut self.inner;
        let verdict = py.detach(|| -> PyResult<Verdict> {
            arrays::check_finite(values, &shape, "chunks")?;
            detector
                .observe(values, shape[0])
                .map_err(|e| error::monitor(&e))
        })?;
        Ok(verdict.into())
    }

    /// Starts a new episode: forgets the previous batch, the score and the alarm.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// The alarm threshold.
    #[getter]
    fn threshold(&self) -> f64 {
        self.inner.threshold()
    }

    /// The cumulative score of the current episode.
    #[getter]
    fn cumulative(&self) -> f64 {
        self.inner.cumulative()
    }

    /// The prediction horizon `h`.
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.config().horizon
    }

    /// The execution horizon `k`.
    #[getter]
    fn execution_horizon(&self) -> usize {
        self.inner.config().execution_horizon
    }

    /// The action dimension `A`.
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.config().action_dim
    }

    /// The statistic's name with its bandwidth, e.g. `"stac-mmd/median"`.
    #[getter]
    fn statistic(&self) -> String {
        self.inner.config().statistic.label()
    }

    /// The calibration the detector was made from (`None` for `from_config`).
    #[getter]
    fn calibration(&self) -> Option<PyCalibration> {
        self.calibration
            .clone()
            .map(|inner| PyCalibration { inner })
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "StacDetector(statistic={:?}, horizon={}, execution_horizon={}, action_dim={}, threshold={})",
            c.statistic.label(),
            c.horizon,
            c.execution_horizon,
            c.action_dim,
            self.inner.threshold()
        )
    }
}

/// Calibrates a STAC threshold from successful episodes.
///
/// With `vigil.Episode`s, or a score that is not a STAC statistic (`temporal-min`, `rnd`, ...), it is
/// `vigil.Scorer(score, dims=dims).calibrate(episodes, delta, rule=rule, path=path)`.
///
/// `episodes`: a sequence of episodes, each a sequence of per-step float32 arrays `[B, h, A]` (or one
/// `[T, B, h, A]` array); `h` and `A` are read from the first step. Each episode's final cumulative
/// score is computed as `StacDetector.observe` would (episodes in parallel, the GIL released), and the
/// threshold is their `rule` quantile at level `delta`. With `path`, the calibration is also written
/// there.
///
/// # Errors
/// `ValueError` naming the episode and step of a bad array, or the config field, `delta` or the
/// episode count the calibration refuses; `OSError` when `path` cannot be written.
#[pyfunction]
#[pyo3(signature = (episodes, score = "stac-mmd", delta = 0.05, *, execution_horizon = 8, rule = "conformal", dims = None, path = None))]
#[allow(clippy::too_many_arguments, clippy::needless_pass_by_value)]
pub fn calibrate(
    py: Python<'_>,
    episodes: &Bound<'_, PyAny>,
    score: &str,
    delta: f64,
    execution_horizon: usize,
    rule: &str,
    dims: Option<Vec<usize>>,
    path: Option<PathBuf>,
) -> PyResult<PyCalibration> {
    // `vigil.Episode`s (or a score other than STAC): the Scorer's calibration, any policy-free score.
    let first_is_episode = episodes
        .try_iter()
        .ok()
        .and_then(|mut it| it.next())
        .and_then(Result::ok)
        .is_some_and(|e| e.cast::<crate::scores::PyEpisode>().is_ok());
    if first_is_episode || Statistic::from_name(score).is_err() {
        return crate::scores::calibrate_episodes(py, episodes, score, delta, rule, dims, path);
    }
    let rule = parse_rule(rule)?;
    // Borrow every step's array first (this needs the GIL), then score without it.
    let mut borrowed: Vec<Vec<PyReadonlyArrayDyn<'_, f32>>> = Vec::new();
    let mut shape_hint: Option<(usize, usize)> = None;
    for (e, episode) in episodes
        .try_iter()
        .map_err(|_| BindingError::argument("episodes", "expected a sequence of episodes"))?
        .enumerate()
    {
        let episode = episode?;
        let mut steps = Vec::new();
        let iter = episode.try_iter().map_err(|_| {
            BindingError::argument(
                format!("episodes[{e}]"),
                "expected a sequence of [B, h, A] arrays",
            )
        })?;
        for (t, step) in iter.enumerate() {
            let step = step?;
            let name = format!("episodes[{e}][{t}]");
            let dims = match shape_hint {
                Some((h, a)) => [Dim::Any("B"), Dim::Is("h", h), Dim::Is("A", a)],
                None => [Dim::Any("B"), Dim::Any("h"), Dim::Any("A")],
            };
            let array: PyReadonlyArrayDyn<'_, f32> =
                arrays::borrow(&step, &name, "float32", &dims)?;
            let shape = array.shape();
            if shape[0] == 0 {
                return Err(
                    BindingError::argument(name, "expected at least one chunk (B >= 1)").into(),
                );
            }
            shape_hint.get_or_insert((shape[1], shape[2]));
            steps.push(array);
        }
        if steps.is_empty() {
            return Err(BindingError::argument(
                format!("episodes[{e}]"),
                "an episode needs at least one step",
            )
            .into());
        }
        borrowed.push(steps);
    }
    let Some((horizon, action_dim)) = shape_hint else {
        return Err(BindingError::argument("episodes", "expected at least one episode").into());
    };
    let config = stac_config(score, horizon, execution_horizon, action_dim, dims)?;
    let mut views: Vec<Vec<(&[f32], Vec<usize>)>> = Vec::with_capacity(borrowed.len());
    for (e, steps) in borrowed.iter().enumerate() {
        let mut v = Vec::with_capacity(steps.len());
        for (t, array) in steps.iter().enumerate() {
            v.push((
                arrays::slice(array, &format!("episodes[{e}][{t}]"))?,
                array.shape().to_vec(),
            ));
        }
        views.push(v);
    }
    let calibration = py.detach(|| -> PyResult<Calibration> {
        let scores: Vec<f64> = views
            .par_iter()
            .enumerate()
            .map(|(e, steps)| -> PyResult<f64> {
                let mut detector = StacDetector::from_config(config.clone(), f64::INFINITY)
                    .map_err(|err| error::monitor(&err))?;
                let mut last = 0.0;
                for (t, (values, shape)) in steps.iter().enumerate() {
                    arrays::check_finite(values, shape, &format!("episodes[{e}][{t}]"))?;
                    last = detector
                        .observe(values, shape[0])
                        .map_err(|err| error::monitor(&err))?
                        .cumulative;
                }
                Ok(last)
            })
            .collect::<PyResult<_>>()?;
        let calibration =
            Calibration::stac(&config, scores, delta, rule).map_err(|e| error::monitor(&e))?;
        if let Some(path) = &path {
            calibration.save(path).map_err(|e| error::monitor(&e))?;
        }
        Ok(calibration)
    })?;
    Ok(PyCalibration { inner: calibration })
}

/// Times `StacDetector.observe`'s Rust call alone, for `examples/python/bench.py`: a fresh detector of
/// `detector`'s config observes `steps` (each `[B, h, A]` float32) in order, `repeats` times over (reset
/// between passes), with the GIL released; returns the seconds per `observe` call.
///
/// # Errors
/// `ValueError` for a bad batch, no step or no repeat.
#[pyfunction]
#[pyo3(name = "_time_rust_observe")]
#[allow(clippy::needless_pass_by_value)] // PyO3 extracts arguments as owned values
pub fn time_rust_observe(
    py: Python<'_>,
    detector: &PyStacDetector,
    steps: Vec<Bound<'_, PyAny>>,
    repeats: usize,
) -> PyResult<f64> {
    let config = detector.inner.config().clone();
    let dims = [
        Dim::Any("B"),
        Dim::Is("h", config.horizon),
        Dim::Is("A", config.action_dim),
    ];
    let arrays: Vec<PyReadonlyArrayDyn<'_, f32>> = steps
        .iter()
        .enumerate()
        .map(|(t, s)| arrays::borrow(s, &format!("steps[{t}]"), "float32", &dims))
        .collect::<Result<_, _>>()?;
    let views: Vec<(&[f32], usize)> = arrays
        .iter()
        .enumerate()
        .map(|(t, a)| Ok((arrays::slice(a, &format!("steps[{t}]"))?, a.shape()[0])))
        .collect::<Result<_, BindingError>>()?;
    if views.is_empty() || repeats == 0 {
        return Err(
            BindingError::argument("steps", "need at least one step and one repeat").into(),
        );
    }
    py.detach(|| -> PyResult<f64> {
        let mut det =
            StacDetector::from_config(config, f64::INFINITY).map_err(|e| error::monitor(&e))?;
        let start = std::time::Instant::now();
        for _ in 0..repeats {
            det.reset();
            for (values, batch) in &views {
                std::hint::black_box(
                    det.observe(values, *batch)
                        .map_err(|e| error::monitor(&e))?,
                );
            }
        }
        Ok(start.elapsed().as_secs_f64() / (repeats * views.len()) as f64)
    })
}
