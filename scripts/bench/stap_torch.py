#!/usr/bin/env python3
"""PyTorch baseline of STAP's policy CEM (crates/plan), for `vigil bench stap`.

The same plan as vigil's: the shipped skill models (loaded from their safetensors, PyTorch names), the
problem vigil exported (the world vector of the true initial state, each step's row permutation, skill
and dynamics scale, the initial mean from vigil's actor rollout), the same CEM (sample 0 = the mean, the
others clip(mean + std * N(0, 1)), the elites' mean and sample std, std >= 1e-4, the best plan of all
iterations). PyTorch evaluates every candidate in full (no pruning): the 8 Q heads as one batched
ensemble (the first layer of all heads one [B, 100] x [100, 8 * 256] product, the second one batched
matmul over the heads), the dynamics as one MLP.

  --problem FILE   the JSON vigil wrote (vigil_plan::objective::ProblemExport)
  --repeats N      timed plans (after one untimed)
  --threads N      torch.set_num_threads

Prints ONE JSON object on stdout: {"torch_version", "threads", "plan_s": [...], "median_s",
"best_score", "mean_best_score"}; progress goes to stderr.
"""

import argparse
import json
import statistics
import sys
import time

import torch
from safetensors.torch import load_file


def load_mlp(path, heads):
    """Weights of an MLP or ensemble as lists per head: [(W [in, out], b [out]), ...]."""
    t = load_file(path)
    out = []
    for h in range(heads):
        prefix = f"heads.{h}.net." if heads > 1 else "net."
        layers = []
        i = 0
        while f"{prefix}{i}.weight" in t:
            layers.append((t[f"{prefix}{i}.weight"].float().t().contiguous(), t[f"{prefix}{i}.bias"].float()))
            i += 2
        out.append(layers)
    return out


class Ensemble:
    """8 heads of [100 -> 256 -> 256 -> 1] with stacked weights."""

    def __init__(self, heads):
        self.h = len(heads)
        self.w0 = torch.cat([l[0][0] for l in heads], dim=1)  # [in, H * w]
        self.b0 = torch.cat([l[0][1] for l in heads])
        self.w1 = heads[0][0][0].shape[1]
        self.ws = [torch.stack([l[i][0] for l in heads]) for i in range(1, len(heads[0]))]  # [H, k, n]
        self.bs = [torch.stack([l[i][1] for l in heads]).unsqueeze(1) for i in range(1, len(heads[0]))]

    def __call__(self, x):
        b = x.shape[0]
        y = torch.addmm(self.b0, x, self.w0).view(b, self.h, self.w1).transpose(0, 1)  # [H, B, w]
        for w, bias in zip(self.ws, self.bs):
            y = torch.relu(y)
            y = torch.baddbmm(bias, y, w)
        return y  # [H, B, 1]


class Mlp:
    def __init__(self, layers):
        self.layers = layers

    def __call__(self, x):
        for i, (w, b) in enumerate(self.layers):
            x = torch.addmm(b, x, w)
            if i + 1 < len(self.layers):
                x = torch.relu(x)
        return x


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    p = json.load(open(args.problem))
    models = {}
    for skill in sorted(set(p["skills"])):
        d = f"{p['models']}/{skill}"
        models[skill] = (Ensemble(load_mlp(f"{d}/q.safetensors", 8)), Mlp(load_mlp(f"{d}/dynamics.safetensors", 1)[0]))
    rows, feats, dyn = 8, 12, 6
    world0 = torch.tensor(p["world0"], dtype=torch.float32)
    d = world0.numel()
    steps = [torch.tensor(r, dtype=torch.long) for r in p["step_rows"]]
    scales = [torch.tensor(s, dtype=torch.float32).view(rows, dyn) for s in p["dynamics_scale"]]
    T, A = len(p["skills"]), 4
    n, iters, k = p["samples"], p["iterations"], p["elites"]
    mean0 = torch.tensor(p["initial_mean"], dtype=torch.float32).view(T, A)

    def evaluate(actions):  # [N, T, A] -> [N]
        b = actions.shape[0]
        world = world0.view(1, -1, feats).expand(b, -1, -1).clone()  # [N, R, 12]
        score = torch.ones(b)
        for t in range(T):
            q, dyn_net = models[p["skills"][t]]
            idx = steps[t]
            s = torch.zeros(b, rows, feats)
            s[:, : len(idx)] = world[:, idx]
            x = torch.cat([s.view(b, -1), actions[:, t]], dim=1)
            qs = torch.sigmoid(q(x)).squeeze(-1)  # [H, N]
            score = score * qs.min(dim=0).values.clamp(0, 1)
            if t + 1 < T:
                delta = dyn_net(x).view(b, rows, dyn) * scales[t]
                nxt = s.clone()
                m = len(idx)
                nxt[:, :m, :dyn] = (s[:, :m, :dyn] + delta[:, :m]).clamp(-0.5, 0.5)
                world[:, idx] = nxt[:, :m]
        return score

    def plan(gen):
        mean, std = mean0.clone(), torch.full((T, A), p["std"])
        best = -1.0
        for _ in range(iters):
            eps = torch.randn(n, T, A, generator=gen)
            samples = (mean + std * eps).clamp(-1, 1)
            samples[0] = mean.clamp(-1, 1)
            with torch.inference_mode():
                scores = evaluate(samples)
            top = scores.topk(k).indices
            best = max(best, float(scores[top[0]]))
            elites = samples[top]
            mean, std = elites.mean(0), elites.std(0).clamp(min=1e-4)
        return best

    times, bests = [], []
    for r in range(args.repeats + 1):
        gen = torch.Generator().manual_seed(r)
        t0 = time.perf_counter()
        best = plan(gen)
        dt = time.perf_counter() - t0
        if r > 0:
            times.append(dt)
            bests.append(best)
        print(f"[stap_torch] plan {r}: {dt:.3f} s, best {best:.4f}", file=sys.stderr)
    print(json.dumps({
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "plan_s": times,
        "median_s": statistics.median(times),
        "best_score": bests[-1],
        "mean_best_score": sum(bests) / len(bests),
    }))


if __name__ == "__main__":
    main()
