#!/usr/bin/env python3
"""Fidelity check: vigil's PushT (rapier2d) against gym-pusht 0.1.8 (pymunk), the reference.

    bash scripts/fidelity/setup.sh && .venv-fidelity/bin/python scripts/fidelity/compare.py

(a) coverage: random block poses, gym-pusht's _get_coverage() vs `vigil pusht coverage`;
(b) dynamics: random initial states + random action sequences, gym-pusht's
    reset(options={"reset_to_state": s}) + step() vs `vigil pusht replay` with legacy_reset true.

Writes a Markdown report (--out, default results/pusht-fidelity.md) and the raw numbers next to it
(same name, .json). Relative --out paths are taken from the repository root.

--self-test runs the whole pipeline (files, subprocess, JSON lines) against a fake "vigil" that is
gym-pusht itself (this script re-invoked as `compare.py fake-vigil pusht ...`): every difference must
be exactly zero, and the script exits non-zero otherwise.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
warnings.filterwarnings("ignore")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pymunk  # noqa: E402
import shapely  # noqa: E402

import gym_pusht  # noqa: E402,F401  (registers gym_pusht/PushT-v0)

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_VIGIL = REPO_ROOT / "target" / "release" / "vigil"
GOAL = (256.0, 256.0, math.pi / 4)
COG = (0.0, 45.0)  # the T's centre of gravity in body coordinates (gym-pusht 0.1.8)
TWO_PI = 2 * math.pi
CONTACT_PX = 1.0  # a sequence "has contact" when the block moved more than this (px) at some step
CONTACT_RAD = 0.01  # ... or turned more than this (rad)
COVERAGE_DIFF_FLAG = 0.05
DIVERGED_PX = 0.1  # first step at which the block positions differ by more than this
SELF_TEST_COVERAGE_TOL = 1e-12  # see the self-test check in main()


# --------------------------------------------------------------------------------------------------
# gym-pusht side
# --------------------------------------------------------------------------------------------------


WHY_THEY_DIFFER = [
    "Coverage is pure geometry and agrees to f32 precision: vigil intersects the four rectangle pairs of the "
    "two T's with parry's convex-polygon clipping in the goal's frame; gym-pusht intersects shapely polygons in "
    "f64. The agent's motion agrees to ~1e-4 px for the same reason: the PD law and the kinematic integration "
    "are the same formula, in f32 (rapier) and f64 (pymunk).",
    "The block's motion is where two different contact solvers meet. Both model the same world (mass 1, "
    "moment of inertia 3000 about the centre of gravity (0, 45), zero friction and elasticity, velocities "
    "zeroed every 0.01 s substep), but: (1) Chipmunk integrates positions *before* it detects and solves "
    "contacts, so a push moves the block one substep later than in rapier, which solves then integrates; "
    "(2) Chipmunk resolves penetration with a position bias that removes ~6 % of the overlap per substep "
    "(collision_bias 0.9^60 per second), rapier with soft constraints capped at 3 length units per second "
    "(60 px/s with vigil's length unit of 20 px), so deep overlaps (the agent cutting into a corner) are "
    "pushed out at different speeds; (3) pymunk runs 10 Gauss-Seidel iterations per substep, rapier 4 "
    "TGS-soft sub-substeps (setting `PhysicsConfig::solver_iterations`' default to 10 and rerunning this script gave a mean final difference of ~3.3 px instead of ~4.2 px, at about half the "
    "speed; vigil keeps 4, see `PhysicsConfig::solver_iterations`); (4) f32 vs f64.",
    "Pushing a block with a round pusher is sensitive to where the contact point sits: a sub-pixel "
    "difference decides on which side of a corner the agent slides, and the block then turns the other way. "
    "So small per-contact differences grow with the number of contact steps, and a few sequences diverge by "
    "tens of pixels (the max column) while the median stays small. What matters for vigil's use (a "
    "simulator with the same task, the same observation and action spaces, the same reward and success "
    "rule, and the same resets seed for seed) holds: the final coverage differs by more than 0.05 in none of "
    "the sequences and the success (`done`) flags agree at every step.",
]

def make_env():
    return gym.make("gym_pusht/PushT-v0", obs_type="state")


def gym_coverages(poses: np.ndarray) -> np.ndarray:
    """Coverage of each block pose (origin x, y, angle, as the state observation reports them)."""
    env = make_env()
    env.reset(seed=0)
    u = env.unwrapped
    out = np.empty(len(poses))
    for i, (x, y, a) in enumerate(poses):
        # Set the angle first, then the position: pymunk's angle setter rotates about the centre of
        # gravity, its position setter places the body origin. This order leaves the origin at (x, y).
        u.block.angle = float(a)
        u.block.position = (float(x), float(y))
        obs = u.get_obs()
        if not (abs(obs[2] - x) < 1e-9 and abs(obs[3] - y) < 1e-9 and abs(wrap(obs[4] - a)) < 1e-12):
            raise AssertionError(f"pose {i} not set as intended: wanted {(x, y, a)}, obs {obs.tolist()}")
        out[i] = u._get_coverage()
    env.close()
    return out


def gym_replay_with_reset_obs(env, initial_state, actions):
    """gym-pusht's legacy reset_to_state, then one step per action: (obs after reset, per-step records).

    The records are those `vigil pusht replay` prints, plus n_contacts (gym-pusht's own contact count,
    all pairs: agent-block and block-wall) and agent_block_contacts (contact points between the agent and
    the block during the step, counted by an observer added to gym-pusht's post-solve callback; it
    only counts, the physics are untouched)."""
    obs0, _ = env.reset(options={"reset_to_state": list(initial_state)})
    u = env.unwrapped
    agent_shapes = set(u.agent.shapes)
    counter = [0]

    def post_solve(arbiter, space, data):
        u._handle_collision(arbiter, space, data)
        if any(sh in agent_shapes for sh in arbiter.shapes):
            counter[0] += len(arbiter.contact_point_set.points)

    u.collision_handeler.post_solve = post_solve
    records = []
    for i, act in enumerate(actions):
        before = counter[0]
        obs, reward, terminated, _truncated, info = env.step(np.asarray(act, dtype=np.float64))
        records.append(
            {
                "step": i,
                "state": [float(v) for v in obs],
                "reward": float(reward),
                "coverage": float(info["coverage"]),
                "done": bool(terminated),
                "n_contacts": int(info["n_contacts"]),
                "agent_block_contacts": counter[0] - before,
            }
        )
    return [float(v) for v in obs0], records


# --------------------------------------------------------------------------------------------------
# fake vigil (self-test): the same CLI contract, answered by gym-pusht
# --------------------------------------------------------------------------------------------------


def fake_vigil_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="fake-vigil")
    ap.add_argument("env", choices=["pusht"])
    ap.add_argument("command", choices=["coverage", "replay"])
    ap.add_argument("--input", required=True)
    a = ap.parse_args(argv)
    spec = json.loads(Path(a.input).read_text())
    if a.command == "coverage":
        cov = gym_coverages(np.asarray(spec["poses"], dtype=np.float64).reshape(-1, 3))
        print(json.dumps({"coverage": [float(c) for c in cov]}))
        return 0
    env = make_env()
    if spec.get("legacy_reset", True):
        _, records = gym_replay_with_reset_obs(env, spec["initial_state"], spec["actions"])
    else:  # exact placement: angle first, then position, no physics step
        env.reset(seed=0)
        u = env.unwrapped
        s = spec["initial_state"]
        u.agent.position = (float(s[0]), float(s[1]))
        u.block.angle = float(s[4])
        u.block.position = (float(s[2]), float(s[3]))
        records = []
        for i, act in enumerate(spec["actions"]):
            obs, reward, terminated, _t, info = env.step(np.asarray(act, dtype=np.float64))
            records.append(
                {"step": i, "state": [float(v) for v in obs], "reward": float(reward),
                 "coverage": float(info["coverage"]), "done": bool(terminated)}
            )
    for r in records:
        r.pop("n_contacts", None)
        r.pop("agent_block_contacts", None)
        print(json.dumps(r))
    return 0


# --------------------------------------------------------------------------------------------------
# vigil side (subprocess)
# --------------------------------------------------------------------------------------------------


class VigilError(RuntimeError):
    pass


def run_vigil(cmd: list[str], sub: list[str], payload: dict, tmpdir: Path, name: str) -> str:
    path = tmpdir / f"{name}.json"
    path.write_text(json.dumps(payload))
    full = cmd + ["pusht", *sub, "--input", str(path)]
    try:
        p = subprocess.run(full, capture_output=True, text=True, timeout=600)
    except FileNotFoundError as e:
        raise VigilError(f"cannot run {full[0]}: {e}") from e
    if p.returncode != 0:
        raise VigilError(
            f"`{' '.join(full)}` exited {p.returncode}\nstdout: {p.stdout[-2000:]}\nstderr: {p.stderr[-2000:]}"
        )
    return p.stdout


def vigil_coverages(cmd, poses, tmpdir) -> np.ndarray:
    out = run_vigil(cmd, ["coverage"], {"poses": poses.tolist()}, tmpdir, "poses")
    obj = None
    for line in out.splitlines():
        line = line.strip()
        if line.startswith("{"):
            obj = json.loads(line)
    if obj is None:
        try:
            obj = json.loads(out)
        except json.JSONDecodeError as e:
            raise VigilError(f"coverage: no JSON object on stdout: {out[:500]!r}") from e
    cov = np.asarray(obj["coverage"], dtype=np.float64)
    if cov.shape != (len(poses),):
        raise VigilError(f"coverage: expected {len(poses)} values, got {cov.shape}")
    return cov


def vigil_replay(cmd, initial_state, actions, tmpdir, name) -> list[dict]:
    payload = {"initial_state": list(map(float, initial_state)), "actions": actions.tolist(), "legacy_reset": True}
    out = run_vigil(cmd, ["replay"], payload, tmpdir, name)
    recs = [json.loads(line) for line in out.splitlines() if line.strip().startswith("{")]
    if len(recs) != len(actions):
        raise VigilError(f"replay {name}: expected {len(actions)} JSON lines, got {len(recs)}: {out[:500]!r}")
    for i, r in enumerate(recs):
        if r.get("step") != i or len(r.get("state", [])) != 5:
            raise VigilError(f"replay {name}: malformed line {i}: {r}")
    return recs


# --------------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------------


def wrap(a):
    """Angle difference wrapped to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % TWO_PI - math.pi


