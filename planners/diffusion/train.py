"""``pdmsim train DATA... -o CHECKPOINT``: denoising score matching for the EDM denoiser.

Each step draws an augmented batch (``data.Batcher``), noise levels ln(sigma) ~ N(P_MEAN,
P_STD^2) and Gaussian noise, and takes an AdamW step on ``Denoiser.loss`` (EDM's weighting)
with gradient clipping; the learning rate warms up linearly over --warmup steps and then stays
constant, as in EDM, with the EMA weights (what the checkpoint ships) doing the averaging. The
schedule does not depend on the run's length, so a resumed run is the run that never stopped. A held-out split of the instances is scored with
fixed noise (``validation_loss``) every --eval-every steps and at the end.

The checkpoint is written every --save-every steps and at the end, atomically, with the
training state unless --weights-only, so ``--resume CKPT`` continues the same run (same
batches and noise, on CPU bit for bit). Ctrl-C saves and returns 130. The end of a finished
run goes to -o (``args.out``); the periodic and interrupted ones to ``args.progress_out``
(default -o; ``pdmsim.commands.train`` points it beside a file that was already at -o).

Noise levels (unit coordinates, where the workspace spans [-1, 1]): sigma_data is measured on
the training split; sigma_min = 0.002 (1 mm in a 1 m workspace, far under any radius) and
sigma_max = 2 (the workspace's width: noise that hides every trajectory). P_MEAN sits half a
log-unit under ln(sigma_data) as EDM's default does, and P_STD = 1.4 puts 95 % of the draws
within a factor e^2.8 of exp(P_MEAN) (0.013-3.5 for sigma_data = 0.35); at the smaller levels
the denoiser is close to the identity (c_skip -> 1), so they need few samples.
"""
from __future__ import annotations

import dataclasses
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pdmsim.errors import InputError
from pdmsim.fileio import immediate_commits

from .checkpoint import build_model, read_checkpoint, resolve_device, save_checkpoint
from .conditioning import Conditioning
from .data import Batcher, Item, deviation_std, load_training_set, make_batch, sha256, split, to_unit
from .denoiser import Denoiser, ModelConfig
from .score_net import TOKEN_WEIGHT, NetConfig, widen_token_weights

P_STD = 1.4
SIGMA_MIN = 0.002
SIGMA_MAX = 2.0
VAL_DRAWS = 4  # noise draws per held-out instance
# options that --resume takes from the checkpoint, not the command line (they define the run)
RUN_ARGUMENTS = ("seed", "val_fraction", "agents_per_batch", "lr", "warmup", "ema")


def p_mean(sigma_data: float) -> float:
    return math.log(sigma_data) - 0.5


def _positive_int(value, name: str) -> int:
    if value is None or value < 1:
        raise InputError(f"{name}: must be a positive integer, got {value}")
    return int(value)


def _device(name: str) -> torch.device:
    name = resolve_device(name)
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA GPU on this machine; use --device cpu")
    return torch.device(name)


def validation_loss(model: Denoiser, items: list[Item], seed: int, device) -> float | None:
    """Mean ``Denoiser.loss`` over held-out instances, each at VAL_DRAWS fixed noise levels
    (evenly spaced quantiles of the training distribution) with seeded noise, no augmentation."""
    if not items:
        return None
    from scipy.stats import norm

    q = norm.ppf((np.arange(VAL_DRAWS) + 0.5) / VAL_DRAWS)
    sigmas = np.exp(p_mean(model.sigma_data) + P_STD * q)
    gen = torch.Generator().manual_seed(seed)
    was_training = model.training
    model.eval()
    total, weight = 0.0, 0
    with torch.no_grad():
        for it in items:
            x0, cond = make_batch([to_unit(it, it.sample)] * VAL_DRAWS)
            noise = torch.randn(x0.shape, generator=gen)
            sig = torch.as_tensor(sigmas, dtype=torch.float32)
            loss = model.loss(x0.to(device), sig.to(device), noise.to(device), cond.to(device))
            total += float(loss) * it.n_agents
            weight += it.n_agents
    model.train(was_training)
    return total / weight


