"""``pdmsim train``: train the score network on datasets (``planners.diffusion.train``)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pdmsim.errors import InputError

from . import common

NAME = "train"
HELP = "train the score network on datasets"
SAVES_PROGRESS = True  # an interrupted run saves its checkpoint (never over an existing -o)
MAX_CHANNELS = 1024  # U-Net width per level: 3 x 1024 is about 70 M parameters
MAX_HORIZON = 4096
MAX_AGENTS_PER_BATCH = 65_536
MAX_STEPS = 10**9


def channels(text: str) -> tuple[int, int, int]:
    """An argparse type: three multiples of 8, each at most MAX_CHANNELS."""
    try:
        c = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three integers like 64,96,128, got {text!r}") from None
    if len(c) != 3 or any(v < 8 or v % 8 or v > MAX_CHANNELS for v in c):
        raise argparse.ArgumentTypeError(f"three multiples of 8 from 8 to {MAX_CHANNELS}, got {text!r}")
    return c


def add_arguments(p) -> None:
    steps = common.int_in(1, MAX_STEPS, "steps")
    p.description = (
        "Train the score network on the files of pdmsim dataset and write the checkpoint to -o when "
        "the run reaches --steps or --minutes. The periodic checkpoints (--save-every) and the "
        "one an interrupted run (Ctrl-C, SIGTERM: exit 130 / 143) saves go to -o only when no "
        "file was there when the run started, else beside it as NAME.partial.pt; --resume "
        "continues from either, and the command says where it is.")
    p.add_argument("data", nargs="+", metavar="DATA", help="dataset files (.npz, from pdmsim dataset)")
    p.add_argument("-o", "--out", required=True, metavar="CKPT",
                   help="checkpoint to write (required; its folder must exist)")
    p.add_argument("--steps", type=steps, default=5000, metavar="N",
                   help="optimizer steps (default: 5000)")
    p.add_argument("--minutes", type=common.float_in(0.0, 1e6, "minutes", open_lo=True), default=None,
                   metavar="MIN", help="also stop after this many minutes of wall time (default: no limit)")
    p.add_argument("--agents-per-batch", type=common.int_in(1, MAX_AGENTS_PER_BATCH, "agents per batch"),
                   default=128, help="agent trajectories per batch (batch size = this // N; default: 128)")
    p.add_argument("--lr", type=common.float_in(0.0, 1.0, "lr"), default=1e-3,
                   help="AdamW learning rate after the warm-up, in [0, 1] (default: 1e-3)")
    p.add_argument("--warmup", type=common.int_in(0, MAX_STEPS, "warmup"), default=200,
                   help="learning-rate warm-up steps (default: 200)")
    p.add_argument("--ema", type=common.float_in(0.0, 1.0, "ema"), default=0.999,
                   help="EMA decay of the shipped weights, in [0, 1) (default: 0.999)")
    p.add_argument("--horizon", type=common.int_in(4, MAX_HORIZON, "horizon"), default=64,
                   help="training horizon H, a multiple of 4 (default: 64)")
    p.add_argument("--channels", type=channels, default=(64, 96, 128),
                   help=f"U-Net widths of the three levels, multiples of 8 up to {MAX_CHANNELS} "
                        "(default: 64,96,128)")
    p.add_argument("--val-fraction", type=common.float_in(0.0, 0.9, "val fraction"), default=0.05,
                   help="share of instances held out for the validation loss (default: 0.05)")
    p.add_argument("--eval-every", type=steps, default=500,
                   help="steps between held-out evaluations (default: 500)")
    p.add_argument("--save-every", type=steps, default=500,
                   help="steps between resumable checkpoints (default: 500)")
    p.add_argument("--seed", type=common.seed, default=0,
                   help="seed of the split, the batches, the noise and the weights (default: 0)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="where to train (default: auto, a CUDA GPU when torch sees one, else the CPU)")
    p.add_argument("--threads", type=common.int_in(1, 1024, "threads"), default=1, metavar="T",
                   help="torch CPU threads (default: 1, the fastest setting measured on small "
                        "CPU machines; docs/diffusion-model.md)")
    p.add_argument("--resume", default=None, metavar="CKPT",
                   help="continue from this checkpoint's training state (with its seed, split, batch, "
                        "lr, warm-up, EMA and device; DATA must be the same files)")
    p.add_argument("--init", default=None, metavar="CKPT",
                   help="start a new run from this checkpoint's weights and model config (fine-tuning: "
                        "a fresh optimizer, warm-up and split; --horizon and --channels are the checkpoint's)")
    p.add_argument("--init-optimizer", action="store_true",
                   help="with --init of a run file (one with training state): also start from its online "
                        "weights and optimizer moments, so a fine-tune on new data goes on where that run's "
                        "optimizer was (the EMA starts from the file's EMA weights)")
    p.add_argument("--weights-only", action="store_true",
                   help="write no training state (a smaller file that cannot be resumed); with --resume "
                        "and --steps at or below its step, this only re-writes the checkpoint without "
                        "its training state")
    common.progress_option(p)
    common.examples(p, "pdmsim dataset obstacle-dense:4 --count 20 --seed 1 -o od4.npz",
                    "pdmsim train od4.npz -o my.pt --steps 50   # a first try: minutes on a CPU",
                    "pdmsim train od4.npz -o my2.pt --steps 100 --resume my.pt",
                    "pdmsim generate obstacle-dense --seed 3 -o scenario.json",
                    "pdmsim plan scenario.json --method pdm --checkpoint my2.pt -o plan.json")


def progress_path(out: Path) -> Path:
    """Where a run's periodic and interrupted checkpoints go: ``out`` when no file is there,
    else the first free ``NAME.partial.pt``, ``NAME.partial.1.pt``, ... beside it."""
    if not out.exists():
        return out
    for k in range(1000):
        p = out.with_name(f"{out.stem}.partial{'' if k == 0 else f'.{k}'}{out.suffix or '.pt'}")
        if not p.exists():
            return p
    raise InputError(f"-o: {out}: no free name beside it for the partial checkpoint")


def run(a) -> int:
    from pdmsim.fileio import check_input_file, check_output_path
    from pdmsim.progress import active

    check_output_path(a.out)
    for flag, path in (("--resume", a.resume), ("--init", a.init)):
        if path is not None:
            check_input_file(path, flag)
    for path in a.data:  # a FIFO would block the loader; a missing file it reports itself
        if Path(path).exists():
            check_input_file(path, "DATA")
    a.channels = ",".join(str(c) for c in a.channels)  # as the training run records it
    a.no_progress = not active(not a.no_progress)
    a.progress_out = str(progress_path(Path(a.out)))

    from planners.diffusion.train import run_train

    code = run_train(a)
    if code == 0:
        print(f"pdmsim train: wrote {a.out} (the summary above on stdout; plan with --checkpoint "
              f"{a.out}" + ("" if a.weights_only else f", go on with --resume {a.out}") + ")",
              file=sys.stderr)
    else:
        where = a.progress_out
        print(f"pdmsim train: interrupted: the checkpoint so far is in {where}"
              + ("" if where == a.out else f"; {a.out} not touched")
              + f" (continue with --resume {where})", file=sys.stderr)
    return code
