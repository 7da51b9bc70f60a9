"""vigil.StacDetector, vigil.calibrate and vigil.Calibration from Python."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest

import vigil
from vigil.data import Dataset

H, K, A = 16, 8, 2


def mmd_median(prev: np.ndarray, curr: np.ndarray, k: int) -> float:
    """Sentinel's STAC-MMD written independently in numpy: overlap prev[:, k:] vs curr[:, :h-k],
    RBF kernel with gamma = 1 / (2 median) of the nonzero pooled pairwise squared distances, the
    biased V-statistic."""
    h = prev.shape[1]
    x = prev[:, k:].reshape(len(prev), -1).astype(np.float64)
    y = curr[:, : h - k].reshape(len(curr), -1).astype(np.float64)
    pooled = np.concatenate([x, y])
    d2 = ((pooled[:, None, :] - pooled[None, :, :]) ** 2).sum(-1)
    gamma = 1.0 / (2.0 * np.median(d2[d2 > 0]))
    kern = np.exp(-gamma * d2)
    n = len(x)
    return float(kern[:n, :n].mean() + kern[n:, n:].mean() - 2 * kern[:n, n:].mean())


def batches(seed: int, steps: int, b: int = 32) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(b, H, A)).astype(np.float32) for _ in range(steps)]


def detector() -> vigil.StacDetector:
    return vigil.StacDetector.from_config(horizon=H, execution_horizon=K, action_dim=A)


def test_observe_matches_an_independent_numpy_mmd() -> None:
    det = detector()
    steps = batches(0, 4)
    first = det.observe(steps[0])
    assert first.score is None and first.cumulative == 0.0 and first.step == 0
    total = 0.0
    for t in range(1, 4):
        want = mmd_median(steps[t - 1], steps[t], K)
        verdict = det.observe(steps[t])
        assert verdict.score == pytest.approx(want, rel=1e-6)
        total += want
        assert verdict.cumulative == pytest.approx(total, rel=1e-6)
        assert verdict.step == t
    assert det.cumulative == pytest.approx(total, rel=1e-6)


def test_verdict_unpacks_and_alarm_latches(stac_calibration: Path) -> None:
    det = vigil.StacDetector(stac_calibration)
    # The file's own threshold (the committed calibration is regenerated with the results).
    assert det.threshold == pytest.approx(json.loads(stac_calibration.read_text())["threshold"], rel=1e-12)
    assert det.threshold > 0
    assert (det.horizon, det.execution_horizon, det.action_dim) == (16, 8, 2)
    assert det.statistic == "stac-mmd/median"
    score, cumulative, alarm = det.observe(batches(1, 1)[0])
    assert (score, cumulative, alarm) == (None, 0.0, False)
    # Batches that jump by 3 standard deviations at every step: MMD ~ 1 per step, so the sum crosses the threshold (16-18).
    verdict = None
    for t, b in enumerate(batches(2, 200)):
        b += np.float32(3 * (t % 2))
        verdict = det.observe(b)
        if verdict.alarm:
            break
    assert verdict is not None and verdict.alarm
    assert verdict.first_alarm_step == verdict.step
    assert verdict.cumulative > det.threshold
    later = det.observe(batches(3, 1)[0])
    assert later.alarm and later.first_alarm_step == verdict.first_alarm_step
    det.reset()
    assert det.cumulative == 0.0
    restarted = det.observe(batches(4, 1)[0])
    assert restarted.score is None
    assert repr(restarted) == (
        "Verdict(step=0, score=None, cumulative=0, alarm=False, first_alarm_step=None)"
    )


def test_consistent_chunks_score_near_zero() -> None:
    # Straight lines that the next batch continues from where the previous one is after k steps.
    t = np.arange(H + K, dtype=np.float32)
    line = np.stack([t * 3.0, np.full_like(t, 100.0)], axis=-1)  # [h + k, 2]
    offsets = np.arange(8, dtype=np.float32)[:, None, None]
    prev = np.ascontiguousarray(line[None, :H] + offsets)
    curr = np.ascontiguousarray(line[None, K : K + H] + offsets)
    det = detector()
    det.observe(prev)
    assert det.observe(curr).score < 1e-9


@pytest.mark.parametrize(
    ("chunks", "message"),
    [
        (np.zeros((4, 16, 2)), "chunks: expected a float32 numpy array of shape [B, h=16, A=2], got a float64 array of shape (4, 16, 2)"),
        (np.zeros((16, 2), np.float32), "got a float32 array of shape (16, 2)"),
        (np.zeros((4, 8, 2), np.float32), "shape [B, h=16, A=2], got a float32 array of shape (4, 8, 2)"),
        (np.zeros((4, 16, 3), np.float32), "got a float32 array of shape (4, 16, 3)"),
        (np.zeros((4, 32, 2), np.float32)[:, ::2], "chunks: expected a C-contiguous array"),
        (np.zeros((0, 16, 2), np.float32), "chunks: expected at least one chunk (B >= 1)"),
        ([[0.0] * 2] * 16, "chunks: expected a float32 numpy array of shape [B, h=16, A=2], got a list"),
    ],
)
def test_bad_chunks_raise_value_error_naming_argument_and_value(chunks, message: str) -> None:
    det = detector()
    with pytest.raises(ValueError) as err:
        det.observe(chunks)
    assert message in str(err.value)


def test_nan_is_named_by_index_and_leaves_the_detector_unchanged() -> None:
    steps = batches(5, 3)
    bad = steps[1].copy()
    bad[3, 7, 1] = np.nan
    det = detector()
    det.observe(steps[0])
    with pytest.raises(ValueError, match=r"chunks\[3, 7, 1\]: value NaN is not finite"):
        det.observe(bad)
    bad[3, 7, 1] = np.inf
    with pytest.raises(ValueError, match=r"chunks\[3, 7, 1\]: value inf is not finite"):
        det.observe(bad)
    fresh = detector()
    fresh.observe(steps[0])
    assert det.observe(steps[1]).score == fresh.observe(steps[1]).score


def test_calibration_of_another_score_is_refused(repo: Path) -> None:
    other = repo / "results" / "sentinel-pusht" / "calibration" / "output-variance.json"
    cal = vigil.Calibration.load(other)
    assert cal.score_name == "output-variance"
    with pytest.raises(ValueError, match="calibration config is not a StacConfig"):
        vigil.StacDetector(cal)
    with pytest.raises(ValueError, match="not a STAC statistic"):
        vigil.StacDetector(other)


def test_missing_and_corrupt_calibration_files(tmp_path: Path, stac_calibration: Path) -> None:
    missing = tmp_path / "nope.json"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        vigil.StacDetector(missing)
    broken = tmp_path / "broken.json"
    broken.write_text(stac_calibration.read_text().replace('"threshold"', '"treshold"'))
    with pytest.raises(ValueError, match=str(broken)):
        vigil.Calibration.load(broken)
    edited = tmp_path / "edited.json"
    data = json.loads(stac_calibration.read_text())
    data["threshold"] += 1.0
    edited.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="field `threshold`"):
        vigil.Calibration.load(edited)
    with pytest.raises(ValueError, match="expected a vigil.Calibration or the path"):
        vigil.StacDetector(42)


def rollout_episodes(rollouts: Path) -> list[np.ndarray]:
    ds = Dataset(rollouts)
    return [ds.episode(e)["action.samples"] for e in range(ds.num_episodes)]


def test_calibrate_from_rollouts_matches_the_detector(rollouts: Path, tmp_path: Path) -> None:
    episodes = rollout_episodes(rollouts)
    assert episodes[0].shape[1:] == (8, 16, 2) and episodes[0].dtype == np.float32
    path = tmp_path / "cal.json"
    cal = vigil.calibrate(episodes, "stac-mmd", delta=0.5, path=path)
    assert cal.score_name == "stac-mmd" and cal.episodes == 4 and cal.rule == "conformal"
    for episode, final in zip(episodes, cal.scores):
        det = detector()
        for step in episode:
            verdict = det.observe(step)
        assert verdict.cumulative == final
    # Conformal rank ceil((M + 1)(1 - delta)) = ceil(2.5) = 3rd smallest of 4.
    assert cal.threshold == sorted(cal.scores)[2]
    loaded = vigil.Calibration.load(path)
    assert loaded.scores == cal.scores and loaded.threshold == cal.threshold
    assert json.loads(loaded.config_json())["horizon"] == 16
    # Lists of per-step arrays work as well as one [T, B, h, A] array per episode.
    as_lists = vigil.calibrate([list(e) for e in episodes], delta=0.5, rule="plain")
    assert as_lists.scores == cal.scores
    assert as_lists.threshold == pytest.approx(float(np.quantile(cal.scores, 0.5)))
    assert vigil.StacDetector(path).threshold == cal.threshold


def test_calibrate_errors_name_episode_and_step(rollouts: Path) -> None:
    episodes = [list(e) for e in rollout_episodes(rollouts)]
    bad = [list(e) for e in episodes]
    bad[2][5] = bad[2][5].astype(np.float64)
    with pytest.raises(ValueError, match=r"episodes\[2\]\[5\]: expected a float32 numpy array"):
        vigil.calibrate(bad, delta=0.5)
    nan = [list(e) for e in episodes]
    nan[1][3] = nan[1][3].copy()
    nan[1][3][0, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"episodes\[1\]\[3\]\[0, 0, 0\]: value NaN"):
        vigil.calibrate(nan, delta=0.5)
    with pytest.raises(ValueError, match="conformal threshold undefined: 4 calibration episodes"):
        vigil.calibrate(episodes, delta=0.05)
    with pytest.raises(ValueError, match=r"unknown score function \"stac-xyz\"; known: stac-mmd"):
        vigil.calibrate(episodes, "stac-xyz", delta=0.5)
    with pytest.raises(ValueError, match=r"delta = 1.5 must lie in \(0, 1\)"):
        vigil.calibrate(episodes, delta=1.5)
    with pytest.raises(ValueError, match=r"episodes\[0\]: an episode needs at least one step"):
        vigil.calibrate([[]], delta=0.5)
    with pytest.raises(ValueError, match="execution_horizon = 16"):
        vigil.calibrate(episodes, delta=0.5, execution_horizon=16)
    with pytest.raises(ValueError, match='rule: expected "conformal" or "plain"'):
        vigil.calibrate(episodes, delta=0.5, rule="median")


def test_deterministic_and_thread_safe() -> None:
    steps = batches(7, 20, b=64)

    def run() -> list[float]:
        det = detector()
        return [det.observe(b).cumulative for b in steps]

    reference = run()
    assert run() == reference
    results: list[list[float]] = [[] for _ in range(4)]

    def worker(i: int) -> None:
        results[i] = run()

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(r == reference for r in results)
    assert math.isfinite(reference[-1]) and reference[-1] > 0


def test_two_threads_on_one_detector_get_verdicts_or_a_runtime_error() -> None:
    # observe releases the GIL while it scores, so a second thread may call the same detector
    # meanwhile: PyO3 refuses that call with RuntimeError ("Already borrowed") instead of letting two
    # threads mutate one episode; every call is one or the other, and the episode counts the successes.
    det = detector()
    steps = batches(11, 120, b=256)
    ok = [0, 0]
    errors: list[str] = []

    def worker(i: int) -> None:
        for b in steps[i::2]:
            try:
                det.observe(b)
                ok[i] += 1
            except RuntimeError as e:
                errors.append(str(e))

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sum(ok) + len(errors) == len(steps)
    assert all("borrow" in e.lower() for e in errors), errors[:3]
    assert det.observe(steps[0]).step == sum(ok)
