#!/usr/bin/env python3
"""PyTorch reference of vigil's MLP / MLP ensemble (crates/nn/src/mlp.rs), for checking it numerically
and benchmarking it side by side (`vigil bench skills`).

The module tree matches vigil's parameter names: one head is `MLP` (`net.0.weight`, `net.0.bias`,
`net.2.weight`, ...: an nn.Sequential of Linear / ReLU / ... / Linear), several heads are `Ensemble`
(`heads.{h}.net.{i}.weight`: an nn.ModuleList of them) whose forward stacks the heads to [H, B, out].
For timing, an ensemble also runs as `BatchedEnsemble`: the same network with stacked weights (the first
layer of all heads as one [B, in] x [in, H*w] product, the others one batched matmul over the heads);
the faster of the two is PyTorch's time.

  --cases JSON   timings: a list of {"name", "config": {input_dim, hidden, output_dim, heads}, "batch",
                 "measure": "infer" | "train_bce" | "train_mse", "iters", "lr"}
  --check FILE   (repeatable) compare forward and backward against a vigil check file
                 (vigil_nn::mlp::bench::write_check_file)

Prints ONE JSON object on stdout; progress goes to stderr. See scripts/bench/README.md.
"""

import argparse
import json
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class MLP(nn.Module):
    """Linear -> ReLU -> ... -> Linear (linear output)."""

    def __init__(self, input_dim, hidden, output_dim):
        super().__init__()
        dims = [input_dim] + list(hidden) + [output_dim]
        layers = []
        for i in range(len(dims) - 1):
            layers.append(nn.Linear(dims[i], dims[i + 1]))
            if i < len(dims) - 2:
                layers.append(nn.ReLU(inplace=True))
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


class Ensemble(nn.Module):
    """`heads` MLPs on the same input; output [H, B, out]."""

    def __init__(self, input_dim, hidden, output_dim, heads):
        super().__init__()
        self.heads = nn.ModuleList([MLP(input_dim, hidden, output_dim) for _ in range(heads)])

    def forward(self, x):
        return torch.stack([h(x) for h in self.heads])


class BatchedEnsemble(nn.Module):
    """The same ensemble with stacked weights (names differ from Ensemble; for timing only)."""

    def __init__(self, input_dim, hidden, output_dim, heads):
        super().__init__()
        dims = [input_dim] + list(hidden) + [output_dim]
        self.h = heads
        self.w1 = dims[1]
        bound = dims[0] ** -0.5
        self.w0 = nn.Parameter(torch.empty(dims[0], heads * dims[1]).uniform_(-bound, bound))
        self.b0 = nn.Parameter(torch.empty(heads * dims[1]).uniform_(-bound, bound))
        ws, bs = [], []
        for i in range(1, len(dims) - 1):
            bound = dims[i] ** -0.5
            ws.append(nn.Parameter(torch.empty(heads, dims[i], dims[i + 1]).uniform_(-bound, bound)))
            bs.append(nn.Parameter(torch.empty(heads, 1, dims[i + 1]).uniform_(-bound, bound)))
        self.ws = nn.ParameterList(ws)
        self.bs = nn.ParameterList(bs)

    def forward(self, x):
        b = x.shape[0]
        y = torch.addmm(self.b0, x, self.w0).view(b, self.h, self.w1).transpose(0, 1)  # [H, B, w1]
        for w, bias in zip(self.ws, self.bs):
            y = torch.relu(y)
            y = torch.baddbmm(bias, y, w)
        return y


def build(config, batched=False):
    c = config
    if c["heads"] == 1:
        return MLP(c["input_dim"], c["hidden"], c["output_dim"])
    cls = BatchedEnsemble if batched else Ensemble
    return cls(c["input_dim"], c["hidden"], c["output_dim"], c["heads"])


def make_optimizer(model, lr):
    try:
        return torch.optim.Adam(model.parameters(), lr=lr, fused=True), "fused"
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(model.parameters(), lr=lr, foreach=True), "foreach"


def time_calls(fn, iters, repeats):
    """One untimed timing, then `repeats` timings of `iters` calls; the median per call."""
    times = []
    for r in range(repeats + 1):
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        if r > 0:
            times.append((time.perf_counter() - t0) / iters)
    return statistics.median(times)