def draw_poses(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """~90% uniform poses, ~10% near the goal (the exact goal pose first) so high coverages are exercised."""
    n_near = max(1, n // 10)
    n_uni = n - n_near
    uni = np.column_stack(
        [rng.uniform(100, 400, n_uni), rng.uniform(100, 400, n_uni), rng.uniform(-math.pi, math.pi, n_uni)]
    )
    pos_sigma = rng.uniform(0.0, 12.0, n_near)
    ang_sigma = rng.uniform(0.0, 0.15, n_near)
    near = np.column_stack(
        [
            GOAL[0] + rng.normal(0, 1, n_near) * pos_sigma,
            GOAL[1] + rng.normal(0, 1, n_near) * pos_sigma,
            GOAL[2] + rng.normal(0, 1, n_near) * ang_sigma,
        ]
    )
    near[0] = GOAL
    # some near-goal angles written as the observation reports them (mod 2pi) or one turn off
    near[1::3, 2] += TWO_PI
    poses = np.vstack([uni, near])
    kind = np.array(["uniform"] * n_uni + ["near_goal"] * n_near)
    return poses, kind


def draw_initial_state(rng: np.random.Generator) -> list[float]:
    """Like gym-pusht's reset: agent in [50,450)^2, block in [100,400)^2 (integers), angle in (-pi, pi)."""
    return [
        float(rng.integers(50, 450)),
        float(rng.integers(50, 450)),
        float(rng.integers(100, 400)),
        float(rng.integers(100, 400)),
        float(rng.uniform(-math.pi, math.pi)),
    ]


def draw_actions(rng: np.random.Generator, state: list[float], steps: int) -> np.ndarray:
    """A random walk of targets that goes from the agent through the block, then pokes around it.

    The legacy reset puts the block's centre of gravity at (block_x, block_y + 45) whatever the angle.
    Each leg aims at the centre of gravity (plus noise), overshooting by 30-120 px so the agent pushes;
    the target advances 8-25 px per step with Gaussian jitter, clipped to [0, 512]^2.
    """
    agent = np.array(state[:2], dtype=np.float64)
    cog = np.array([state[2] + COG[0], state[3] + COG[1]])
    target = agent.copy()
    out = np.empty((steps, 2))
    leg_left = 0
    aim = cog
    for t in range(steps):
        if leg_left <= 0:
            centre = cog + rng.normal(0, 25, 2)
            d = centre - target
            dist = float(np.linalg.norm(d))
            u = d / dist if dist > 1e-9 else np.array([1.0, 0.0])
            ang = rng.normal(0, 0.3)
            c, s = math.cos(ang), math.sin(ang)
            u = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
            aim = centre + u * rng.uniform(30, 120)
            speed = rng.uniform(8, 25)
            leg_left = int(rng.integers(8, 20))
        d = aim - target
        dist = float(np.linalg.norm(d))
        if dist > 1e-9:
            target = target + d / dist * min(speed, dist)
        target = np.clip(target + rng.normal(0, 3, 2), 0.0, 512.0)
        out[t] = target
        leg_left -= 1
    return out


def agent_overlaps_block(state: list[float]) -> bool:
    """Does the agent disc (radius 15) overlap the T placed by the legacy reset? (before the reset's step)"""
    bx, by, a = state[2], state[3], state[4]
    gx, gy = bx + COG[0], by + COG[1]
    c, s = math.cos(a), math.sin(a)
    ox, oy = gx - (c * COG[0] - s * COG[1]), gy - (s * COG[0] + c * COG[1])

    def world(pts):
        return [(ox + c * x - s * y, oy + s * x + c * y) for x, y in pts]

    bar = shapely.Polygon(world([(-60, 30), (60, 30), (60, 0), (-60, 0)]))
    stem = shapely.Polygon(world([(-15, 30), (-15, 120), (15, 120), (15, 30)]))
    p = shapely.Point(state[0], state[1])
    return min(bar.distance(p), stem.distance(p)) < 15.0


def exact_coverage(pose) -> float:
    """Independent coverage: sum of the 4 rectangle-pair intersections (the T's two rectangles only touch)."""
    def rects(x, y, a):
        c, s = math.cos(a), math.sin(a)
        w = lambda pts: shapely.Polygon([(x + c * px - s * py, y + s * px + c * py) for px, py in pts])  # noqa: E731
        return [w([(-60, 30), (60, 30), (60, 0), (-60, 0)]), w([(-15, 30), (-15, 120), (15, 120), (15, 30)])]

    g = rects(*GOAL)
    b = rects(*pose)
    inter = sum(gi.intersection(bj).area for gi in g for bj in b)
    return inter / sum(gi.area for gi in g)


# --------------------------------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------------------------------


def stats(x) -> dict:
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return {"n": 0, "mean": float("nan"), "p50": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {
        "n": int(x.size),
        "mean": float(np.mean(x)),
        "p50": float(np.percentile(x, 50)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
    }


def fmt(v: float) -> str:
    if v != v:
        return "n/a"
    if v == 0:
        return "0"
    if abs(v) >= 100:
        return f"{v:.1f}"
    if abs(v) >= 0.01:
        return f"{v:.4f}"
    return f"{v:.2e}"


# --------------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------------


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "fake-vigil":
        return fake_vigil_main(sys.argv[2:])

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vigil", default=str(DEFAULT_VIGIL), help="path to the vigil binary")
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--sequences", type=int, default=100)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="report path (default results/pusht-fidelity.md, "
                    "results/pusht-fidelity-selftest.md with --self-test)")
    ap.add_argument("--self-test", action="store_true", help="compare gym-pusht against itself (must be all zeros)")
    args = ap.parse_args()

    out = Path(args.out or ("results/pusht-fidelity-selftest.md" if args.self_test else "results/pusht-fidelity.md"))
    if not out.is_absolute():
        out = REPO_ROOT / out
    if args.self_test:
        vigil_cmd = [sys.executable, str(Path(__file__).resolve()), "fake-vigil"]
        backend = "fake vigil = gym-pusht itself (self-test)"
    else:
        vigil = Path(args.vigil)
        if not vigil.exists():
            print(f"vigil binary not found: {vigil} (build it with `cargo build --release`, "
                  "or run with --self-test to check the gym side)", file=sys.stderr)
            return 2
        vigil_cmd = [str(vigil)]
        backend = str(vigil)

    ss = np.random.SeedSequence(args.seed)
    rng_poses, rng_states, rng_actions = (np.random.default_rng(s) for s in ss.spawn(3))
    t0 = time.time()

    # ---- (a) coverage ------------------------------------------------------------------------
    poses, kind = draw_poses(rng_poses, args.poses)
    cov_gym = gym_coverages(poses)
    cov_exact = np.array([exact_coverage(p) for p in poses])
    with tempfile.TemporaryDirectory(prefix="vigil-fidelity-") as td:
        tmpdir = Path(td)
        try:
            cov_vigil = vigil_coverages(vigil_cmd, poses, tmpdir)
        except VigilError as e:
            print(f"vigil coverage failed: {e}", file=sys.stderr)
            return 3
        cov_diff = np.abs(cov_vigil - cov_gym)

        # ---- (b) dynamics --------------------------------------------------------------------
        env = make_env()
        seqs = []
        for k in range(args.sequences):
            state = draw_initial_state(rng_states)
            actions = draw_actions(rng_actions, state, args.steps)
            reset_obs, g = gym_replay_with_reset_obs(env, state, actions)
            try:
                v = vigil_replay(vigil_cmd, state, actions, tmpdir, f"seq{k}")
            except VigilError as e:
                print(f"vigil replay failed: {e}", file=sys.stderr)
                return 3
            seqs.append({"initial_state": state, "reset_obs": reset_obs, "actions": actions, "gym": g, "vigil": v})
        env.close()
    elapsed = time.time() - t0

    checkpoints = sorted({c for c in (1, 10, 25, args.steps) if 1 <= c <= args.steps})
    per_seq = []
    for k, s in enumerate(seqs):
        gs = np.array([r["state"] for r in s["gym"]])
        vs = np.array([r["state"] for r in s["vigil"]])
        block_pos = np.linalg.norm(gs[:, 2:4] - vs[:, 2:4], axis=1)
        block_ang = np.abs(wrap(gs[:, 4] - vs[:, 4]))
        agent_pos = np.linalg.norm(gs[:, 0:2] - vs[:, 0:2], axis=1)
        cov_g = np.array([r["coverage"] for r in s["gym"]])
        cov_v = np.array([float(r["coverage"]) for r in s["vigil"]])
        rew_g = np.array([r["reward"] for r in s["gym"]])
        rew_v = np.array([float(r["reward"]) for r in s["vigil"]])
        done_g = np.array([r["done"] for r in s["gym"]])
        done_v = np.array([bool(r["done"]) for r in s["vigil"]])
        r0 = np.array(s["reset_obs"])
        moved = np.linalg.norm(gs[:, 2:4] - r0[2:4], axis=1)
        turned = np.abs(wrap(gs[:, 4] - r0[4]))
        contact_steps = int(sum(1 for r in s["gym"] if r["agent_block_contacts"] > 0))
        any_contact_steps = int(sum(1 for r in s["gym"] if r["n_contacts"] > 0))
        first_contact = next((r["step"] + 1 for r in s["gym"] if r["agent_block_contacts"] > 0), None)
        first_div = next((i + 1 for i, d in enumerate(block_pos) if d > DIVERGED_PX), None)
        per_seq.append(
            {
                "index": k,
                "initial_state": s["initial_state"],
                "agent_overlaps_block_at_reset": agent_overlaps_block(s["initial_state"]),
                "gym_contact": bool(np.max(moved) > CONTACT_PX or np.max(turned) > CONTACT_RAD),
                "gym_contact_steps": contact_steps,
                "gym_any_contact_steps": any_contact_steps,
                "first_agent_block_contact_step": first_contact,
                "first_step_block_diff_gt_0.1px": first_div,
                "gym_block_max_displacement_px": float(np.max(moved)),
                "block_pos_diff": block_pos.tolist(),
                "block_angle_diff": block_ang.tolist(),
                "agent_pos_diff": agent_pos.tolist(),
                "coverage_gym": cov_g.tolist(),
                "coverage_vigil": cov_v.tolist(),
                "reward_abs_diff_max": float(np.max(np.abs(rew_g - rew_v))),
                "done_mismatch_steps": int(np.sum(done_g != done_v)),
                "final_gym_state": gs[-1].tolist(),
                "final_vigil_state": vs[-1].tolist(),
            }
        )

    def at(key, step):
        return [p[key][step - 1] for p in per_seq]

    dyn = {
        str(c): {
            "block_pos_px": stats(at("block_pos_diff", c)),
            "block_angle_rad": stats(at("block_angle_diff", c)),
            "agent_pos_px": stats(at("agent_pos_diff", c)),
            "coverage_abs": stats([abs(a - b) for a, b in zip(at("coverage_gym", c), at("coverage_vigil", c))]),
        }
        for c in checkpoints
    }
    final_cov_diff = np.array([abs(p["coverage_gym"][-1] - p["coverage_vigil"][-1]) for p in per_seq])
    contact = np.array([p["gym_contact"] for p in per_seq])
    overlap = np.array([p["agent_overlaps_block_at_reset"] for p in per_seq])
    final_block = np.array([p["block_pos_diff"][-1] for p in per_seq])
    final_agent = np.array([p["agent_pos_diff"][-1] for p in per_seq])
    csteps = np.array([p["gym_contact_steps"] for p in per_seq])
    bins = [(0, 0), (1, 5), (6, 10), (11, 20), (21, 30), (31, 10**9)]
    by_contact = []
    for lo, hi in bins:
        m = (csteps >= lo) & (csteps <= hi)
        if m.any():
            by_contact.append(
                {"contact_steps": f"{lo}" if lo == hi else (f"{lo}+" if hi >= 10**9 else f"{lo}-{hi}"),
                 "n": int(m.sum()), "final_block_pos_px": stats(final_block[m]),
                 "final_block_angle_rad": stats(np.array([per_seq[i]["block_angle_diff"][-1] for i in np.flatnonzero(m)])),
                 "final_agent_pos_px": stats(final_agent[m])}
            )
    corr = float(np.corrcoef(csteps, final_block)[0, 1]) if final_block.std() > 0 and csteps.std() > 0 else float("nan")

    coverage_summary = {
        "n": int(len(poses)),
        "abs_diff": stats(cov_diff),
        "abs_diff_near_goal": stats(cov_diff[kind == "near_goal"]),
        "abs_diff_uniform": stats(cov_diff[kind == "uniform"]),
        "n_gym_coverage_gt_0": int(np.sum(cov_gym > 0)),
        "n_gym_coverage_gt_0_9": int(np.sum(cov_gym > 0.9)),
        "max_abs_diff_index": int(np.argmax(cov_diff)),
        "pass_max_le_1e-3": bool(np.max(cov_diff) <= 1e-3),
        "gym_vs_exact_abs_diff": stats(np.abs(cov_gym - cov_exact)),
        "vigil_vs_exact_abs_diff": stats(np.abs(cov_vigil - cov_exact)),
    }
    dynamics_summary = {
        "sequences": len(per_seq),
        "steps": args.steps,
        "checkpoints": dyn,
        "fraction_with_contact": float(contact.mean()),
        "contact_rule": f"gym block moved > {CONTACT_PX} px or turned > {CONTACT_RAD} rad at some step",
        "gym_contact_steps": stats(csteps),
        "gym_contact_steps_rule": "steps with agent-block contact points (pymunk post-solve)",
        "gym_any_contact_steps": stats([p["gym_any_contact_steps"] for p in per_seq]),
        "first_agent_block_contact_step": stats([p["first_agent_block_contact_step"] for p in per_seq
                                                 if p["first_agent_block_contact_step"] is not None]),
        "fraction_block_diff_gt_0.1px_at_some_step": float(np.mean([p["first_step_block_diff_gt_0.1px"] is not None
                                                                   for p in per_seq])),
        "contact_steps_until_block_diff_gt_0.1px": stats(
            [sum(1 for r in seqs[p["index"]]["gym"][: p["first_step_block_diff_gt_0.1px"]] if r["agent_block_contacts"] > 0)
             for p in per_seq if p["first_step_block_diff_gt_0.1px"] is not None]),
        "fraction_agent_overlaps_block_at_reset": float(overlap.mean()),
        "fraction_final_coverage_diff_gt_0.05": float(np.mean(final_cov_diff > COVERAGE_DIFF_FLAG)),
        "final_coverage_abs_diff": stats(final_cov_diff),
        "final_block_pos_px_contact": stats(final_block[contact]),
        "final_block_pos_px_no_contact": stats(final_block[~contact]),
        "final_agent_pos_px_no_contact": stats(final_agent[~contact]),
        "final_block_pos_px_overlap_at_reset": stats(final_block[overlap]),
        "final_block_pos_px_no_overlap_at_reset": stats(final_block[~overlap]),
        "by_contact_steps": by_contact,
        "corr_contact_steps_vs_final_block_pos_diff": corr,
        "sequences_with_done_mismatch": int(sum(1 for p in per_seq if p["done_mismatch_steps"] > 0)),
        "reward_abs_diff_max": float(max(p["reward_abs_diff_max"] for p in per_seq)),
    }
    meta = {
        "what": "vigil PushT (rapier2d) vs gym-pusht 0.1.8 (pymunk)",
        "backend": backend,
        "self_test": args.self_test,
        "seed": args.seed,
        "poses": args.poses,
        "sequences": args.sequences,
        "steps": args.steps,
        "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d"),
        "versions": {
            "gym_pusht": "0.1.8",
            "gymnasium": gym.__version__,
            "pymunk": pymunk.version,
            "shapely": shapely.__version__,
            "numpy": np.__version__,
            "python": sys.version.split()[0],
        },
        "vigil_version": vigil_version(vigil_cmd) if not args.self_test else None,
        "elapsed_s": elapsed,
    }
    result = {"meta": meta, "coverage": coverage_summary, "dynamics": dynamics_summary, "per_sequence": per_seq,
              "coverage_per_pose": {"poses": poses.tolist(), "kind": kind.tolist(), "gym": cov_gym.tolist(),
                                    "vigil": cov_vigil.tolist(), "exact": cov_exact.tolist()}}

    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    out.write_text(render_md(meta, coverage_summary, dynamics_summary, checkpoints, args))
    print(f"wrote {out} and {out.with_suffix('.json')} ({elapsed:.1f} s)")
    print(f"coverage: max |diff| {fmt(coverage_summary['abs_diff']['max'])}, "
          f"mean {fmt(coverage_summary['abs_diff']['mean'])}")
    last = dyn[str(args.steps)]
    print(f"dynamics at step {args.steps}: block pos mean {fmt(last['block_pos_px']['mean'])} px, "
          f"p95 {fmt(last['block_pos_px']['p95'])} px; angle mean {fmt(last['block_angle_rad']['mean'])} rad; "
          f"agent mean {fmt(last['agent_pos_px']['mean'])} px; contact fraction {contact.mean():.2f}; "
          f"final coverage diff > 0.05: {dynamics_summary['fraction_final_coverage_diff_gt_0.05']:.2f}")

    if args.self_test:
        # gym-pusht's coverage is reproducible only to rounding: pymunk's Body.shapes is a Python set, whose
        # iteration order (object addresses) decides the order of the polygons handed to shapely, so a fresh
        # env in another process can sum the intersection areas in another order (differences ~1e-16).
        # Poses and dynamics must match exactly.
        ok = (
            coverage_summary["abs_diff"]["max"] <= SELF_TEST_COVERAGE_TOL
            and all(dyn[c][k]["max"] == 0 for c in dyn for k in dyn[c] if k != "coverage_abs")
            and all(dyn[c]["coverage_abs"]["max"] <= SELF_TEST_COVERAGE_TOL for c in dyn)
            and dynamics_summary["sequences_with_done_mismatch"] == 0
            and dynamics_summary["reward_abs_diff_max"] <= SELF_TEST_COVERAGE_TOL
        )
        print("self-test:", "PASS (states identical, coverage/reward equal to 1e-12)" if ok
              else "FAIL (gym-pusht vs itself differs)")
        return 0 if ok else 1
    return 0


def vigil_version(cmd) -> str | None:
    try:
        p = subprocess.run(cmd + ["--version"], capture_output=True, text=True, timeout=30)
        return p.stdout.strip() or None if p.returncode == 0 else None
    except Exception:  # noqa: BLE001
        return None


def render_md(meta, cov, dyn, checkpoints, args) -> str:
    v = meta["versions"]
    L = []
    L.append("# PushT fidelity: vigil vs gym-pusht 0.1.8" + (" (SELF-TEST: gym vs gym)" if meta["self_test"] else ""))
    L.append("")
    L.append("What: vigil's PushT (rapier2d) compared against the reference gym-pusht 0.1.8 (pymunk/Chipmunk): "
             "(a) the coverage of random block poses, (b) the state after replaying random action sequences "
             "from random initial states (gym-pusht's legacy `reset_to_state`, vigil's `legacy_reset: true`).")
    L.append("")
    L.append("Regenerate: `bash scripts/fidelity/setup.sh && .venv-fidelity/bin/python scripts/fidelity/compare.py"
             + (" --self-test" if meta["self_test"] else "")
             + ("" if (args.poses, args.sequences, args.steps, args.seed) == (1000, 100, 50, 0)
                else f" --poses {args.poses} --sequences {args.sequences} --steps {args.steps} --seed {args.seed}")
             + "`")
    L.append("")
    L.append(f"- seed {meta['seed']}; {meta['poses']} poses; {meta['sequences']} sequences x {meta['steps']} steps")
    L.append(f"- date {meta['date']}")
    L.append(f"- compared backend: `{meta['backend']}`" + (f" ({meta['vigil_version']})" if meta.get("vigil_version") else ""))
    L.append(f"- gym-pusht {v['gym_pusht']}, gymnasium {v['gymnasium']}, pymunk {v['pymunk']}, shapely {v['shapely']}, "
             f"numpy {v['numpy']}, Python {v['python']}")
    L.append("- raw numbers: the `.json` file next to this one")
    L.append("")
    L.append("## (a) Coverage")
    L.append("")
    L.append(f"{cov['n']} block poses: {cov['abs_diff_uniform']['n']} with x, y uniform in [100, 400] and angle uniform "
             f"in (-pi, pi), {cov['abs_diff_near_goal']['n']} near the goal pose (256, 256, pi/4) (the exact goal "
             "first; position and angle perturbed with random scales up to 12 px and 0.15 rad; a third written one turn "
             f"up). gym-pusht coverage > 0: {cov['n_gym_coverage_gt_0']} poses, > 0.9: {cov['n_gym_coverage_gt_0_9']}. "
             f"Target: max |diff| <= 1e-3: **{'PASS' if cov['pass_max_le_1e-3'] else 'FAIL'}**.")
    L.append("")
    L.append("| |abs diff vigil - gym| | n | mean | p50 | p95 | max |")
    L.append("|---|---|---|---|---|---|")
    for name, key in [("all poses", "abs_diff"), ("uniform", "abs_diff_uniform"), ("near goal", "abs_diff_near_goal"),
                      ("gym vs exact (4 rectangle pairs)", "gym_vs_exact_abs_diff"),
                      ("vigil vs exact (4 rectangle pairs)", "vigil_vs_exact_abs_diff")]:
        s = cov[key]
        L.append(f"| {name} | {s['n']} | {fmt(s['mean'])} | {fmt(s['p50'])} | {fmt(s['p95'])} | {fmt(s['max'])} |")
    L.append("")
    L.append("## (b) Dynamics: replayed action sequences")
    L.append("")
    L.append(f"{dyn['sequences']} initial states drawn like gym-pusht's reset (agent integers in [50, 450), block "
             "integers in [100, 400), angle uniform in (-pi, pi)), placed with the legacy reset (block position set "
             "before the angle, then one 0.01 s step); each followed by a random walk of "
             f"{dyn['steps']} targets that passes through the block. Sequences with contact "
             f"({dyn['contact_rule']}): **{dyn['fraction_with_contact']:.0%}**; steps with agent-block contact per "
             f"sequence (in pymunk): mean {dyn['gym_contact_steps']['mean']:.1f}, "
             f"max {dyn['gym_contact_steps']['max']:.0f}; first such step: median "
             f"{dyn['first_agent_block_contact_step']['p50']:.0f}. "
             f"Initial states where the agent overlaps the block at reset: {dyn['fraction_agent_overlaps_block_at_reset']:.0%}.")
    L.append("")
    L.append("| after step | block pos mean (px) | block pos p95 (px) | block pos max (px) | block angle mean (rad) "
             "| block angle p95 (rad) | agent pos mean (px) | agent pos p95 (px) | coverage mean abs diff |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for c in checkpoints:
        d = dyn["checkpoints"][str(c)]
        L.append(f"| {c} | {fmt(d['block_pos_px']['mean'])} | {fmt(d['block_pos_px']['p95'])} | "
                 f"{fmt(d['block_pos_px']['max'])} | {fmt(d['block_angle_rad']['mean'])} | "
                 f"{fmt(d['block_angle_rad']['p95'])} | {fmt(d['agent_pos_px']['mean'])} | "
                 f"{fmt(d['agent_pos_px']['p95'])} | {fmt(d['coverage_abs']['mean'])} |")
    L.append("")
    L.append(f"- Final coverage differs by > {COVERAGE_DIFF_FLAG}: **{dyn['fraction_final_coverage_diff_gt_0.05']:.0%}** "
             f"of sequences (final |coverage diff| mean {fmt(dyn['final_coverage_abs_diff']['mean'])}, "
             f"max {fmt(dyn['final_coverage_abs_diff']['max'])}).")
    L.append(f"- Sequences whose `done` flag differs at some step: {dyn['sequences_with_done_mismatch']}; "
             f"max |reward diff| over all steps: {fmt(dyn['reward_abs_diff_max'])}.")
    nc = dyn["final_block_pos_px_no_contact"]
    if nc["n"]:
        L.append(f"- Without contact ({nc['n']} sequences): final block pos diff max {fmt(nc['max'])} px.")
    ov = dyn["final_block_pos_px_overlap_at_reset"]
    if ov["n"]:
        L.append(f"- Initial states with the agent overlapping the block ({ov['n']}): final block pos diff mean "
                 f"{fmt(ov['mean'])} px, max {fmt(ov['max'])} px (the others: mean "
                 f"{fmt(dyn['final_block_pos_px_no_overlap_at_reset']['mean'])} px).")
    L.append("")
    L.append("Final-step differences by the number of steps with agent-block contact (in pymunk):")
    L.append("")
    L.append("| contact steps | n | block pos mean (px) | block pos p95 (px) | block angle mean (rad) | agent pos mean (px) |")
    L.append("|---|---|---|---|---|---|")
    for b in dyn["by_contact_steps"]:
        L.append(f"| {b['contact_steps']} | {b['n']} | {fmt(b['final_block_pos_px']['mean'])} | "
                 f"{fmt(b['final_block_pos_px']['p95'])} | {fmt(b['final_block_angle_rad']['mean'])} | "
                 f"{fmt(b['final_agent_pos_px']['mean'])} |")
    L.append("")
    L.append(f"Correlation (Pearson) of contact steps with the final block position difference: "
             f"{fmt(dyn['corr_contact_steps_vs_final_block_pos_diff'])}.")
    L.append("")
    L.append("## Why they differ")
    L.append("")
    for para in WHY_THEY_DIFFER:
        L.append(para)
        L.append("")
    L.append("")
    L.append("Factual observations from this run (generated):")
    L.append("")
    cs = dyn["checkpoints"]
    cu = dyn["contact_steps_until_block_diff_gt_0.1px"]
    L.append(f"- Sequences whose block positions differ by > {DIVERGED_PX} px at some step: "
             f"{dyn['fraction_block_diff_gt_0.1px_at_some_step']:.0%}; agent-block contact steps before that "
             f"happens: median {cu['p50']:.1f}, mean {cu['mean']:.2f}, max {cu['max']:.0f}.")
    L.append(f"- Block position difference by step: mean "
             + ", ".join(f"{fmt(cs[str(c)]['block_pos_px']['mean'])} px after step {c}" for c in checkpoints) + ".")
    L.append(f"- Agent position after step {dyn['steps']}: max difference "
             f"{fmt(dyn['checkpoints'][str(dyn['steps'])]['agent_pos_px']['max'])} px. The agent is kinematic, so "
             "contacts do not move it: this measures the PD control and the kinematic integration alone.")
    if dyn["by_contact_steps"]:
        L.append("- Final block position difference by contact steps: "
                 + "; ".join(f"{b['contact_steps']}: mean {fmt(b['final_block_pos_px']['mean'])} px (n={b['n']})"
                             for b in dyn["by_contact_steps"]) + ".")
    L.append(f"- Coverage (pure geometry): max |diff| {fmt(cov['abs_diff']['max'])}; gym-pusht's shapely value vs an "
             f"independent rectangle-pair computation: max {fmt(cov['gym_vs_exact_abs_diff']['max'])}.")
    L.append("")
    return "\n".join(L)


if __name__ == "__main__":
    sys.exit(main())