def train_step(model: Denoiser, opt: torch.optim.Optimizer, x0: torch.Tensor, cond: Conditioning,
               gen: torch.Generator, clip: float = 1.0) -> float:
    """One optimizer step on a batch; returns the batch loss before the step."""
    b = x0.shape[0]
    pm = p_mean(model.sigma_data)
    sigma = torch.exp(pm + P_STD * torch.randn(b, generator=gen, device=gen.device))
    noise = torch.randn(x0.shape, generator=gen, device=gen.device)
    # Half the batch sees clean endpoints (what a projected sampler feeds), half noisy ones.
    keep = (torch.rand(b, generator=gen, device=gen.device) < 0.5)[:, None, None, None]
    ends = torch.zeros_like(noise, dtype=torch.bool)
    ends[:, :, [0, -1]] = True
    noise = torch.where(ends & keep, torch.zeros_like(noise), noise)
    loss = model.loss(x0, sigma, noise, cond)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    opt.step()
    return loss.item()


def _lr(step: int, peak: float, warmup: int) -> float:
    return peak * min(1.0, (step + 1) / max(warmup, 1))


def ema_decay(step: int, decay: float) -> float:
    """The EMA decay at ``step``: ``decay``, lowered early on ((1 + step) / (10 + step)) so that
    a short run's average is not dominated by the initial weights."""
    return min(decay, (1 + step) / (10 + step))


def _command_line() -> str | None:
    """The command line when this process is ``pdmsim`` (else None: ``arguments`` says it all)."""
    if sys.argv and sys.argv[0].endswith(("pdmsim/__main__.py", "pdmsim")):
        return shlex.join(["pdmsim", *sys.argv[1:]])
    return None


def _widen_train_state(narrow: NetConfig, ts: dict, model: torch.nn.Module) -> None:
    """A run file's online weights and Adam moments for ``model``, which reads every obstacle
    token field, in place: the new input columns get zero weights and zero moments (no history),
    the same widening ``widen_token_weights`` gives the EMA weights."""
    ts["model"] = widen_token_weights(narrow, ts["model"])[1]
    index = [n for n, _ in model.named_parameters()].index(TOKEN_WEIGHT)
    width = ts["model"][TOKEN_WEIGHT].shape[1]
    state = ts["optimizer"].get("state", {}).get(index, {})
    for key in ("exp_avg", "exp_avg_sq"):
        if key in state:
            m = state[key]
            state[key] = torch.cat([m, m.new_zeros(m.shape[0], width - m.shape[1])], dim=1)


def _load_moments(opt: torch.optim.Optimizer, state: dict, path) -> None:
    """The optimizer's state from another run, refused in one line unless every moment fits
    its parameter (a run of another network shape)."""
    params = [p for g in opt.param_groups for p in g["params"]]
    saved = state.get("state", {})
    for i, p in enumerate(params):
        m = saved.get(i, {}).get("exp_avg")
        if m is not None and tuple(m.shape) != tuple(p.shape):
            raise InputError(f"{path}: --init-optimizer: its optimizer state does not fit this network "
                             f"(parameter {i}: {tuple(m.shape)} against {tuple(p.shape)})")
    try:
        opt.load_state_dict(state)
    except (ValueError, KeyError) as err:
        raise InputError(f"{path}: --init-optimizer: unreadable optimizer state ({err})") from None


