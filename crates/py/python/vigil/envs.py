"""PushT as gymnasium environments, on vigil's rapier2d PushT (faithful to gym-pusht 0.1.8).

- :class:`PushT` is a ``gymnasium.Env`` with gym-pusht's observation and action spaces, reset draws
  and success rule, registered as ``vigil/PushT-v0`` (``import vigil`` registers it)::

      env = gymnasium.make("vigil/PushT-v0")              # obs_type="state", 300-step TimeLimit
      obs, info = env.reset(seed=0)                       # the same state as gym-pusht's reset(seed=0)

- :class:`PushTVectorEnv` is a ``gymnasium.vector.VectorEnv`` that steps ``num_envs`` simulators in
  one call into Rust (in parallel, the GIL released), with next-step autoreset as gymnasium's
  ``SyncVectorEnv``: ``gymnasium.make_vec("vigil/PushT-v0", num_envs=64,
  vectorization_mode="vector_entry_point")``.

Resets draw ``[agent_x, agent_y, block_x, block_y, block_angle]`` from the env's ``np_random``
exactly as gym-pusht 0.1.8 does (``integers(50, 450)`` twice, ``integers(100, 400)`` twice,
``uniform(-pi, pi)``), so ``reset(seed=s)`` matches gym-pusht seed for seed and ``reset()`` without
a seed continues the same stream. ``options={"reset_to_state": state}`` places a given state as
gym-pusht does (the block's position set before its angle).

Differences from gym-pusht (docs/python.md lists them): the physics is rapier2d (coverage after a
reset matches to ~1e-7, trajectories are close but not bit-identical to pymunk's); the images are
vigil's renderer (same layout and colours in spirit, not pygame's pixels); ``obs_type`` is one of
``state``, ``environment_state_agent_pos`` (gym-pusht's: the T's 8 polygon vertices in world pixels,
in gym-pusht's order, and the agent), ``pixels``, ``pixels_agent_pos`` and vigil's ``keypoints``
(diffusion_policy's 9 block keypoints then the agent, 20 values: what ``models/pusht-dp`` observes);
there is no ``human`` render mode (no window on a headless robot computer: ``rgb_array`` frames go to
any viewer), no ``block_cog`` / ``damping`` arguments (vigil's variations change the physics
instead), and ``info`` has no ``n_contacts``.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from ._vigil import PushTBatch

__all__ = ["OBS_TYPES", "PushT", "PushTVectorEnv", "draw_reset_state", "environment_state"]

OBS_TYPES = ("state", "environment_state_agent_pos", "keypoints", "pixels", "pixels_agent_pos")
# The T's two rectangles in body coordinates (pixels), each vertex in the order gym-pusht 0.1.8's
# ``get_keypoints`` lists it (pymunk's ``get_vertices`` of the cross bar, then of the stem).
_T_VERTICES = np.array(
    [
        [-60.0, 0.0], [60.0, 0.0], [60.0, 30.0], [-60.0, 30.0],
        [-15.0, 30.0], [15.0, 30.0], [15.0, 120.0], [-15.0, 120.0],
    ]
)
_ZERO_ACTION = np.zeros((1, 2))


def draw_reset_state(rng: np.random.Generator) -> np.ndarray:
    """gym-pusht 0.1.8's reset draw from ``rng``: ``[agent_x, agent_y, block_x, block_y, angle]``."""
    return np.array(
        [
            rng.integers(50, 450),
            rng.integers(50, 450),
            rng.integers(100, 400),
            rng.integers(100, 400),
            rng.uniform(-math.pi, math.pi),
        ],
        dtype=np.float64,
    )


def _state_space() -> spaces.Box:
    return spaces.Box(
        low=np.array([0, 0, 0, 0, 0], dtype=np.float64),
        high=np.array([512, 512, 512, 512, 2 * np.pi], dtype=np.float64),
        dtype=np.float64,
    )


def environment_state(states: np.ndarray) -> np.ndarray:
    """gym-pusht's ``environment_state`` of ``[..., 5]`` states (agent xy, block xy, block angle): the
    T's 8 vertices rotated by the angle about the body origin and moved to it, ``[..., 16]``
    (``[x0, y0, ..., x7, y7]``, float64)."""
    states = np.asarray(states, dtype=np.float64)
    c, s = np.cos(states[..., 4]), np.sin(states[..., 4])
    x, y = _T_VERTICES[:, 0], _T_VERTICES[:, 1]
    wx = states[..., 2, None] + c[..., None] * x - s[..., None] * y
    wy = states[..., 3, None] + s[..., None] * x + c[..., None] * y
    return np.stack([wx, wy], axis=-1).reshape(*states.shape[:-1], 16)


