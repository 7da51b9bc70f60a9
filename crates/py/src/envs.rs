//! `vigil._vigil.PushTBatch`: many PushT simulators stepped in one call (the engine under
//! `vigil.envs.PushT` and `vigil.envs.PushTVectorEnv`).
//!
//! The episode bookkeeping follows gym-pusht, not [`PushTEnv`]'s own: `terminated` is
//! `coverage > 0.95` at every step (stepping on after it is allowed, as in gym-pusht), and `truncated`
//! only comes from `max_episode_steps` when one is set (gymnasium's `TimeLimit` does it for the single
//! env, as for gym-pusht).

use numpy::ndarray::{Array1, Array2, Array3, Array4};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArray4, PyReadonlyArrayDyn};
use numpy::{PyArrayDescrMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rayon::prelude::*;
use vigil_core::{Env, Step};
use vigil_envs::pusht::{GOAL_POSE, PushTConfig, PushTEnv, PushTInfo, PushTObs, Variation};

use crate::arrays::{self, Dim};
use crate::error::{self, BindingError};

/// What `PushTBatch.step` returns, one row per environment.
type StepArrays<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray2<f64>>,
);

/// `num_envs` PushT simulators (gym-pusht 0.1.8's physics and resets), stepped together.
#[pyclass(name = "PushTBatch", module = "vigil._vigil")]
pub struct PyPushTBatch {
    envs: Vec<PushTEnv>,
    max_episode_steps: Option<usize>,
}

/// One environment's row of a step: state, reward, terminated, truncated, and the info row
/// `[coverage, block_x, block_y, block_angle, agent_vx, agent_vy]`.
struct Row {
    state: [f64; 5],
    reward: f64,
    terminated: bool,
    truncated: bool,
    info: [f64; INFO_WIDTH],
}

const INFO_WIDTH: usize = 6;

fn info_row(coverage: f64, info: Option<&PushTInfo>, env: &PushTEnv) -> [f64; INFO_WIDTH] {
    let sim = env.sim_state();
    let velocity = info.map_or(sim.agent_velocity, |i| i.agent_velocity);
    [
        coverage,
        sim.block.x,
        sim.block.y,
        sim.block.angle_rad,
        velocity[0],
        velocity[1],
    ]
}

/// A float64 copy of an `[N, 2]` float32 or float64 action array (float32 is gym-pusht's action dtype).
fn actions_f64(actions: &Bound<'_, PyAny>, n: usize) -> Result<Vec<f64>, BindingError> {
    let dims = [Dim::Is("N", n), Dim::Is("2", 2)];
    let is_f32 = actions
        .cast::<PyUntypedArray>()
        .is_ok_and(|a| a.dtype().is_equiv_to(&numpy::dtype::<f32>(actions.py())));
    let values: Vec<f64> = if is_f32 {
        let a: PyReadonlyArrayDyn<'_, f32> = arrays::borrow(actions, "actions", "float32", &dims)?;
        arrays::slice(&a, "actions")?
            .iter()
            .map(|&v| f64::from(v))
            .collect()
    } else {
        let a: PyReadonlyArrayDyn<'_, f64> =
            arrays::borrow(actions, "actions", "float32 or float64", &dims)?;
        arrays::slice(&a, "actions")?.to_vec()
    };
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(BindingError::argument(
            format!("actions[{}, {}]", i / 2, i % 2),
            format!("value {} is not finite", values[i]),
        ));
    }
    Ok(values)
}

impl PyPushTBatch {
    fn env(&mut self, index: usize) -> Result<&mut PushTEnv, BindingError> {
        let len = self.envs.len();
        self.envs.get_mut(index).ok_or(BindingError::Index {
            what: "environment",
            index,
            len,
        })
    }

    fn step_one(env: &mut PushTEnv, action: [f64; 2], max_steps: Option<usize>) -> PyResult<Row> {
        let Step {
            obs, reward, info, ..
        } = env.step(&action).map_err(|e| error::env(&e))?;
        let terminated = info.success;
        let truncated = !terminated && max_steps.is_some_and(|m| env.elapsed_steps() >= m);
        Ok(Row {
            state: obs.state,
            reward,
            terminated,
            truncated,
            info: info_row(info.coverage, Some(&info), env),
        })
    }

    fn reset_row(obs: &PushTObs, env: &PushTEnv) -> Row {
        Row {
            state: obs.state,
            reward: 0.0,
            terminated: false,
            truncated: false,
            info: info_row(env.coverage(), None, env),
        }
    }
}

fn state_array<'py>(py: Python<'py>, obs: &PushTObs) -> Bound<'py, PyArray1<f64>> {
    Array1::from(obs.state.to_vec()).into_pyarray(py)
}

