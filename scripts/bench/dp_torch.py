#!/usr/bin/env python3
"""PyTorch reference of diffusion policy's 1-D conditional U-Net (ConditionalUnet1D), for checking
vigil's hand-written Rust U-Net (crates/nn/src/unet.rs) numerically and benchmarking it side by side.

The module tree and parameter names match vigil's exactly (a vigil checkpoint loads with
strict=True). The DDPM / DDIM samplers are written here in plain torch (no diffusers).

Prints ONE JSON object on stdout; progress and errors go to stderr. See scripts/bench/README.md.
"""

import argparse
import json
import math
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


# ----------------------------------------------------------------------------------------------
# Network
# ----------------------------------------------------------------------------------------------


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, t):
        half = self.dim // 2
        scale = math.log(10000.0) / (half - 1)
        freqs = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * -scale)
        arg = t.to(torch.float32)[:, None] * freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class Unflatten1(nn.Module):
    """[B, N] -> [B, N, 1] (the reference uses einops Rearrange('b t -> b t 1')); no parameters."""

    def forward(self, x):
        return x.unsqueeze(-1)


class Conv1dBlock(nn.Module):
    def __init__(self, cin, cout, k, n_groups):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(cin, cout, k, padding=k // 2),
            nn.GroupNorm(n_groups, cout),
            nn.Mish(),
        )

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, cin, cout, cond_dim, k, n_groups, cond_predict_scale=True):
        super().__init__()
        self.cout = cout
        self.cond_predict_scale = cond_predict_scale
        self.blocks = nn.ModuleList([Conv1dBlock(cin, cout, k, n_groups), Conv1dBlock(cout, cout, k, n_groups)])
        film = 2 * cout if cond_predict_scale else cout
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, film), Unflatten1())
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond)
        if self.cond_predict_scale:
            embed = embed.reshape(embed.shape[0], 2, self.cout, 1)
            out = embed[:, 0] * out + embed[:, 1]
        else:
            out = out + embed
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.conv = nn.Conv1d(d, d, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.conv = nn.ConvTranspose1d(d, d, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, input_dim, global_cond_dim, diffusion_step_embed_dim=128, down_dims=(64, 128, 256),
                 kernel_size=5, n_groups=8, cond_predict_scale=True):
        super().__init__()
        dsed = diffusion_step_embed_dim
        down_dims = list(down_dims)
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed),
            nn.Linear(dsed, 4 * dsed),
            nn.Mish(),
            nn.Linear(4 * dsed, dsed),
        )
        cond_dim = dsed + global_cond_dim

        def res(cin, cout):
            return ConditionalResidualBlock1D(cin, cout, cond_dim, kernel_size, n_groups, cond_predict_scale)

        all_dims = [input_dim] + down_dims
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        self.down_modules = nn.ModuleList()
        for i, (din, dout) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down_modules.append(nn.ModuleList([
                res(din, dout),
                res(dout, dout),
                Downsample1d(dout) if not last else nn.Identity(),
            ]))
        mid = down_dims[-1]
        self.mid_modules = nn.ModuleList([res(mid, mid), res(mid, mid)])
        self.up_modules = nn.ModuleList()
        for din, dout in reversed(in_out[1:]):
            self.up_modules.append(nn.ModuleList([
                res(dout * 2, din),
                res(din, din),
                Upsample1d(din),
            ]))
        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], input_dim, 1),
        )

    def forward(self, sample, timestep, global_cond):
        """sample [B, T, A], timestep [B] (float), global_cond [B, C] -> [B, T, A]."""
        x = sample.transpose(1, 2)
        if timestep.dim() == 0:
            timestep = timestep.expand(sample.shape[0])
        cond = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)
        h = []
        for r1, r2, ds in self.down_modules:
            x = r1(x, cond)
            x = r2(x, cond)
            h.append(x)
            x = ds(x)
        for m in self.mid_modules:
            x = m(x, cond)
        for r1, r2, us in self.up_modules:
            x = torch.cat([x, h.pop()], dim=1)
            x = r1(x, cond)
            x = r2(x, cond)
            x = us(x)
        x = self.final_conv(x)
        return x.transpose(1, 2)


def count_params(model):
    return sum(p.numel() for p in model.parameters())


