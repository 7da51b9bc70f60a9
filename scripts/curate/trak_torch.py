#!/usr/bin/env python3
"""MadryLab traker 0.3.2 reference for vigil-curate (CUPID: TRAK influence of training samples on a
diffusion policy's rollouts).

Subcommands (each prints ONE JSON object on stdout; progress goes to stderr):
  make-bundle OUT   a synthetic check bundle from PyTorch (small random ConditionalUnet1D in vigil's
                    policy-dir format, random normalised inputs, a Gaussian projection or identity)
  check BUNDLE      influence scores three ways: (a) traker's TRAKer, (b) direct torch.func, (c) vigil's
                    vigil_scores.npy if present; Spearman correlations and relative differences
  bench             traker's CPU featurisation throughput (per-sample gradient, BasicProjector) on a
                    vigil policy (default models/pusht-dp, 1.39M parameters)

Model output (CUPID, thesis app. C), for one sample with D (timestep, noise) draws:
  f = (1/D) sum_d mean_{h*A} eps_theta(noisy_d, t_d, cond)^2
which equals the mean of eps^2 over all D*h*A elements. The out-to-loss weight Q is 1.

Run with the traker venv (scripts/curate/setup_trak.sh):  /work/venvs/trak/bin/python scripts/curate/trak_torch.py ...
See scripts/curate/README.md.
"""

import argparse
import json
import logging
import math
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT / "scripts" / "bench"))
import dp_torch  # noqa: E402  (ConditionalUnet1D with vigil's parameter names; NoiseSchedule)

from trak import TRAKer  # noqa: E402
from trak.gradient_computers import FunctionalGradientComputer  # noqa: E402
from trak.modelout_functions import AbstractModelOutput  # noqa: E402
from trak.projectors import AbstractProjector, BasicProjector, NoOpProjector, ProjectionType  # noqa: E402