def run_train(args) -> int:
    """The ``pdmsim train`` command; 0 when done, 130 when interrupted (state saved)."""
    steps = _positive_int(args.steps, "--steps")
    _positive_int(args.agents_per_batch, "--agents-per-batch")
    _positive_int(args.eval_every, "--eval-every")
    _positive_int(args.save_every, "--save-every")
    if args.minutes is not None and not args.minutes > 0:
        raise InputError(f"--minutes: must be positive, got {args.minutes}")
    if not 0 <= args.ema < 1:
        raise InputError(f"--ema: must be in [0, 1), got {args.ema}")
    if args.threads is not None:
        torch.set_num_threads(_positive_int(args.threads, "--threads"))
    device = _device(args.device)
    args.device = device.type  # "auto" resolved: the run file records where it trained
    out = Path(args.out)
    # periodic and interrupted checkpoints (the command puts them beside an existing -o)
    progress_out = Path(getattr(args, "progress_out", None) or out)

    if args.resume and args.init:
        raise InputError("--init: a resumed run keeps its own start; give --resume or --init, not both")
    resume = read_checkpoint(args.resume) if args.resume else None
    init = read_checkpoint(args.init) if args.init else None
    if args.init_optimizer and init is None:
        raise InputError("--init-optimizer: give the run file to start from with --init")
    if args.init_optimizer and "train_state" not in init:
        raise InputError(f"{args.init}: --init-optimizer: holds no training state (written with --weights-only)")
    if resume is not None and "train_state" not in resume:
        raise InputError(f"{args.resume}: holds no training state (written with --weights-only)")
    if resume is not None:
        config = resume["config"]
        # the run is defined by its first invocation: these come from the checkpoint
        saved = resume["meta"].get("arguments", {})
        for key in RUN_ARGUMENTS:
            if key in saved:
                setattr(args, key, saved[key])
        if saved.get("device", args.device) != args.device:
            raise InputError(f"{args.resume}: --device: the run was trained on {saved['device']}; "
                             "resume it there (its random streams are the device's)")
    elif init is not None:
        # sigma_data too: the preconditioning the weights were trained with; a start that read
        # fewer obstacle token fields gets zero weights for the others (same outputs)
        narrow = init["config"].net
        net, init["state_dict"] = widen_token_weights(narrow, init["state_dict"])
        config = dataclasses.replace(init["config"], net=net)
    else:
        try:
            channels = tuple(int(c) for c in args.channels.split(","))
        except ValueError:
            raise InputError(f"--channels: expected three integers like 64,96,128, got {args.channels!r}") from None
        if len(channels) != 3 or min(channels) < 8 or any(c % 8 for c in channels):
            raise InputError(f"--channels: three multiples of 8, got {args.channels!r}")
        if args.horizon < 4 or args.horizon % 4:
            raise InputError(f"--horizon: a multiple of 4, got {args.horizon}")
        config = None

    horizon = config.horizon if config else args.horizon
    items, records = load_training_set(args.data, horizon)
    if resume is not None and [r["sha256"] for r in resume["meta"].get("datasets", [])] != [r["sha256"] for r in records]:
        raise InputError(f"{args.resume}: was trained on other datasets; resume with the same DATA files in the same order")
    train_items, val_items = split(items, args.val_fraction, args.seed)
    if config is None:
        config = ModelConfig(horizon=horizon, sigma_data=round(deviation_std(train_items), 4),
                             sigma_min=SIGMA_MIN, sigma_max=SIGMA_MAX,
                             net=NetConfig(channels=channels))

    torch.manual_seed(args.seed)
    model = Denoiser(config).to(device)
    ema = Denoiser(config).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator(device=device).manual_seed(args.seed)
    step, elapsed_before, history = 0, 0.0, []
    if resume is not None:
        ts = resume["train_state"]
        model.load_state_dict(build_model(args.resume, config, ts["model"]).state_dict())
        ema.load_state_dict(build_model(args.resume, config, resume["state_dict"]).state_dict())
        opt.load_state_dict(ts["optimizer"])
        rng.bit_generator.state = json.loads(ts["numpy_rng"])
        gen.set_state(ts["torch_rng"])
        step, elapsed_before, history = int(ts["step"]), float(ts["elapsed_s"]), json.loads(ts["history"])
    else:
        if init is not None:
            model.load_state_dict(build_model(args.init, config, init["state_dict"]).state_dict())
        ema.load_state_dict(model.state_dict())
        if args.init_optimizer:
            ts = init["train_state"]
            if config.net.token_dim > narrow.token_dim:
                _widen_train_state(narrow, ts, model)
            model.load_state_dict(build_model(args.init, config, ts["model"]).state_dict())
            _load_moments(opt, ts["optimizer"], args.init)
    ema.eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    # every invocation that wrote this run: the first trained it, later ones resumed it
    commands = []
    if resume is not None:
        commands = list(resume["meta"].get("commands") or [resume["meta"].get("command")])
    commands.append(_command_line())
    # where a fine-tuned run's weights came from (kept by resumed runs in their meta)
    start = resume["meta"].get("init") if resume is not None else None
    if init is not None:
        start = {"path": str(args.init), "sha256": sha256(args.init), "steps": init["meta"].get("steps"),
                 "datasets": init["meta"].get("datasets", []), "commands": init["meta"].get("commands"),
                 "optimizer": bool(args.init_optimizer), "init": init["meta"].get("init")}
    batcher = Batcher(train_items, args.agents_per_batch, rng)
    n_params = sum(p.numel() for p in model.parameters())

    def meta(train_loss, val_loss) -> dict:
        return {"datasets": records, "command": commands[0], "commands": commands,
                "arguments": {k: v for k, v in vars(args).items() if isinstance(v, (str, int, float, bool, list, type(None)))},
                "steps": step,
                "train_instances": len(train_items), "val_instances": len(val_items),
                "train_loss": train_loss, "val_loss": val_loss, "time_s": round(elapsed(), 1),
                "parameters": n_params, "seed": args.seed, "device": str(device),
                "threads": torch.get_num_threads(), "agents_per_batch": args.agents_per_batch,
                "lr": args.lr, "ema": args.ema, "p_mean": p_mean(config.sigma_data), "p_std": P_STD,
                "history": history, "init": start}

    def save(train_loss, val_loss, path: Path) -> None:
        state = None
        if not args.weights_only:
            state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                     "numpy_rng": json.dumps(rng.bit_generator.state), "torch_rng": gen.get_state(),
                     "elapsed_s": elapsed(), "history": json.dumps(history)}
        with immediate_commits():  # a resume point: it must land now, not when the command ends
            save_checkpoint(path, ema.state_dict(), config, meta(train_loss, val_loss), state)

    t0 = time.perf_counter()
    elapsed = lambda: elapsed_before + time.perf_counter() - t0  # noqa: E731
    budget_s = None if args.minutes is None else 60.0 * args.minutes
    from tqdm import tqdm

    bar = tqdm(total=steps, initial=step, unit="step", disable=args.no_progress, dynamic_ncols=True)
    running, val_loss, interrupted = None, None, False
    if resume is not None:  # a resumed run with nothing left to do re-writes these
        running, val_loss = resume["meta"].get("train_loss"), resume["meta"].get("val_loss")
    model.train()
    try:
        while step < steps and (budget_s is None or elapsed() < budget_s):
            for g in opt.param_groups:
                g["lr"] = _lr(step, args.lr, args.warmup)
            x0, cond = batcher.next()
            loss = train_step(model, opt, x0.to(device), cond.to(device), gen)
            decay = ema_decay(step, args.ema)
            with torch.no_grad():
                for pe, pm in zip(ema.parameters(), model.parameters()):
                    pe.lerp_(pm, 1 - decay)
            step += 1
            running = loss if running is None else 0.98 * running + 0.02 * loss
            bar.update(1)
            bar.set_postfix(loss=f"{running:.4f}", val="-" if val_loss is None else f"{val_loss:.4f}",
                            refresh=False)
            if step % args.eval_every == 0:
                val_loss = validation_loss(ema, val_items, args.seed, device)
                history.append({"step": step, "time_s": round(elapsed(), 1), "train_loss": running,
                                "val_loss": val_loss})
                tqdm.write(f"step {step}: train loss {running:.4f}  held-out loss (EMA) "
                           f"{'-' if val_loss is None else f'{val_loss:.4f}'}", file=sys.stderr)
            if step % args.save_every == 0:
                save(running, val_loss, progress_out)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    if not history or history[-1]["step"] != step:
        val_loss = validation_loss(ema, val_items, args.seed, device)
        history.append({"step": step, "time_s": round(elapsed(), 1), "train_loss": running,
                        "val_loss": val_loss})
    written = progress_out if interrupted else out
    save(running, val_loss, written)
    if not interrupted and progress_out != out and progress_out.exists():
        progress_out.unlink()  # this run's resume point, superseded by -o
    print(json.dumps({"checkpoint": str(written), "steps": step, "time_s": round(elapsed(), 1),
                      "train_loss": running, "val_loss": val_loss, "parameters": n_params,
                      "train_instances": len(train_items), "val_instances": len(val_items),
                      "sigma_data": config.sigma_data, "interrupted": interrupted}))
    return 130 if interrupted else 0
