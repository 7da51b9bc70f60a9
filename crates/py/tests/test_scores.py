"""vigil.Episode, vigil.Scorer, vigil.Detector and vigil.read_rollouts: the policy-free scores from
Python, offline and streaming, against independent numpy computations."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import vigil

H, K, A, B = 16, 8, 2, 6


def episode(
    seed: int, steps: int = 9, *, success: bool = True, window: int = 10
) -> tuple[vigil.Episode, np.ndarray, np.ndarray, np.ndarray]:
    """A random episode, with the arrays it was made from."""
    rng = np.random.default_rng(seed)
    samples = rng.normal(size=(steps, B, H, A)).astype(np.float32)
    executed = (samples[:, 0] + 0.1 * rng.normal(size=(steps, H, A))).astype(np.float32)
    windows = rng.normal(size=(steps, window)).astype(np.float32)
    return vigil.Episode(
        samples,
        executed=executed,
        obs_windows=windows,
        execution_horizon=K,
        success=success,
        seed=seed,
    ), samples, executed, windows


def numpy_temporal_min(samples: np.ndarray, executed: np.ndarray) -> list[float]:
    """The executed chunk's unexecuted tail against the nearest current sample's head."""
    out = [math.nan]
    for t in range(1, len(samples)):
        tail = executed[t - 1, K:].astype(np.float64)
        heads = samples[t, :, : H - K].astype(np.float64)
        out.append(float(np.sqrt(((heads - tail) ** 2).sum(axis=(1, 2))).min()))
    return out


def numpy_output_variance(samples: np.ndarray) -> list[float]:
    """The population variance over the batch, averaged over horizon and dimensions."""
    return [float(s.astype(np.float64).var(axis=0).mean()) for s in samples]


def test_episode_properties_and_the_default_executed_chunk() -> None:
    ep, samples, _, _ = episode(0)
    assert (ep.steps, ep.batch, ep.horizon, ep.execution_horizon, ep.action_dim) == (9, B, H, K, A)
    assert ep.env_steps == [t * K for t in range(9)] and ep.seed == 0 and ep.success
    # Without `executed`, each step's first sample is the executed chunk.
    bare = vigil.Episode(samples, execution_horizon=K)
    got = vigil.Scorer("temporal-min").step_scores(bare)
    want = numpy_temporal_min(samples, samples[:, 0])
    assert np.isnan(got[0]) and np.allclose(got[1:], want[1:], rtol=1e-9)


def test_temporal_min_and_output_variance_match_numpy() -> None:
    ep, samples, executed, _ = episode(1)
    got = vigil.Scorer("temporal-min").step_scores(ep)
    want = numpy_temporal_min(samples, executed)
    assert np.isnan(got[0])
    assert np.allclose(got[1:], want[1:], rtol=1e-9)
    var = vigil.Scorer("output-variance").step_scores(ep)
    assert np.allclose(var, numpy_output_variance(samples), rtol=1e-9)
    cum = vigil.Scorer("output-variance").cumulative(ep)
    assert np.allclose(cum, np.cumsum(numpy_output_variance(samples)), rtol=1e-9)
    assert list(vigil.Scorer("elapsed-time").cumulative(ep)) == [float(t + 1) for t in range(9)]


def test_vigil_calibrate_takes_episodes_and_any_policy_free_score() -> None:
    episodes = [episode(s)[0] for s in range(12)]
    a = vigil.calibrate(episodes, score="temporal-min", delta=0.2)
    b = vigil.Scorer("temporal-min").calibrate(episodes, delta=0.2)
    assert (a.score_name, a.threshold, a.scores) == (b.score_name, b.threshold, b.scores)
    stac = vigil.calibrate(episodes, score="stac-mmd", delta=0.2)
    assert stac.threshold == vigil.Scorer("stac-mmd").calibrate(episodes, delta=0.2).threshold
    arrays = [[np.zeros((B, H, A), dtype=np.float32)] * 3] * 5
    with pytest.raises(ValueError, match=r"episodes\[0\]: expected a vigil.Episode"):
        vigil.calibrate(arrays, score="temporal-min")


def test_calibrate_is_the_conformal_quantile_of_each_episodes_maximum(tmp_path: Path) -> None:
    episodes = [episode(s)[0] for s in range(20)]
    scorer = vigil.Scorer("temporal-min")
    path = tmp_path / "temporal-min.json"
    cal = scorer.calibrate(episodes, delta=0.1, path=path)
    maxima = sorted(float(scorer.cumulative(e).max()) for e in episodes)
    rank = math.ceil((len(maxima) + 1) * (1 - 0.1))
    assert cal.threshold == pytest.approx(maxima[rank - 1], rel=1e-12)
    assert cal.score_name == "temporal-min" and cal.episodes == 20
    assert vigil.Calibration.load(path).threshold == cal.threshold


@pytest.mark.parametrize(
    "score", ["stac-mmd", "stac-rkl", "output-variance", "temporal-min", "rnd", "elapsed-time"]
)
def test_the_detector_streams_the_scorers_values(score: str) -> None:
    episodes = [episode(s)[0] for s in range(12)]
    cal = vigil.Scorer(score).calibrate(episodes, delta=0.2)
    offline = vigil.Scorer.from_calibration(cal)
    test, samples, executed, windows = episode(99, steps=11, success=False)
    want = offline.step_scores(test)
    want_cum = offline.cumulative(test)
    det = vigil.Detector(cal, execution_horizon=K)
    det.reset(seed=99)
    first_alarm = None
    for t in range(test.steps):
        v = det.observe(samples[t], executed[t], windows[t])
        if np.isnan(want[t]):
            assert v.score is None
        else:
            assert v.score == pytest.approx(want[t], rel=1e-6, abs=1e-12)
        assert v.cumulative == pytest.approx(want_cum[t], rel=1e-6, abs=1e-12)
        if first_alarm is None and want_cum[t] > cal.threshold:
            first_alarm = t
        assert v.first_alarm_step == first_alarm and v.alarm == (first_alarm is not None)
    assert det.steps == test.steps
    det.reset()
    assert det.steps == 0 and det.cumulative == 0.0


def test_a_stac_calibration_from_vigil_calibrate_streams_like_the_stac_detector() -> None:
    rng = np.random.default_rng(3)
    episodes = [[rng.normal(size=(B, H, A)).astype(np.float32) for _ in range(6)] for _ in range(10)]
    cal = vigil.calibrate(episodes, delta=0.2)
    det = vigil.Detector(cal)  # the STAC config records k
    stac = vigil.StacDetector(cal)
    for step in episodes[0]:
        a, b = det.observe(step), stac.observe(step)
        assert (a.score, a.alarm) == (b.score, b.alarm)
        assert a.cumulative == pytest.approx(b.cumulative, rel=1e-12)
    with pytest.raises(ValueError, match="execution_horizon"):
        vigil.Detector(cal, execution_horizon=4)


def test_read_rollouts_gives_the_recorded_episodes(rollouts: Path) -> None:
    episodes = vigil.read_rollouts(rollouts)
    assert len(episodes) == 4
    ep = episodes[0]
    assert (ep.batch, ep.horizon, ep.action_dim) == (8, 16, 2)
    assert ep.source == (str(rollouts), 0)
    values = vigil.Scorer("stac-mmd").step_scores(ep)
    assert len(values) == ep.steps and np.isnan(values[0]) and (values[1:] >= 0).all()
    with pytest.raises(FileNotFoundError):
        vigil.read_rollouts(rollouts / "missing")


def test_bad_input_names_the_argument_and_the_value() -> None:
    ep, samples, executed, windows = episode(5)
    with pytest.raises(ValueError, match=r"samples: expected a float32 numpy array of shape \[T, B, h, A\]"):
        vigil.Episode(samples[0])
    with pytest.raises(ValueError, match=r"executed: expected a float32 numpy array of shape \[T=9"):
        vigil.Episode(samples, executed=executed[:3])
    bad = samples.copy()
    bad[2, 1, 3, 0] = np.nan
    with pytest.raises(ValueError, match=r"samples\[2, 1, 3, 0\]: value NaN is not finite"):
        vigil.Episode(bad)
    with pytest.raises(ValueError, match="execution_horizon: expected 1..=16"):
        vigil.Episode(samples, execution_horizon=17)
    with pytest.raises(ValueError, match="unknown score function"):
        vigil.Scorer("no-such-score")
    with pytest.raises(ValueError, match="needs vigil's diffusion policy"):
        vigil.Scorer("ddpm-loss")
    # rnd reads the observation window.
    no_window = vigil.Episode(samples, executed=executed, execution_horizon=K)
    with pytest.raises(ValueError, match="observation.window"):
        vigil.Scorer("rnd").calibrate([no_window] * 5)
    cal = vigil.Scorer("temporal-min").calibrate([episode(s)[0] for s in range(10)], delta=0.2)
    with pytest.raises(ValueError, match="execution_horizon: needed for score temporal-min"):
        vigil.Detector(cal)
    det = vigil.Detector(cal, execution_horizon=K)
    with pytest.raises(ValueError, match="action.chunk"):
        det.observe(samples[0])
    assert det.steps == 0
    det.observe(samples[0], executed[0])
    with pytest.raises(ValueError, match="observed batch"):
        det.observe(samples[1][:3], executed[1])
    with pytest.raises(ValueError, match=r"samples: expected a C-contiguous array"):
        det.observe(np.asfortranarray(samples[1]), executed[1])
    assert det.observe(samples[1], executed[1]).step == 1