def log(*a):
    print("[trak_torch]", *a, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# Policy directory (vigil format): policy.json + model.safetensors
# ----------------------------------------------------------------------------------------------


def model_from_policy_json(meta):
    u = meta["unet"]
    return dp_torch.ConditionalUnet1D(
        input_dim=int(u["input_dim"]),
        global_cond_dim=int(u["global_cond_dim"]),
        diffusion_step_embed_dim=int(u["diffusion_step_embed_dim"]),
        down_dims=[int(d) for d in u["down_dims"]],
        kernel_size=int(u.get("kernel_size", 5)),
        n_groups=int(u.get("n_groups", 8)),
        cond_predict_scale=bool(u.get("cond_predict_scale", True)),
    )


def load_policy(policy_dir):
    from safetensors.torch import load_file

    policy_dir = Path(policy_dir)
    meta = json.loads((policy_dir / "policy.json").read_text())
    model = model_from_policy_json(meta)
    state = {k: v.float() for k, v in load_file(str(policy_dir / "model.safetensors")).items()}
    model.load_state_dict(state, strict=True)
    return model.float().eval(), meta


def cast_time_embedding(model, dtype):
    """dp_torch's SinusoidalPosEmb always returns float32; in a float64 copy of the net, cast its
    output (an input-only quantity, no parameters) so the following Linear gets float64."""
    if dtype != torch.float32:
        model.diffusion_step_encoder[0].register_forward_hook(lambda m, i, o: o.to(dtype))
    return model


# ----------------------------------------------------------------------------------------------
# CUPID model output for traker, and the same function for the direct computation
# ----------------------------------------------------------------------------------------------


def cupid_output(model, weights, buffers, cond, noisy, timesteps):
    """One sample: cond [C], noisy [D, h, A], timesteps [D] (int) -> scalar
    (1/D) sum_d mean_{h,A} eps_theta(noisy_d, t_d, cond)^2."""
    d = noisy.shape[0]
    c = cond.unsqueeze(0).expand(d, cond.shape[-1])
    eps = torch.func.functional_call(model, (weights, buffers), (noisy, timesteps.to(noisy.dtype), c))
    return eps.pow(2).mean()


class CupidModelOutput(AbstractModelOutput):
    """traker model-output function: get_output is what FunctionalGradientComputer wraps in
    torch.func.grad(argnums=1) and vmaps over the batch (one sample at a time, no batch dim);
    get_out_to_loss_grad returns Q = 1 for every train sample (scores are then not reweighted)."""

    def __init__(self):
        super().__init__()

    @staticmethod
    def get_output(model, weights, buffers, cond, noisy, timesteps):
        return cupid_output(model, weights, buffers, cond, noisy, timesteps)

    def get_out_to_loss_grad(self, model, weights, buffers, batch):
        cond = batch[0]
        return torch.ones(cond.shape[0], 1, dtype=cond.dtype, device=cond.device)


class MatrixProjector(AbstractProjector):
    """A traker projector that multiplies by a GIVEN [p, d] matrix whose rows follow `order`
    (params.json: torch names, each tensor flattened row-major in torch layout). traker hands
    project() a dict name -> [B, *shape] of per-sample gradients (FunctionalGradientComputer output),
    so the flattening order is ours to choose: we follow `order`, not named_parameters()."""

    def __init__(self, matrix, order, device="cpu", dtype=torch.float32):
        matrix = torch.as_tensor(matrix, dtype=dtype, device=device)
        p, d = matrix.shape
        super().__init__(grad_dim=p, proj_dim=d, seed=0, proj_type="given", device=device)
        self.matrix = matrix
        self.order = list(order)
        self.dtype = dtype

    def project(self, grads, model_id):
        if not isinstance(grads, dict):
            raise TypeError("MatrixProjector needs the dict of per-parameter gradients (flat input has traker's order)")
        return flatten(grads, self.order).to(self.dtype) @ self.matrix

    def free_memory(self):
        """Kept: the given matrix is not regenerable (TRAKer.finalize_features calls this)."""


def flatten(grads, order):
    """dict name -> [B, *shape] to [B, p], tensors in `order` (names, or params.json [name, shape] pairs)."""
    names = [o if isinstance(o, str) else o[0] for o in order]
    b = next(iter(grads.values())).shape[0]
    return torch.cat([grads[n].reshape(b, -1) for n in names], dim=1)


# ----------------------------------------------------------------------------------------------
# Bundle I/O
# ----------------------------------------------------------------------------------------------


def load_bundle(path):
    path = Path(path)
    meta = json.loads((path / "bundle.json").read_text())
    order = json.loads((path / "params.json").read_text())["order"]
    model, policy = load_policy(path / "policy")
    b = {"meta": meta, "order": order, "model": model, "policy": policy, "path": str(path)}
    for split in ("train", "test"):
        b[split] = (np.load(path / f"{split}_cond.npy"), np.load(path / f"{split}_noisy.npy"),
                    np.load(path / f"{split}_timesteps.npy"))
    b["projection"] = np.load(path / "projection.npy") if (path / "projection.npy").exists() else None
    b["vigil_scores"] = np.load(path / "vigil_scores.npy") if (path / "vigil_scores.npy").exists() else None
    validate_bundle(b)
    return b


def validate_bundle(b):
    meta, order, model = b["meta"], b["order"], b["model"]
    named = {n: tuple(p.shape) for n, p in model.named_parameters()}
    names = [n for n, _ in order]
    if sorted(names) != sorted(named) or len(set(names)) != len(names):
        missing, extra = sorted(set(named) - set(names)), sorted(set(names) - set(named))
        raise SystemExit(f"params.json order != model parameters (missing {missing[:5]}, extra {extra[:5]})")
    for n, shape in order:
        if tuple(shape) != named[n]:
            raise SystemExit(f"params.json shape of {n} is {shape}, the model has {list(named[n])}")
    p = sum(math.prod(s) for _, s in order)
    if int(meta["p"]) != p:
        raise SystemExit(f"bundle.json p={meta['p']} but the parameters count {p}")
    proj = b["projection"]
    d = p if proj is None else proj.shape[1]
    if proj is not None and (proj.ndim != 2 or proj.shape[0] != p):
        raise SystemExit(f"projection.npy shape {proj.shape}, expected [{p}, d]")
    if proj is not None and proj.dtype != np.float32:
        raise SystemExit(f"projection.npy dtype {proj.dtype}, expected float32")
    if int(meta["d"]) != d:
        raise SystemExit(f"bundle.json d={meta['d']} but the projection gives {d}")
    u = b["policy"]["unet"]
    h, a, c = int(b["policy"]["horizon"]), int(u["input_dim"]), int(u["global_cond_dim"])
    for split, n_key in (("train", "n_train"), ("test", "n_test")):
        cond, noisy, ts = b[split]
        n, dd = int(meta[n_key]), int(meta["draws"])
        want = {"cond": (n, c), "noisy": (n, dd, h, a), "timesteps": (n, dd)}
        for name, arr in (("cond", cond), ("noisy", noisy), ("timesteps", ts)):
            if arr.shape != want[name]:
                raise SystemExit(f"{split}_{name}.npy shape {arr.shape}, expected {want[name]}")
        if cond.dtype != np.float32 or noisy.dtype != np.float32:
            raise SystemExit(f"{split}_cond/noisy must be float32 (got {cond.dtype}, {noisy.dtype})")
        if ts.dtype != np.int64:
            raise SystemExit(f"{split}_timesteps.npy must be int64 (got {ts.dtype})")
    vs = b["vigil_scores"]
    if vs is not None and vs.shape != (int(meta["n_test"]), int(meta["n_train"])):
        raise SystemExit(f"vigil_scores.npy shape {vs.shape}, expected [n_test, n_train]")


# ----------------------------------------------------------------------------------------------
# make-bundle
# ----------------------------------------------------------------------------------------------


def random_inputs(n, draws, horizon, action_dim, cond_dim, sched, gen):
    """Normalised conditioning ~ U(-1, 1); x0 ~ U(-1, 1); t ~ U{0..T-1}; noise ~ N(0, 1);
    noisy = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise."""
    cond = torch.rand(n, cond_dim, generator=gen) * 2 - 1
    x0 = torch.rand(n, 1, horizon, action_dim, generator=gen) * 2 - 1
    ts = torch.randint(0, sched.n, (n, draws), generator=gen)
    noise = torch.randn(n, draws, horizon, action_dim, generator=gen)
    ab = sched.alphas_cumprod[ts].float()[..., None, None]
    noisy = ab.sqrt() * x0 + (1 - ab).sqrt() * noise
    return cond.float().numpy(), noisy.float().numpy(), ts.to(torch.int64).numpy()


def cmd_make_bundle(args):
    from safetensors.torch import save_file

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        if not args.force:
            raise SystemExit(f"{out} exists and is not empty (use --force)")
        shutil.rmtree(out)
    (out / "policy").mkdir(parents=True, exist_ok=True)
    meta = json.loads((ROOT / "models" / "pusht-dp" / "policy.json").read_text())
    meta["unet"]["down_dims"] = [int(d) for d in args.down_dims.split(",")]
    if args.dsed:
        meta["unet"]["diffusion_step_embed_dim"] = args.dsed
    if args.n_groups:
        meta["unet"]["n_groups"] = args.n_groups
    mult = 2 ** (len(meta["unet"]["down_dims"]) - 1)
    if meta["horizon"] % mult:
        raise SystemExit(f"horizon {meta['horizon']} must be a multiple of {mult}")

    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    model = model_from_policy_json(meta).float().eval()
    with torch.no_grad():  # GroupNorm starts at (1, 0): perturb so a name mix-up would show
        for n, p in model.named_parameters():
            if ".block.1." in n:
                p.add_(0.1 * torch.randn(p.shape, generator=gen))
    save_file({k: v.detach().contiguous().clone() for k, v in model.state_dict().items()},
              str(out / "policy" / "model.safetensors"))
    (out / "policy" / "policy.json").write_text(json.dumps(meta, indent=2) + "\n")

    named = [(n, list(p.shape)) for n, p in model.named_parameters()]
    if args.param_order == "torch":
        order = named
    elif args.param_order == "sorted":
        order = sorted(named)
    else:
        order = named[::-1]
    (out / "params.json").write_text(json.dumps({"order": order}) + "\n")
    p = sum(math.prod(s) for _, s in order)

    if args.proj_dim > 0:
        rng = np.random.default_rng(args.seed + 1)
        proj = rng.standard_normal((p, args.proj_dim), dtype=np.float32)
        np.save(out / "projection.npy", proj)
        d = args.proj_dim
    else:
        d = p
    sched = dp_torch.NoiseSchedule(int(meta["schedule"]["num_train_timesteps"]))
    h, a, c = meta["horizon"], meta["unet"]["input_dim"], meta["unet"]["global_cond_dim"]
    for split, n in (("train", args.n_train), ("test", args.n_test)):
        cond, noisy, ts = random_inputs(n, args.draws, h, a, c, sched, gen)
        np.save(out / f"{split}_cond.npy", cond)
        np.save(out / f"{split}_noisy.npy", noisy)
        np.save(out / f"{split}_timesteps.npy", ts)
    bundle = {"lambda": args.lam, "p": p, "d": d, "draws": args.draws, "n_train": args.n_train,
              "n_test": args.n_test}
    (out / "bundle.json").write_text(json.dumps(bundle, indent=2) + "\n")
    if args.lambda_rel > 0:  # lambda = r * largest eigenvalue of X^T X (train features, direct fp32)
        torch.set_num_threads(args.threads)
        b = load_bundle(out)
        model = load_policy(out / "policy")[0]
        proj = None if b["projection"] is None else torch.from_numpy(b["projection"])
        x = direct_features(model, b["order"], b["train"], proj, torch.float32, args.batch).double()
        lmax = float(torch.linalg.eigvalsh(x @ x.T if x.shape[1] > x.shape[0] else x.T @ x)[-1])
        args.lam = args.lambda_rel * lmax
        bundle.update({"lambda": args.lam, "lambda_rel": args.lambda_rel, "lambda_rel_of": lmax})
        (out / "bundle.json").write_text(json.dumps(bundle, indent=2) + "\n")
    if d > args.n_train and args.lam == 0.0:
        log(f"warning: d={d} > n_train={args.n_train} with lambda=0: X^T X is singular")
    res = {"bundle": str(out), **bundle, "lambda": args.lam, "down_dims": meta["unet"]["down_dims"],
           "diffusion_step_embed_dim": meta["unet"]["diffusion_step_embed_dim"],
           "param_order": args.param_order, "projection": "gaussian N(0,1)" if args.proj_dim > 0 else "identity"}
    if args.with_scores:
        torch.set_num_threads(args.threads)
        b = load_bundle(out)
        s, _ = direct_scores(b, torch.float32, args.batch)
        np.save(out / "vigil_scores.npy", s.astype(np.float32))
        res["vigil_scores"] = "written by trak_torch direct fp32 (a stand-in for vigil, for testing check)"
        bundle["vigil_scores_source"] = "trak_torch.py direct float32 (synthetic stand-in)"
        (out / "bundle.json").write_text(json.dumps(bundle, indent=2) + "\n")
    print(json.dumps(res))
    return 0


# ----------------------------------------------------------------------------------------------
# Scores: direct torch.func and traker
# ----------------------------------------------------------------------------------------------


def batches(arrs, bs, dtype=None):
    n = arrs[0].shape[0]
    for i in range(0, n, bs):
        out = [torch.from_numpy(np.ascontiguousarray(x[i:i + bs])) for x in arrs]
        if dtype is not None:
            out = [x.to(dtype) if x.is_floating_point() else x for x in out]
        yield i, out


def direct_features(model, order, arrs, proj, dtype, bs):
    """Exact per-sample gradients (vmap(grad)) of the CUPID output, flattened in params.json order,
    projected by `proj` (None = identity), divided by sqrt(p)."""
    params = {n: p.detach() for n, p in model.named_parameters()}
    buffers = {n: b.detach() for n, b in model.named_buffers()}
    p_total = sum(v.numel() for v in params.values())
    g = torch.func.vmap(torch.func.grad(cupid_output, argnums=1), in_dims=(None, None, None, 0, 0, 0))
    rows = []
    for _, (cond, noisy, ts) in batches(arrs, bs, dtype):
        flat = flatten(g(model, params, buffers, cond, noisy, ts), order)
        rows.append(flat if proj is None else flat @ proj)
    return torch.cat(rows) / math.sqrt(p_total)


def direct_scores(b, dtype, bs):
    t0 = time.perf_counter()
    model = cast_time_embedding(load_policy(Path(b["path"]) / "policy")[0].to(dtype), dtype)
    proj = None if b["projection"] is None else torch.from_numpy(b["projection"]).to(dtype)
    x = direct_features(model, b["order"], b["train"], proj, dtype, bs)
    gt = direct_features(model, b["order"], b["test"], proj, dtype, bs)
    lam = float(b["meta"]["lambda"])
    n, d = x.shape
    if d <= n:  # K = X^T X + lambda I (d x d), scores = G_test K^-1 X^T
        k = x.T @ x + lam * torch.eye(d, dtype=dtype)
        scores = gt @ torch.linalg.solve(k, x.T)  # [M, N]
        ev = torch.linalg.eigvalsh(k) if d <= 4000 else None
        form = "K = X^T X + lambda I (d x d), solve"
        e_min, e_max = (float(ev[0]), float(ev[-1])) if ev is not None else (None, None)
    else:  # same scores via (X^T X + lambda I)^-1 X^T = X^T (X X^T + lambda I)^-1 (N x N)
        a = x @ x.T + lam * torch.eye(n, dtype=dtype)
        scores = torch.linalg.solve(a, x @ gt.T).T  # A symmetric
        ev = torch.linalg.eigvalsh(a)
        form = "d > N: X^T (X X^T + lambda I)^-1 (N x N), solve; K has d - N eigenvalues = lambda"
        e_min, e_max = lam, float(ev[-1])
    info = {"dtype": str(dtype).replace("torch.", ""), "seconds": time.perf_counter() - t0, "form": form,
            "K_eig_min": e_min, "K_eig_max": e_max,
            "K_cond": (e_max / e_min if e_min else float("inf")) if e_max is not None else None,
            "train_grads": x.to(torch.float64).numpy(), "test_grads": gt.to(torch.float64).numpy()}
    if e_min is not None and e_min <= 0:
        log("warning: K is singular (d > N with lambda = 0?): scores are not defined")
    return scores.to(torch.float64).numpy(), info


def traker_scores(b, bs, save_dir):
    """TRAKer (fp32, CPU, one checkpoint, model_id 0) with CupidModelOutput and the bundle's matrix.
    Returns traker's scores transposed to [M, N] (as returned: / mean|(X^T X + lambda I)^-1|, * Q=1)
    and the mean|inverse| factor recomputed from traker's own stored (projected, /sqrt(p)) grads."""
    t0 = time.perf_counter()
    model = load_policy(Path(b["path"]) / "policy")[0]
    n, m = int(b["meta"]["n_train"]), int(b["meta"]["n_test"])
    lam = float(b["meta"]["lambda"])
    if b["projection"] is None:
        projector = NoOpProjector(device="cpu")  # traker's own; proj_dim 0 -> TRAKer uses num_params
    else:
        projector = MatrixProjector(b["projection"], [nm for nm, _ in b["order"]], device="cpu")
    tr = TRAKer(model=model, task=CupidModelOutput(), train_set_size=n, save_dir=str(save_dir),
                load_from_save_dir=True, device="cpu", projector=projector, use_half_precision=False,
                lambda_reg=lam, logging_level=logging.WARNING)
    tr.load_checkpoint(model.state_dict(), model_id=0)
    for _, batch in batches(b["train"], bs):
        tr.featurize(batch=batch, num_samples=batch[0].shape[0])
    tr.finalize_features()
    tr.saver.load_current_store(0)
    g = torch.as_tensor(np.array(tr.saver.current_store["grads"]), dtype=torch.float32)
    q = np.array(tr.saver.current_store["out_to_loss"]).ravel()
    xtx = tr.score_computer.get_xtx(g)
    inv = torch.linalg.inv((xtx + lam * torch.eye(xtx.shape[0], dtype=xtx.dtype)).to(torch.float32))
    mean_abs_inv = float(inv.abs().mean())
    tr.start_scoring_checkpoint(exp_name="rollouts", checkpoint=model.state_dict(), model_id=0, num_targets=m)
    for _, batch in batches(b["test"], bs):
        tr.score(batch=batch, num_samples=batch[0].shape[0])
    s = np.array(tr.finalize_scores(exp_name="rollouts"))  # [N, M]
    tr.saver.load_current_store(0, "rollouts", m)
    gt = np.array(tr.saver.current_store["rollouts_grads"])
    info = {"seconds": time.perf_counter() - t0, "proj_dim": int(tr.proj_dim), "num_params": int(tr.num_params),
            "normalize_factor_sqrt_p": float(tr.normalize_factor), "mean_abs_inverse": mean_abs_inv,
            "out_to_loss_unique": sorted(set(float(v) for v in q)),
            "projector": type(projector).__name__, "train_grads": g.numpy().astype(np.float64),
            "test_grads": gt.astype(np.float64)}
    return s.T.astype(np.float64), info


# ----------------------------------------------------------------------------------------------
# Comparison
# ----------------------------------------------------------------------------------------------


def rankdata(x):
    x = np.asarray(x, dtype=np.float64).ravel()
    order = np.argsort(x, kind="mergesort")
    _, inv, counts = np.unique(x[order], return_inverse=True, return_counts=True)
    end = np.cumsum(counts)
    avg = (end - counts + end - 1) / 2.0
    r = np.empty(len(x))
    r[order] = avg[inv]
    return r


def pearson(a, b):
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    a, b = a - a.mean(), b - b.mean()
    den = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b / den) if den > 0 else float("nan")