def _agent_pos_space() -> spaces.Box:
    return spaces.Box(
        low=np.array([0, 0], dtype=np.float64),
        high=np.array([512, 512], dtype=np.float64),
        dtype=np.float64,
    )


def _observation_space(obs_type: str, size: int) -> spaces.Space:
    if obs_type == "state":
        return _state_space()
    if obs_type == "environment_state_agent_pos":
        return spaces.Dict(
            {
                "environment_state": spaces.Box(
                    low=np.zeros(16), high=np.full((16,), 512.0), dtype=np.float64
                ),
                "agent_pos": _agent_pos_space(),
            }
        )
    if obs_type == "keypoints":
        return spaces.Box(low=0, high=512, shape=(20,), dtype=np.float64)
    pixels = spaces.Box(low=0, high=255, shape=(size, size, 3), dtype=np.uint8)
    if obs_type == "pixels":
        return pixels
    if obs_type == "pixels_agent_pos":
        return spaces.Dict({"pixels": pixels, "agent_pos": _agent_pos_space()})
    raise ValueError(f"obs_type: expected one of {OBS_TYPES}, got {obs_type!r}")


def _square(width: int, height: int, what: str) -> int:
    if width != height:
        raise ValueError(
            f"{what}_width, {what}_height: vigil renders square images, got {width} x {height}"
        )
    return int(width)


def _action_row(action: Any) -> np.ndarray:
    a = np.asarray(action)
    if a.shape != (2,):
        raise ValueError(f"action: expected shape (2,) (target x, y), got shape {a.shape}")
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float64)
    return np.ascontiguousarray(a.reshape(1, 2))


def _variation_seed(seed: int | None, rng: np.random.Generator, variation: str) -> int:
    if seed is not None:
        return int(seed)
    return 0 if variation == "default" else int(rng.integers(0, 2**63))