def forward_flops(model, batch, horizon, input_dim, global_cond_dim):
    """2 x multiply-accumulates of every Conv1d / ConvTranspose1d / Linear for one forward pass at
    `batch` (norms, activations, FiLM and additions excluded), from the shapes seen by hooks."""
    macs = [0]

    def hook(mod, inp, out):
        x = inp[0]
        if isinstance(mod, nn.Linear):
            rows = x.numel() // x.shape[-1]
            macs[0] += rows * mod.in_features * mod.out_features
        elif isinstance(mod, nn.ConvTranspose1d):
            b, cin, t_in = x.shape
            macs[0] += b * t_in * cin * (mod.out_channels // mod.groups) * mod.kernel_size[0]
        elif isinstance(mod, nn.Conv1d):
            b, t_out = out.shape[0], out.shape[-1]
            macs[0] += b * t_out * (mod.in_channels // mod.groups) * mod.out_channels * mod.kernel_size[0]

    handles = [m.register_forward_hook(hook) for m in model.modules()
               if isinstance(m, (nn.Linear, nn.Conv1d, nn.ConvTranspose1d))]
    try:
        with torch.inference_mode():
            model(torch.zeros(batch, horizon, input_dim), torch.zeros(batch), torch.zeros(batch, global_cond_dim))
    finally:
        for hd in handles:
            hd.remove()
    return 2.0 * macs[0]


# ----------------------------------------------------------------------------------------------
# Scheduler (DDPM, squaredcos_cap_v2, epsilon prediction, clip x0 to [-1, 1], fixed_small)
# ----------------------------------------------------------------------------------------------


class NoiseSchedule:
    def __init__(self, num_train_timesteps=100):
        n = num_train_timesteps
        self.n = n

        def abar(t):
            return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

        betas = [min(1.0 - abar((i + 1) / n) / abar(i / n), 0.999) for i in range(n)]
        self.betas = torch.tensor(betas, dtype=torch.float64)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        self.ac = [float(a) for a in self.alphas_cumprod]

    def timesteps(self, sampler):
        if sampler == "ddpm":
            return list(range(self.n - 1, -1, -1)), 1
        if sampler.startswith("ddim-"):
            k = int(sampler[len("ddim-"):])
            if not 1 <= k <= self.n:
                raise ValueError(f"ddim steps must be in 1..{self.n}, got {k}")
            ratio = self.n // k
            return [i * ratio for i in range(k - 1, -1, -1)], ratio
        raise ValueError(f"unknown sampler {sampler!r} (ddpm or ddim-K)")

    def ddpm_step(self, eps, t, x, noise):
        a_t = self.ac[t]
        a_prev = self.ac[t - 1] if t > 0 else 1.0
        b_t, b_prev = 1.0 - a_t, 1.0 - a_prev
        cur_a = a_t / a_prev
        cur_b = 1.0 - cur_a
        x0 = ((x - math.sqrt(b_t) * eps) / math.sqrt(a_t)).clamp_(-1.0, 1.0)
        mean = (math.sqrt(a_prev) * cur_b / b_t) * x0 + (math.sqrt(cur_a) * b_prev / b_t) * x
        if t > 0:
            var = max(b_prev / b_t * cur_b, 1e-20)
            mean = mean + math.sqrt(var) * noise
        return mean

    def ddim_step(self, eps, t, ratio, x):
        a_t = self.ac[t]
        prev = t - ratio
        a_prev = self.ac[prev] if prev >= 0 else 1.0
        x0 = ((x - math.sqrt(1.0 - a_t) * eps) / math.sqrt(a_t)).clamp_(-1.0, 1.0)
        eps = (x - math.sqrt(a_t) * x0) / math.sqrt(1.0 - a_t)  # re-derived after clipping
        return math.sqrt(a_prev) * x0 + math.sqrt(1.0 - a_prev) * eps


def sample_chunks(model, sched, sampler, obs_cond, batch, horizon, action_dim, gen):
    """One network evaluation per visited step; obs_cond [C] repeated over the batch."""
    steps, ratio = sched.timesteps(sampler)
    cond = obs_cond[None, :].expand(batch, -1).contiguous()
    x = torch.randn(batch, horizon, action_dim, generator=gen)
    for t in steps:
        ts = torch.full((batch,), float(t))
        eps = model(x, ts, cond)
        if sampler == "ddpm":
            noise = torch.randn(x.shape, generator=gen) if t > 0 else None
            x = sched.ddpm_step(eps, t, x, noise)
        else:
            x = sched.ddim_step(eps, t, ratio, x)
    return x, len(steps)


# ----------------------------------------------------------------------------------------------
# Check file (safetensors): weights under state_dict names + input.* / expected.output + metadata
# ----------------------------------------------------------------------------------------------


def _meta_get(meta, *keys, default=None):
    for k in keys:
        if k in meta:
            return meta[k]
    if default is None:
        raise KeyError(f"metadata lacks {keys[0]!r} (has {sorted(meta)})")
    return default


def model_from_metadata(meta):
    down = [int(d) for d in str(_meta_get(meta, "down_dims")).replace("[", "").replace("]", "").split(",") if d.strip()]
    cps = str(_meta_get(meta, "cond_predict_scale", default="true")).strip().lower() in ("1", "true", "yes")
    return ConditionalUnet1D(
        input_dim=int(_meta_get(meta, "input_dim")),
        global_cond_dim=int(_meta_get(meta, "global_cond_dim")),
        diffusion_step_embed_dim=int(_meta_get(meta, "dsed", "diffusion_step_embed_dim")),
        down_dims=down,
        kernel_size=int(_meta_get(meta, "kernel_size", default="5")),
        n_groups=int(_meta_get(meta, "n_groups", default="8")),
        cond_predict_scale=cps,
    )


def run_check(path):
    from safetensors import safe_open

    tensors = {}
    with safe_open(path, framework="pt") as f:
        meta = f.metadata() or {}
        for k in f.keys():
            tensors[k] = f.get_tensor(k)
    model = model_from_metadata(meta).float().eval()
    inputs = {k: tensors.pop(k) for k in ("input.sample", "input.timesteps", "input.global_cond", "expected.output")}
    # Optional: the gradient of sum(output * input.grad_out) with respect to every parameter.
    grad_out = tensors.pop("input.grad_out", None)
    expected_grads = {k[len("expected.grad."):]: tensors.pop(k) for k in list(tensors) if k.startswith("expected.grad.")}
    state = {k: v.float() for k, v in tensors.items()}
    model.load_state_dict(state, strict=True)
    args = (inputs["input.sample"].float(), inputs["input.timesteps"].float(), inputs["input.global_cond"].float())
    with torch.inference_mode():
        out = model(*args)
    exp = inputs["expected.output"].float()
    if out.shape != exp.shape:
        raise ValueError(f"output shape {tuple(out.shape)} != expected.output {tuple(exp.shape)}")
    result = {"max_abs_diff": float((out - exp).abs().max()), "max_abs": float(exp.abs().max()),
              "file": path, "shape": list(exp.shape)}
    if grad_out is not None:
        model.zero_grad()
        (model(*args) * grad_out.float()).sum().backward()
        worst, worst_name = 0.0, None
        for name, p in model.named_parameters():
            if name not in expected_grads:
                raise KeyError(f"{path}: no expected.grad.{name}")
            e = expected_grads[name].float()
            rel = float((p.grad - e).abs().max()) / max(float(e.abs().max()), 1e-12)
            if rel >= worst:
                worst, worst_name = rel, name
        result["grad_worst_rel_diff"] = worst
        result["grad_worst_param"] = worst_name
        result["grad_params"] = len(expected_grads)
    return result


def write_check_file(path, model, meta, batch, horizon, gen):
    from safetensors.torch import save_file

    a = model.final_conv[1].out_channels
    c = int(meta["global_cond_dim"])
    sample = torch.randn(batch, horizon, a, generator=gen)
    ts = torch.randint(0, 100, (batch,), generator=gen).float()
    cond = torch.randn(batch, c, generator=gen)
    with torch.inference_mode():
        out = model(sample, ts, cond)
    tensors = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    tensors.update({"input.sample": sample, "input.timesteps": ts, "input.global_cond": cond,
                    "expected.output": out.contiguous().clone()})
    save_file(tensors, path, metadata={k: str(v) for k, v in meta.items()})


# ----------------------------------------------------------------------------------------------
# Benchmarks
# ----------------------------------------------------------------------------------------------


def timed(fn, repeats, warmup):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_sampling(model, sched, samplers, args, flop_per_forward):
    gen = torch.Generator().manual_seed(1)
    obs = torch.randn(args.n_obs * args.obs_dim, generator=gen)
    res = {}
    for s in samplers:
        with torch.inference_mode():
            evals = len(sched.timesteps(s)[0])
            med = timed(lambda: sample_chunks(model, sched, s, obs, args.batch, args.horizon, args.action_dim, gen),
                        args.repeats, args.warmup)
        res[s] = {"median_s": med, "chunks_per_s": args.batch / med, "evals": evals,
                  "gflops": evals * flop_per_forward / 1e9 / med}
        print(f"[dp_torch] {s}: {med:.4f} s median", file=sys.stderr)
    return res


def bench_train(model, args):
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
    gen = torch.Generator().manual_seed(2)
    b = args.train_batch
    c = args.n_obs * args.obs_dim
    x = torch.randn(b, args.horizon, args.action_dim, generator=gen)
    ts = torch.randint(0, 100, (b,), generator=gen).float()
    cond = torch.randn(b, c, generator=gen)
    target = torch.randn(b, args.horizon, args.action_dim, generator=gen)

    def step():
        opt.zero_grad(set_to_none=True)
        loss = F.mse_loss(model(x, ts, cond), target)
        loss.backward()
        opt.step()

    med = timed(step, args.repeats, args.warmup)
    model.eval()
    print(f"[dp_torch] train step: {med:.4f} s median", file=sys.stderr)
    return {"batch": b, "median_step_s": med, "samples_per_s": b / med}


def self_test(args):
    import os
    import tempfile

    dims = [int(d) for d in args.down_dims.split(",")]
    c = args.n_obs * args.obs_dim
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    model = ConditionalUnet1D(args.action_dim, c, args.dsed, dims, args.kernel_size, args.n_groups).eval()
    # GroupNorm affine starts at (1, 0); perturb it so a mix-up of names would show in the diff.
    with torch.no_grad():
        for n, p in model.named_parameters():
            if ".block.1." in n:
                p.add_(0.1 * torch.randn(p.shape, generator=gen))
    meta = {"down_dims": ",".join(map(str, dims)), "dsed": args.dsed, "kernel_size": args.kernel_size,
            "n_groups": args.n_groups, "input_dim": args.action_dim, "global_cond_dim": c}
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "selftest.safetensors")
        write_check_file(path, model, meta, 4, args.horizon, gen)
        check = run_check(path)
    check["file"] = None
    ok = check["max_abs_diff"] == 0.0 and check["max_abs"] > 0.0
    # Reference parameter counts (A=2, C=40, dsed=128).
    counts = {}
    for dd, want in (([32, 64, 128], 1_393_314), ([64, 128, 256], 4_559_554)):
        got = count_params(ConditionalUnet1D(2, 40, 128, dd))
        counts[",".join(map(str, dd))] = {"params": got, "expected": want}
        ok = ok and got == want
    flop = forward_flops(ConditionalUnet1D(2, 40, 128, [32, 64, 128]), 256, 16, 2, 40)
    out = {"self_test": "pass" if ok else "FAIL", "check": check, "param_counts": counts,
           "gflop_per_forward_32_64_128_B256_T16": flop / 1e9,
           "mflop_per_sample": flop / 256 / 1e6}
    print(json.dumps(out))
    return 0 if ok else 1


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--down-dims", default="32,64,128")
    ap.add_argument("--dsed", type=int, default=128, help="diffusion_step_embed_dim")
    ap.add_argument("--kernel-size", type=int, default=5)
    ap.add_argument("--n-groups", type=int, default=8)
    ap.add_argument("--batch", type=int, default=256, help="chunks sampled at once")
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--obs-dim", type=int, default=20)
    ap.add_argument("--n-obs", type=int, default=2)
    ap.add_argument("--action-dim", type=int, default=2)
    ap.add_argument("--samplers", default="ddpm,ddim-16,ddim-10", help="comma list; empty to skip sampling")
    ap.add_argument("--train-batch", type=int, default=64, help="0 to skip the training benchmark")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1, help="untimed runs before each timed set")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--check", metavar="FILE.safetensors", help="compare against a vigil forward dump")
    ap.add_argument("--self-test", action="store_true", help="round-trip a self-made check file and verify counts")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    if args.self_test:
        return self_test(args)

    torch.manual_seed(args.seed)
    dims = [int(d) for d in args.down_dims.split(",")]
    c = args.n_obs * args.obs_dim
    model = ConditionalUnet1D(args.action_dim, c, args.dsed, dims, args.kernel_size, args.n_groups).float().eval()
    mult = 2 ** (len(dims) - 1)
    if args.horizon % mult:
        raise SystemExit(f"horizon {args.horizon} must be a multiple of {mult}")
    flop = forward_flops(model, args.batch, args.horizon, args.action_dim, c)

    check = run_check(args.check) if args.check else None
    samplers = [s.strip() for s in args.samplers.split(",") if s.strip()]
    sched = NoiseSchedule(100)
    sampling = bench_sampling(model, sched, samplers, args, flop) if samplers else {}
    train = bench_train(model, args) if args.train_batch > 0 else None

    out = {
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "config": {"down_dims": dims, "dsed": args.dsed, "kernel_size": args.kernel_size, "n_groups": args.n_groups,
                   "batch": args.batch, "horizon": args.horizon, "action_dim": args.action_dim,
                   "global_cond_dim": c, "repeats": args.repeats, "warmup": args.warmup},
        "params": count_params(model),
        "gflop_per_forward": flop / 1e9,
        "sampling": sampling,
        "train": train,
        "check": check,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