def spearman(a, b):
    return pearson(rankdata(a), rankdata(b))


def compare(x, y):
    """x, y: [M, N]. Spearman over all entries and mean over test rows; relative differences
    (max|x-y| / max|x|, and the elementwise max over entries with |x| > 1e-3 max|x|)."""
    rows = [spearman(x[i], y[i]) for i in range(x.shape[0])] if x.shape[1] > 1 else []
    diff = np.abs(x - y)
    scale = np.abs(x).max()
    big = np.abs(x) > 1e-3 * scale
    return {"spearman_all": spearman(x, y),
            "spearman_row_mean": float(np.mean(rows)) if rows else None,
            "spearman_row_min": float(np.min(rows)) if rows else None,
            "pearson_all": pearson(x, y),
            "max_abs_diff_over_max_abs": float(diff.max() / scale) if scale > 0 else None,
            "max_elementwise_rel_diff": float((diff[big] / np.abs(x[big])).max()) if big.any() else None,
            "ratio_median": float(np.median(y[big] / x[big])) if big.any() else None}


def coord_permutation(order_from, order_to):
    """Index array idx with flat_to = flat_from[idx] for two [name, shape] orders of the same tensors."""
    start, pos = {}, 0
    for n, shape in order_from:
        start[n] = pos
        pos += math.prod(shape)
    return np.concatenate([np.arange(start[n], start[n] + math.prod(sh)) for n, sh in order_to])