class PushT(gym.Env):
    """PushT (gym-pusht 0.1.8's task) on vigil's simulator; see the module docs.

    Arguments are gym-pusht's, less ``block_cog`` and ``damping``; ``variation`` picks one of vigil's
    named variations (``"default"`` is gym-pusht; ``"scale-ood"``, ``"mass-shift"``, ... are the
    out-of-distribution ones of ``vigil pusht``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        obs_type: str = "state",
        render_mode: str | None = "rgb_array",
        observation_width: int = 96,
        observation_height: int = 96,
        visualization_width: int = 680,
        visualization_height: int = 680,
        variation: str = "default",
    ) -> None:
        super().__init__()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.variation = variation
        self.observation_size = _square(observation_width, observation_height, "observation")
        self.visualization_size = _square(visualization_width, visualization_height, "visualization")
        self.observation_space = _observation_space(obs_type, self.observation_size)
        self.action_space = spaces.Box(low=0, high=512, shape=(2,), dtype=np.float32)
        self._sim = PushTBatch(1, variation=variation)

    def _obs(self, state: np.ndarray) -> Any:
        if self.obs_type == "state":
            return state
        if self.obs_type == "environment_state_agent_pos":
            return {"environment_state": environment_state(state), "agent_pos": state[:2].copy()}
        if self.obs_type == "keypoints":
            return self._sim.keypoints()[0]
        pixels = self._sim.render(0, self.observation_size)
        if self.obs_type == "pixels":
            return pixels
        return {"pixels": pixels, "agent_pos": state[:2].copy()}

    def _info(self, state: np.ndarray, info_row: np.ndarray, success: bool) -> dict[str, Any]:
        return {
            "pos_agent": state[:2].copy(),
            "vel_agent": info_row[4:6].copy(),
            "block_pose": info_row[1:4].copy(),
            "goal_pose": np.array(self._sim.goal_pose(0)),
            "coverage": float(info_row[0]),
            "is_success": bool(success),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and options.get("reset_to_state") is not None:
            state = np.asarray(options["reset_to_state"], dtype=np.float64)
            if state.shape != (5,):
                raise ValueError(
                    f"options['reset_to_state']: expected 5 values, got shape {state.shape}"
                )
        else:
            state = draw_reset_state(self.np_random)
        vseed = _variation_seed(seed, self.np_random, self.variation)
        states, _, _, _, infos = self._sim.step(
            _ZERO_ACTION, reset_mask=[True], reset_states=[state.tolist()], variation_seeds=[vseed]
        )
        return self._obs(states[0]), self._info(states[0], infos[0], False)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        states, rewards, terminated, _, infos = self._sim.step(_action_row(action))
        state = states[0]
        done = bool(terminated[0])
        return self._obs(state), float(rewards[0]), done, False, self._info(state, infos[0], done)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        return self._sim.render(0, self.visualization_size, show_action=True)


class PushTVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` PushT simulators stepped in one call (see the module docs).

    Seeds as gymnasium's ``SyncVectorEnv`` of gym-pusht envs: ``reset(seed=s)`` seeds environment
    ``i`` with ``s + i`` (or ``seed[i]`` for a list); an autoreset continues that environment's own
    generator. Episodes are truncated after ``max_episode_steps`` (300, gym-pusht's ``TimeLimit``).
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        obs_type: str = "state",
        render_mode: str | None = "rgb_array",
        max_episode_steps: int | None = 300,
        observation_width: int = 96,
        observation_height: int = 96,
        visualization_width: int = 680,
        visualization_height: int = 680,
        variation: str = "default",
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.num_envs = int(num_envs)
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.variation = variation
        self.observation_size = _square(observation_width, observation_height, "observation")
        self.visualization_size = _square(visualization_width, visualization_height, "visualization")
        self.single_observation_space = _observation_space(obs_type, self.observation_size)
        self.single_action_space = spaces.Box(low=0, high=512, shape=(2,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._sim = PushTBatch(self.num_envs, max_episode_steps=max_episode_steps, variation=variation)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def _rng(self, i: int) -> np.random.Generator:
        rng = self._rngs[i]
        if rng is None:
            rng, _ = seeding.np_random()
            self._rngs[i] = rng
        return rng

    def _draw(self, i: int, seed: int | None, given: np.ndarray | None) -> tuple[list[float], int]:
        """Seeds environment ``i`` (when ``seed`` is given) and draws its reset state, unless given."""
        if seed is not None:
            self._rngs[i], _ = seeding.np_random(int(seed))
        rng = self._rng(i)
        state = draw_reset_state(rng) if given is None else given
        return [float(v) for v in state], _variation_seed(seed, rng, self.variation)

    def _obs(self, states: np.ndarray) -> Any:
        if self.obs_type == "state":
            return states
        if self.obs_type == "environment_state_agent_pos":
            return {
                "environment_state": environment_state(states),
                "agent_pos": np.ascontiguousarray(states[:, :2]),
            }
        if self.obs_type == "keypoints":
            return self._sim.keypoints()
        pixels = self._sim.render_all(self.observation_size)
        if self.obs_type == "pixels":
            return pixels
        return {"pixels": pixels, "agent_pos": np.ascontiguousarray(states[:, :2])}

    def _infos(self, states: np.ndarray, info: np.ndarray, success: np.ndarray) -> dict[str, Any]:
        ones = np.ones(self.num_envs, dtype=bool)
        values = {
            "pos_agent": np.ascontiguousarray(states[:, :2]),
            "vel_agent": np.ascontiguousarray(info[:, 4:6]),
            "block_pose": np.ascontiguousarray(info[:, 1:4]),
            "coverage": np.ascontiguousarray(info[:, 0]),
            "is_success": success,
        }
        infos: dict[str, Any] = {}
        for key, value in values.items():
            infos[key] = value
            infos[f"_{key}"] = ones
        return infos

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"seed: expected {self.num_envs} seeds (one per environment), got {len(seeds)}"
                )
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seeds[0])
        given = None if options is None else options.get("reset_to_state")
        if given is not None:
            given = np.asarray(given, dtype=np.float64)
            if given.shape != (self.num_envs, 5):
                raise ValueError(
                    f"options['reset_to_state']: expected shape ({self.num_envs}, 5), got {given.shape}"
                )
        reset_states: list[list[float]] = []
        vseeds: list[int] = []
        for i, s in enumerate(seeds):
            state, vseed = self._draw(i, s, None if given is None else given[i])
            reset_states.append(state)
            vseeds.append(vseed)
        # Every environment masked for reset: one call resets them all and returns their infos.
        states, _, _, _, info = self._sim.step(
            np.zeros((self.num_envs, 2)),
            reset_mask=[True] * self.num_envs,
            reset_states=reset_states,
            variation_seeds=vseeds,
        )
        self._autoreset[:] = False
        return self._obs(states), self._infos(states, info, np.zeros(self.num_envs, dtype=bool))

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.ascontiguousarray(actions)
        if self._autoreset.any():
            reset_states = np.zeros((self.num_envs, 5))
            vseeds = [0] * self.num_envs
            for i in np.flatnonzero(self._autoreset):
                state, vseeds[i] = self._draw(int(i), None, None)
                reset_states[i] = state
            states, rewards, terminated, truncated, info = self._sim.step(
                actions,
                reset_mask=self._autoreset.tolist(),
                reset_states=reset_states.tolist(),
                variation_seeds=vseeds,
            )
        else:
            states, rewards, terminated, truncated, info = self._sim.step(actions)
        self._autoreset = terminated | truncated
        return self._obs(states), rewards, terminated, truncated, self._infos(states, info, terminated)

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            return None
        return tuple(self._sim.render_all(self.visualization_size))