#[pymethods]
impl PyPushTBatch {
    /// `num_envs` simulators. `variation` is a named variation of `vigil pusht` (`"default"` is
    /// gym-pusht exactly); `max_episode_steps` sets `truncated` (None: never, as gym-pusht's env itself).
    #[new]
    #[pyo3(signature = (num_envs, *, max_episode_steps = None, variation = "default"))]
    fn new(num_envs: usize, max_episode_steps: Option<usize>, variation: &str) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(BindingError::argument("num_envs", "must be >= 1, got 0").into());
        }
        if max_episode_steps == Some(0) {
            return Err(BindingError::argument("max_episode_steps", "must be >= 1, got 0").into());
        }
        let variation = Variation::from_name(variation).map_err(|e| error::env(&e))?;
        let config = PushTConfig {
            // The bindings keep the episode bookkeeping (see the module docs).
            max_episode_steps: usize::MAX,
            terminate_on_success: false,
            variation,
            ..PushTConfig::default()
        };
        let env = PushTEnv::try_new(config).map_err(|e| error::env(&e))?;
        Ok(Self {
            envs: vec![env; num_envs],
            max_episode_steps,
        })
    }

    /// The number of simulators.
    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Starts environment `index` from `state = [agent_x, agent_y, block_x, block_y, block_angle]`
    /// placed as gym-pusht places its reset draw (the block's position set before its angle), then one
    /// 0.01 s physics step; `variation_seed` draws the variation's parameters. Returns the observation.
    fn reset_to_state<'py>(
        &mut self,
        py: Python<'py>,
        index: usize,
        state: [f64; 5],
        variation_seed: u64,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let obs = self
            .env(index)?
            .reset_to_state(state, true, variation_seed)
            .map_err(|e| error::env(&e))?;
        Ok(state_array(py, &obs))
    }

    /// Resets environment `index` as gym-pusht 0.1.8's `reset(seed=seed)` does, with the draw made in
    /// Rust (`vigil_envs`'s own numpy-compatible generator). Returns the observation.
    fn reset_seeded<'py>(
        &mut self,
        py: Python<'py>,
        index: usize,
        seed: u64,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let obs = self.env(index)?.reset(seed);
        Ok(state_array(py, &obs))
    }

    /// gym-pusht 0.1.8's reset draw for `seed` (before placement), made in Rust.
    #[staticmethod]
    fn sample_reset_state(seed: u64) -> [f64; 5] {
        PushTEnv::sample_reset_state(seed)
    }

    /// Steps every environment towards its target in `actions` (`[N, 2]`, float32 or float64), in
    /// parallel with the GIL released.
    ///
    /// Environments whose `reset_mask` entry is true are reset instead (gymnasium's next-step
    /// autoreset): to their row of `reset_states` (`[N, 5]`) with their `variation_seeds`, and report
    /// reward 0, not terminated, not truncated.
    ///
    /// Returns `(states [N, 5], rewards [N], terminated [N], truncated [N], info [N, 6])`, the info
    /// columns being `coverage, block_x, block_y, block_angle, agent_vx, agent_vy` (the block pose is the
    /// body origin, angle unwrapped).
    #[pyo3(signature = (actions, reset_mask = None, reset_states = None, variation_seeds = None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        reset_mask: Option<Vec<bool>>,
        reset_states: Option<Vec<[f64; 5]>>,
        variation_seeds: Option<Vec<u64>>,
    ) -> PyResult<StepArrays<'py>> {
        let n = self.envs.len();
        let actions = actions_f64(actions, n)?;
        let mask = reset_mask.unwrap_or_else(|| vec![false; n]);
        if mask.len() != n {
            return Err(BindingError::argument(
                "reset_mask",
                format!("expected {n} entries, got {}", mask.len()),
            )
            .into());
        }
        let resets = if mask.iter().any(|&m| m) {
            let states = reset_states.ok_or_else(|| {
                BindingError::argument("reset_states", "required when reset_mask has a true entry")
            })?;
            let seeds = variation_seeds.unwrap_or_else(|| vec![0; n]);
            if states.len() != n || seeds.len() != n {
                return Err(BindingError::argument(
                    "reset_states",
                    format!(
                        "expected {n} states and {n} variation seeds, got {} and {}",
                        states.len(),
                        seeds.len()
                    ),
                )
                .into());
            }
            if let Some(i) = states.iter().position(|s| s.iter().any(|v| !v.is_finite())) {
                return Err(BindingError::argument(
                    format!("reset_states[{i}]"),
                    format!("{:?} is not finite", states[i]),
                )
                .into());
            }
            Some((states, seeds))
        } else {
            None
        };
        let max_steps = self.max_episode_steps;
        let envs = &mut self.envs;
        let rows: Vec<Row> = py.detach(|| -> PyResult<Vec<Row>> {
            let work = |(i, env): (usize, &mut PushTEnv)| -> PyResult<Row> {
                if let Some((states, seeds)) = resets.as_ref().filter(|_| mask[i]) {
                    let obs = env
                        .reset_to_state(states[i], true, seeds[i])
                        .map_err(|e| error::env(&e))?;
                    return Ok(Self::reset_row(&obs, env));
                }
                Self::step_one(env, [actions[2 * i], actions[2 * i + 1]], max_steps)
            };
            if envs.len() == 1 {
                envs.iter_mut().enumerate().map(work).collect()
            } else {
                envs.par_iter_mut().enumerate().map(work).collect()
            }
        })?;
        let states: Vec<f64> = rows.iter().flat_map(|r| r.state).collect();
        let infos: Vec<f64> = rows.iter().flat_map(|r| r.info).collect();
        let shape_err = |e: numpy::ndarray::ShapeError| BindingError::argument("step", e);
        Ok((
            Array2::from_shape_vec((n, 5), states)
                .map_err(shape_err)?
                .into_pyarray(py),
            rows.iter()
                .map(|r| r.reward)
                .collect::<Array1<f64>>()
                .into_pyarray(py),
            rows.iter()
                .map(|r| r.terminated)
                .collect::<Array1<bool>>()
                .into_pyarray(py),
            rows.iter()
                .map(|r| r.truncated)
                .collect::<Array1<bool>>()
                .into_pyarray(py),
            Array2::from_shape_vec((n, INFO_WIDTH), infos)
                .map_err(shape_err)?
                .into_pyarray(py),
        ))
    }

    /// The current states `[N, 5]` (agent xy, block xy, block angle mod 2 pi).
    fn states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let flat: Vec<f64> = self.envs.iter().flat_map(|e| e.observe().state).collect();
        Array2::from_shape_vec((self.envs.len(), 5), flat)
            .unwrap_or_else(|_| unreachable!("five values per environment"))
            .into_pyarray(py)
    }

    /// The current keypoint observations `[N, 20]`: the 9 block keypoints `(x, y)` of
    /// diffusion_policy's keypoint PushT, then the agent `(x, y)` (what `models/pusht-dp` observes).
    fn keypoints<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let flat: Vec<f64> = self
            .envs
            .iter()
            .flat_map(|e| e.observe().keypoints)
            .collect();
        Array2::from_shape_vec((self.envs.len(), 20), flat)
            .unwrap_or_else(|_| unreachable!("twenty values per environment"))
            .into_pyarray(py)
    }

    /// Environment `index` drawn at `size x size` pixels, `[size, size, 3]` uint8 (the last action as a
    /// red cross when `show_action`).
    #[pyo3(signature = (index, size, show_action = false))]
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        index: usize,
        size: u32,
        show_action: bool,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        check_size(size)?;
        let image = self.env(index)?.render(size, show_action);
        let side = image.height as usize;
        Ok(
            Array3::from_shape_vec((side, image.width as usize, 3), image.data)
                .map_err(|e| BindingError::argument("size", e))?
                .into_pyarray(py),
        )
    }

    /// Every environment drawn at `size x size`, `[N, size, size, 3]` uint8, in parallel with the GIL
    /// released.
    fn render_all<'py>(&self, py: Python<'py>, size: u32) -> PyResult<Bound<'py, PyArray4<u8>>> {
        check_size(size)?;
        let envs = &self.envs;
        let flat: Vec<u8> = py.detach(|| {
            envs.par_iter()
                .flat_map_iter(|e| e.render(size, false).data)
                .collect()
        });
        let side = size as usize;
        Ok(Array4::from_shape_vec((envs.len(), side, side, 3), flat)
            .map_err(|e| BindingError::argument("size", e))?
            .into_pyarray(py))
    }

    /// The goal pose `[x, y, angle]` of environment `index` (gym-pusht's `goal_pose`; only the
    /// `goal-shift` variation moves it).
    fn goal_pose(&mut self, index: usize) -> PyResult<[f64; 3]> {
        let goal = self.env(index)?.variation_params().goal;
        Ok([goal.x, goal.y, goal.angle_rad])
    }

    /// The default goal pose `[256, 256, pi / 4]`.
    #[staticmethod]
    fn default_goal_pose() -> [f64; 3] {
        [GOAL_POSE.x, GOAL_POSE.y, GOAL_POSE.angle_rad]
    }
}

fn check_size(size: u32) -> Result<(), BindingError> {
    if (1..=4096).contains(&size) {
        Ok(())
    } else {
        Err(BindingError::argument(
            "size",
            format!("must be in 1..=4096, got {size}"),
        ))
    }
}