def rel(x, y):
    return float(np.abs(x - y).max() / np.abs(x).max())


def cmd_check(args):
    torch.set_num_threads(args.threads)
    b = load_bundle(args.bundle)
    meta = b["meta"]
    res = {"bundle": b["path"], "meta": meta,
           "projection": "identity (projection.npy absent)" if b["projection"] is None else "projection.npy",
           "torch": torch.__version__, "threads": torch.get_num_threads()}
    import importlib.metadata as md
    res["traker"] = md.version("traker")
    res["shapes"] = {"train_noisy": list(b["train"][1].shape), "test_noisy": list(b["test"][1].shape),
                     "projection": None if b["projection"] is None else list(b["projection"].shape),
                     "vigil_scores": None if b["vigil_scores"] is None else list(b["vigil_scores"].shape),
                     "scores": [int(meta["n_test"]), int(meta["n_train"])]}
    if int(meta["d"]) > 6000:
        log(f"warning: d={meta['d']}: traker inverts a d x d matrix (slow)")

    log("direct torch.func scores ...")
    sb, ib = direct_scores(b, torch.float64 if args.direct_dtype == "float64" else torch.float32, args.batch)
    res["direct"] = {k: v for k, v in ib.items() if not k.endswith("_grads")}
    scores = {"direct": sb}
    if b["vigil_scores"] is not None:
        scores["vigil"] = b["vigil_scores"].astype(np.float64)
    if not args.skip_traker:
        log("traker scores ...")
        with tempfile.TemporaryDirectory(prefix="trak-") as td:
            sa_raw, ia = traker_scores(b, args.batch, Path(td) / "trak_results")
        sa = sa_raw * ia["mean_abs_inverse"]
        scores["traker"] = sa
        res["traker_run"] = {k: v for k, v in ia.items() if not k.endswith("_grads")}
        if b["projection"] is None:  # NoOpProjector flattens in named_parameters() order: permute ours
            perm = coord_permutation(b["order"], [(n, list(q.shape)) for n, q in b["model"].named_parameters()])
            dtr, dte = ib["train_grads"][:, perm], ib["test_grads"][:, perm]
            res["traker_run"]["flatten_order"] = "named_parameters() (NoOpProjector); compared after permuting"
        else:
            dtr, dte = ib["train_grads"], ib["test_grads"]
            res["traker_run"]["flatten_order"] = "params.json (MatrixProjector)"
        res["traker_run"]["grads_rel_diff_vs_direct"] = {"train": rel(dtr, ia["train_grads"]),
                                                         "test": rel(dte, ia["test_grads"])}
        res["traker_run"]["raw_vs_rescaled"] = "traker returns scores / mean|(X^T X + lambda I)^-1| (times Q = 1)"
        res["traker_raw_rel_diff_vs_direct_after_rescale"] = rel(sb, sa)
    res["pairs"] = {}
    names = list(scores)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            res["pairs"][f"{names[i]}~{names[j]}"] = compare(scores[names[i]], scores[names[j]])
    if "vigil" in scores:
        res["max_rel_diff_direct_vs_vigil"] = res["pairs"]["direct~vigil"]["max_abs_diff_over_max_abs"]
    res["score_stats"] = {k: {"max_abs": float(np.abs(v).max()), "mean": float(v.mean())} for k, v in scores.items()}
    res["normalisations"] = {
        "sqrt_p": "both traker and direct divide the projected gradients by sqrt(p), p = number of parameters; "
                  "lambda is added to X^T X of those divided gradients (traker's lambda_reg). Equivalent to "
                  "undivided gradients with lambda*p; with lambda = 0 the scores do not depend on the division.",
        "mean_abs_inverse": "traker divides (X^T X + lambda I)^-1 by its mean |entry|; undone here by multiplying "
                            "traker's scores by that factor, recomputed from traker's own stored gradients, "
                            "so traker, direct and vigil are compared on the same scale",
        "out_to_loss": "CupidModelOutput returns Q = 1 for every train sample: no reweighting",
        "layout": "traker returns [n_train, n_test]; transposed here to vigil's [n_test, n_train]",
        "precision": f"traker fp32 (use_half_precision=False); direct {args.direct_dtype}; vigil as given",
    }
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res))
    ok = all(v["spearman_all"] >= 0.99 for v in res["pairs"].values())
    return 0 if ok else 1