def time_case(case, repeats, batched):
    torch.manual_seed(0)
    c = case["config"]
    model = build(c, batched).float()
    b = case["batch"]
    gen = torch.Generator().manual_seed(1)
    x = torch.rand(b, c["input_dim"], generator=gen) * 2 - 1
    iters = max(1, case["iters"])
    if case["measure"] == "infer":
        model.eval()

        def call():
            with torch.inference_mode():
                model(x)

        return time_calls(call, iters, repeats), None
    model.train()
    opt, kind = make_optimizer(model, case["lr"])
    target = torch.rand(b, c["output_dim"], generator=gen) * 2 - 1
    if case["measure"] == "train_bce":
        target = (target > 0).float()
        loss_fn = F.binary_cross_entropy_with_logits
    else:
        loss_fn = F.mse_loss
    if c["heads"] > 1:
        target = target.expand(c["heads"], b, c["output_dim"])

    def step():
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(model(x), target)
        loss.backward()
        opt.step()

    return time_calls(step, iters, repeats), kind


def run_cases(cases, repeats):
    res = {}
    for case in cases:
        loop_s, adam = time_case(case, repeats, batched=False)
        entry = {"loop_s": loop_s, "median_s": loop_s, "impl": "loop" if case["config"]["heads"] > 1 else "sequential"}
        if case["config"]["heads"] > 1:
            batched_s, _ = time_case(case, repeats, batched=True)
            entry["batched_s"] = batched_s
            if batched_s < loop_s:
                entry["median_s"], entry["impl"] = batched_s, "batched"
        if adam:
            entry["adam"] = adam
        entry["rows_per_s"] = case["batch"] / entry["median_s"]
        res[case["name"]] = entry
        print(f"[mlp_torch] {case['name']}: {entry['median_s'] * 1e3:.3f} ms ({entry['impl']})", file=sys.stderr)
    return res


def run_check(path):
    from safetensors import safe_open

    tensors = {}
    with safe_open(path, framework="pt") as f:
        meta = f.metadata() or {}
        for k in f.keys():
            tensors[k] = f.get_tensor(k)
    config = json.loads(meta["mlp_config"])
    model = build(config).float()
    x = tensors.pop("input.x").float().requires_grad_(True)
    grad_out = tensors.pop("input.grad_out").float()
    expected = {k: tensors.pop(k) for k in list(tensors) if k.startswith("expected.")}
    model.load_state_dict({k: v.float() for k, v in tensors.items()}, strict=True)
    out = model(x)
    if config["heads"] == 1:
        out = out.unsqueeze(0)
    out.backward(grad_out)
    got = {"expected.output": out.detach(), "expected.grad_input": x.grad}
    for name, p in model.named_parameters():
        got[f"expected.grad.{name}"] = p.grad
    if set(got) != set(expected):
        raise ValueError(f"{path}: tensors differ: {sorted(set(got) ^ set(expected))}")
    rel = {}
    for k, e in expected.items():
        g = got[k]
        if g.shape != e.shape:
            raise ValueError(f"{path}: {k} has shape {tuple(g.shape)}, vigil wrote {tuple(e.shape)}")
        scale = float(e.abs().max())
        rel[k[len("expected."):]] = float((g - e).abs().max()) / (scale if scale > 0 else 1.0)
    worst = max(rel, key=rel.get)
    return {"file": path, "config": config, "batch": int(x.shape[0]),
            "max_rel_output": rel["output"], "max_rel_grad_input": rel["grad_input"],
            "max_rel_grad_params": max(v for k, v in rel.items() if k.startswith("grad.")),
            "worst": worst, "worst_rel": rel[worst], "pass": rel[worst] <= 1e-5}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="[]", help="JSON list of cases to time")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--check", action="append", default=[], metavar="FILE.safetensors")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a check exceeds 1e-5 relative")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    checks = [run_check(p) for p in args.check]
    for c in checks:
        print(f"[mlp_torch] check {c['file']}: worst {c['worst']} {c['worst_rel']:.2e}", file=sys.stderr)
    cases = run_cases(json.loads(args.cases), args.repeats)
    print(json.dumps({"torch_version": torch.__version__, "threads": torch.get_num_threads(),
                      "mkl": torch.backends.mkl.is_available(), "cases": cases, "checks": checks}))
    return 1 if args.strict and not all(c["pass"] for c in checks) else 0


if __name__ == "__main__":
    sys.exit(main())
