"""vigil/PushT-v0 and PushTVectorEnv: gymnasium compatibility, gym-pusht's resets, determinism."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

import vigil  # noqa: F401  (registers vigil/PushT-v0)
from vigil._vigil import PushTBatch
from vigil.envs import PushT, PushTVectorEnv, draw_reset_state, environment_state


def gym_pusht_resets(repo: Path) -> list[dict]:
    path = repo / "crates" / "envs" / "tests" / "fixtures" / "gym_pusht_resets.json"
    return json.loads(path.read_text())["resets"]


@pytest.mark.parametrize(
    "obs_type", ["state", "environment_state_agent_pos", "keypoints", "pixels", "pixels_agent_pos"]
)
def test_check_env_passes(obs_type: str) -> None:
    env = gym.make("vigil/PushT-v0", obs_type=obs_type).unwrapped  # with its spec
    assert isinstance(env, PushT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any other checker warning fails the test
        # gym-pusht's own action space, Box(0, 512), draws the checker's advice to normalise it.
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        check_env(env, skip_render_check=False)


def test_registered_env_has_gym_pusht_spaces() -> None:
    env = gym.make("vigil/PushT-v0")
    assert env.spec is not None and env.spec.max_episode_steps == 300
    assert env.action_space == gym.spaces.Box(0, 512, (2,), np.float32)
    space = env.observation_space
    assert space.dtype == np.float64 and space.shape == (5,)
    np.testing.assert_array_equal(space.low, [0, 0, 0, 0, 0])
    np.testing.assert_array_equal(space.high, [512, 512, 512, 512, 2 * np.pi])
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float64 and obs in space
    assert set(info) == {"pos_agent", "vel_agent", "block_pose", "goal_pose", "coverage", "is_success"}
    np.testing.assert_array_equal(info["goal_pose"], [256, 256, np.pi / 4])
    frame = env.render()
    assert frame.shape == (680, 680, 3) and frame.dtype == np.uint8
    keypoints = gym.make("vigil/PushT-v0", obs_type="keypoints").reset(seed=0)[0]
    assert keypoints.shape == (20,)
    np.testing.assert_array_equal(keypoints[18:], obs[:2])  # the agent comes last
    pixels = gym.make("vigil/PushT-v0", obs_type="pixels_agent_pos").reset(seed=0)[0]
    assert pixels["pixels"].shape == (96, 96, 3)
    np.testing.assert_array_equal(pixels["agent_pos"], obs[:2])


def test_resets_match_gym_pusht_seed_for_seed(repo: Path) -> None:
    env = PushT()
    sim = PushTBatch(1)
    close = 0
    resets = gym_pusht_resets(repo)
    for r in resets:
        seed = r["seed"]
        # The draw from gymnasium's np_random is gym-pusht's, value for value ...
        assert draw_reset_state(seeding.np_random(seed)[0]).tolist() == r["sampled"]
        # ... and vigil's Rust draw for the same seed is the same too.
        assert list(PushTBatch.sample_reset_state(seed)) == r["sampled"]
        obs, _ = env.reset(seed=seed)
        # The placement is the Rust env's own reset(seed), bit for bit.
        np.testing.assert_array_equal(obs, sim.reset_seeded(0, seed))
        want = np.array(r["obs_after_reset"])
        diff = np.abs(obs - want)
        diff[4] = min(diff[4], 2 * math.pi - diff[4])
        # rapier2d vs pymunk: 1e-3 px except where the draw overlaps a wall or the agent overlaps the
        # block, which the two engines resolve differently (crates/envs/tests/gym_pusht_resets.rs).
        assert diff[:4].max() < 1.0 and diff[4] < 0.02, (seed, obs, want)
        close += bool(diff[:4].max() < 1e-3 and diff[4] < 1e-5)
    assert close >= 0.8 * len(resets)


def test_environment_state_is_gym_pusht_s(repo: Path) -> None:
    resets = gym_pusht_resets(repo)
    # The vertices as gym-pusht lists them, from gym-pusht's own state: the formula, to rounding.
    for r in resets:
        got = environment_state(np.array(r["obs_after_reset"]))
        np.testing.assert_allclose(got, r["environment_state_after_reset"], rtol=0, atol=1e-9)
    # From our env after the same reset, as close as the state itself is (the engines differ where a
    # draw overlaps; test_resets_match_gym_pusht_seed_for_seed): within 1e-2 px for 80 % of seeds.
    env = PushT(obs_type="environment_state_agent_pos")
    vec = PushTVectorEnv(num_envs=2, obs_type="environment_state_agent_pos")
    close = 0
    for r in resets:
        obs, _ = env.reset(seed=r["seed"])
        assert obs["environment_state"].dtype == np.float64 and obs["environment_state"].shape == (16,)
        np.testing.assert_array_equal(obs["agent_pos"], r["obs_after_reset"][:2])
        close += bool(np.abs(obs["environment_state"] - r["environment_state_after_reset"]).max() < 1e-2)
    assert close >= 0.8 * len(resets)
    obs, _ = vec.reset(seed=resets[0]["seed"])
    assert obs["environment_state"].shape == (2, 16) and obs["agent_pos"].shape == (2, 2)
    first, _ = env.reset(seed=resets[0]["seed"])
    np.testing.assert_array_equal(obs["environment_state"][0], first["environment_state"])


def test_unseeded_reset_continues_the_seeded_stream() -> None:
    env = PushT()
    first, _ = env.reset(seed=3)
    second, _ = env.reset()
    assert not np.array_equal(first, second)
    # gym-pusht draws the second episode from the same np_random, continuing after the first draw.
    np.testing.assert_array_equal(second, expected_obs_after_second_reset(3))


def _second_draw(seed: int) -> np.random.Generator:
    """gymnasium's np_random for `seed`, after the first episode's draw."""
    rng = seeding.np_random(seed)[0]
    draw_reset_state(rng)
    return rng


def expected_obs_after_second_reset(seed: int) -> np.ndarray:
    env = PushT()
    obs, _ = env.reset(options={"reset_to_state": draw_reset_state(_second_draw(seed))})
    return obs


def rollout(env: gym.Env, seed: int, steps: int) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(0, 512, size=2).astype(np.float32))
        out.append(obs)
    return out


def test_same_seed_same_actions_same_trajectory() -> None:
    a = rollout(PushT(), 11, 40)
    b = rollout(PushT(), 11, 40)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    c = rollout(PushT(), 12, 40)
    assert not np.array_equal(a[-1], c[-1])


def test_vector_env_steps_as_single_envs_with_next_step_autoreset() -> None:
    n = 4
    envs = gym.make_vec("vigil/PushT-v0", num_envs=n, vectorization_mode="vector_entry_point")
    assert isinstance(envs.unwrapped, PushTVectorEnv)
    assert envs.observation_space.shape == (n, 5) and envs.action_space.shape == (n, 2)
    singles = [PushT() for _ in range(n)]
    obs, infos = envs.reset(seed=100)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(obs[i], env.reset(seed=100 + i)[0])
    assert infos["coverage"].shape == (n,) and infos["_coverage"].all()
    rng = np.random.default_rng(0)
    for _ in range(5):
        actions = rng.uniform(0, 512, size=(n, 2)).astype(np.float32)
        obs, rewards, terminated, truncated, _ = envs.step(actions)
        for i, env in enumerate(singles):
            o, r, term, trunc, _ = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rewards[i] == r and terminated[i] == term and not truncated[i]


def test_vector_env_truncates_then_resets_from_each_envs_own_stream() -> None:
    envs = PushTVectorEnv(num_envs=3, max_episode_steps=2)
    envs.reset(seed=[5, 6, 7])
    actions = np.full((3, 2), 256.0)
    envs.step(actions)
    _, _, terminated, truncated, _ = envs.step(actions)
    assert truncated.all() and not terminated.any()
    obs, rewards, terminated, truncated, _ = envs.step(actions)  # the autoreset step
    assert (rewards == 0).all() and not terminated.any() and not truncated.any()
    for i, seed in enumerate([5, 6, 7]):
        np.testing.assert_array_equal(obs[i], expected_obs_after_second_reset(seed))


@pytest.mark.parametrize(
    ("action", "error", "message"),
    [
        (np.array([np.nan, 1.0]), ValueError, r"actions\[0, 0\]: value NaN is not finite"),
        (np.array([1.0, 2.0, 3.0]), ValueError, r"action: expected shape \(2,\)"),
    ],
)
def test_bad_actions_raise(action: np.ndarray, error: type, message: str) -> None:
    env = PushT()
    env.reset(seed=0)
    with pytest.raises(error, match=message):
        env.step(action)


def test_bad_vector_arguments_raise() -> None:
    envs = PushTVectorEnv(num_envs=2)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions: expected a float32 or float64 numpy array of shape \[N=2, 2=2\], got a float64 array of shape \(3, 2\)"):
        envs.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"seed: expected 2 seeds"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match=r"num_envs: must be >= 1, got 0"):
        PushTBatch(0)
    with pytest.raises(ValueError, match=r"unknown variation `wobbly`"):
        PushT(variation="wobbly")
    with pytest.raises(ValueError, match=r"obs_type: expected one of"):
        PushT(obs_type="environment_state")
    with pytest.raises(RuntimeError, match="step called before reset"):
        PushTBatch(1).step(np.zeros((1, 2)))
    with pytest.raises(IndexError, match="environment 3 out of range"):
        PushTBatch(2).reset_seeded(3, 0)