# ----------------------------------------------------------------------------------------------
# bench
# ----------------------------------------------------------------------------------------------


def cmd_bench(args):
    torch.set_num_threads(args.threads)
    model, meta = load_policy(ROOT / args.policy if not Path(args.policy).is_absolute() else args.policy)
    p = sum(v.numel() for v in model.parameters())
    sched = dp_torch.NoiseSchedule(int(meta["schedule"]["num_train_timesteps"]))
    gen = torch.Generator().manual_seed(args.seed)
    u = meta["unet"]
    cond, noisy, ts = random_inputs(args.samples, args.draws, meta["horizon"], u["input_dim"],
                                    u["global_cond_dim"], sched, gen)
    gc = FunctionalGradientComputer(model=model, task=CupidModelOutput(), grad_dim=p, dtype=torch.float32,
                                    device="cpu")
    log(f"p={p} draws={args.draws} samples={args.samples}: per-sample gradients (traker vmap(grad)) ...")
    grad_t, grads = [], []
    warm = [torch.from_numpy(x[:1]) for x in (cond, noisy, ts)]
    gc.compute_per_sample_grad(batch=warm)  # warm-up
    for i in range(args.samples):
        batch = [torch.from_numpy(x[i:i + 1]) for x in (cond, noisy, ts)]
        t0 = time.perf_counter()
        g = gc.compute_per_sample_grad(batch=batch)
        grad_t.append(time.perf_counter() - t0)
        grads.append(g)
    # traker's CPU projector as TRAKer builds it on CPU: BasicProjector, Normal, blocks of 100 columns,
    # the block matrix regenerated from its seed for every block of every call (num_blocks > 1).
    proj = BasicProjector(grad_dim=p, proj_dim=args.proj_dim, seed=0, proj_type=ProjectionType.normal,
                          device="cpu", dtype=torch.float32)
    log(f"BasicProjector: {proj.num_blocks} blocks of {proj.block_size} columns, "
        f"{p * proj.block_size * 4 / 2**20:.0f} MiB each; projecting in calls of {args.proj_batch} samples ...")
    proj_t, call_t = [], []
    for i in range(0, args.samples, args.proj_batch):
        chunk = grads[i:i + args.proj_batch]
        gd = {k: torch.cat([c[k] for c in chunk]) for k in chunk[0]}
        t0 = time.perf_counter()
        out = proj.project(gd, model_id=0)
        dt = time.perf_counter() - t0
        call_t.append(dt)
        proj_t += [dt / len(chunk)] * len(chunk)
        assert out.shape == (len(chunk), args.proj_dim)
    # breakdown of one block: generating the block vs multiplying by it
    gd = {k: torch.cat([c[k] for c in grads[:args.proj_batch]]) for k in grads[0]}
    from trak.utils import vectorize
    flat = vectorize(gd, device="cpu")
    t0 = time.perf_counter()
    proj.generate_sketch_matrix(proj.generator_states[0])
    gen_block = time.perf_counter() - t0
    t0 = time.perf_counter()
    _ = flat @ proj.proj_matrix
    mm_block = time.perf_counter() - t0
    nb = flat.shape[0]
    g_med, p_med = statistics.median(grad_t), statistics.median(proj_t)
    res = {
        "policy": str(args.policy), "params": p, "draws": args.draws, "proj_dim": args.proj_dim,
        "samples": args.samples, "proj_batch": args.proj_batch, "threads": torch.get_num_threads(),
        "torch": torch.__version__, "traker": __import__("importlib.metadata").metadata.version("traker"),
        "grad_ms_per_sample_median": 1e3 * g_med,
        "grad_ms_per_sample_min": 1e3 * min(grad_t),
        "proj_ms_per_sample_median": 1e3 * p_med,
        "proj_call_s": call_t,
        "proj_blocks": proj.num_blocks, "proj_block_size": proj.block_size,
        "proj_block_generate_ms": 1e3 * gen_block,
        "proj_block_matmul_ms_per_sample": 1e3 * mm_block / nb,
        "proj_if_matrix_kept_ms_per_sample": 1e3 * mm_block / nb * proj.num_blocks,
        "samples_per_s": 1.0 / (g_med + p_med),
        "samples_per_s_grad_only": 1.0 / g_med,
        "reference": "the reference measured traker here at ~0.7 samples/s (77 ms gradient + 1,444 ms "
                     "re-generated dense projection per sample)",
        "note": "projection cost per call is ~num_blocks x block generation whatever the batch, so the per-sample "
                "projection time falls as 1/proj_batch; the machine's 2 cores may be shared",
    }
    print(json.dumps(res))
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)

    mk = sub.add_parser("make-bundle", help="write a synthetic check bundle")
    mk.add_argument("out")
    mk.add_argument("--down-dims", default="8,16")
    mk.add_argument("--dsed", type=int, default=0, help="diffusion_step_embed_dim (0: the shipped 128)")
    mk.add_argument("--n-groups", type=int, default=0, help="GroupNorm groups (0: the shipped 8)")
    mk.add_argument("--n-train", type=int, default=64)
    mk.add_argument("--n-test", type=int, default=8)
    mk.add_argument("--draws", type=int, default=4)
    mk.add_argument("--proj-dim", type=int, default=256, help="0 = identity (no projection.npy)")
    mk.add_argument("--lambda", dest="lam", type=float, default=0.0)
    mk.add_argument("--lambda-rel", type=float, default=0.0,
                    help="if > 0: lambda = this x the largest eigenvalue of X^T X (overrides --lambda)")
    mk.add_argument("--param-order", choices=["sorted", "torch", "reversed"], default="sorted",
                    help="params.json order: sorted names (the safetensors file order), named_parameters(), or reversed")
    mk.add_argument("--seed", type=int, default=0)
    mk.add_argument("--with-scores", action="store_true",
                    help="also write vigil_scores.npy from the direct fp32 computation (a stand-in, for testing)")
    mk.add_argument("--batch", type=int, default=16)
    mk.add_argument("--threads", type=int, default=1)
    mk.add_argument("--force", action="store_true")

    ck = sub.add_parser("check", help="compare traker, direct torch.func and vigil scores on a bundle")
    ck.add_argument("bundle")
    ck.add_argument("--out", help="also write the JSON here")
    ck.add_argument("--batch", type=int, default=16, help="samples per vmap batch / featurize call")
    ck.add_argument("--direct-dtype", choices=["float64", "float32"], default="float64")
    ck.add_argument("--skip-traker", action="store_true")
    ck.add_argument("--threads", type=int, default=1, help="torch threads (1: no oversubscription when the cores are shared)")

    be = sub.add_parser("bench", help="traker featurisation throughput on a vigil policy (CPU)")
    be.add_argument("--policy", default="models/pusht-dp")
    be.add_argument("--proj-dim", type=int, default=4000)
    be.add_argument("--draws", type=int, default=64)
    be.add_argument("--samples", type=int, default=8)
    be.add_argument("--proj-batch", type=int, default=8, help="samples per projector call (traker: the featurize batch)")
    be.add_argument("--threads", type=int, default=2)
    be.add_argument("--seed", type=int, default=0)

    args = ap.parse_args()
    return {"make-bundle": cmd_make_bundle, "check": cmd_check, "bench": cmd_bench}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
