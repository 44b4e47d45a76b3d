#!/bin/bash
# How assets/checkpoints/pdm-default.pt is made: the exact commands (figures: docs/diffusion-model.md).
#
# 1. Data: pdmsim.dataset/1 files in $DATA (default data/train, ignored by git), built with
#    `pdmsim dataset ... --workers 1 -o $DATA/NAME.npz --summary $DATA/NAME.json` (figures: docs/dataset.md).
#    The current fine-tuning set (22 Dec; od4 and nc4 with the code of e65ebc6, whose smoothing
#    did not yet shorten: `git archive e65ebc6` to rebuild them bit for bit):
#      od4:  obstacle-dense:4   --count 800 --seed 3001
#      nc4:  narrow-corridor:4  --count 42  --seed 3002
#      wd4:  wide:4             --count 449 --seed 3104 --time-limit 20
#    Boxes and moving cylinders (pdmsim.dataset/2 files; rates in docs/dataset.md, about
#    75 min for the three on one loaded core):
#      wh6:  warehouse:6        --count 300 --seed 3201
#      rm4:  rooms:4            --count 200 --seed 3202
#      cx6:  crossing:6         --count 120 --seed 3203
#    The second 22 Dec fine-tune (the resumable run in assets/checkpoints/pdm-train-state.pt)
#    added, built with the code of a1b7316 (boxes and movers with 10af721), each build cut by
#    wall time on a loaded core (--count here is the number it had attempted):
#      nc2b: narrow-corridor:2  --count 292 --seed 4001   nc4b: narrow-corridor:4 --count 95 --seed 4002
#      cs8:  circle-swap:8      --count 22  --seed 4003   cs8b: circle-swap:8     --count 268 --seed 4013
#      ad16: agent-dense:16     --count 11  --seed 4004   ad16b: agent-dense:16   --count 116 --seed 4014
#      od8:  obstacle-dense:8   --count 42  --seed 4005
#    and the first 153, 163 and 54 instances of wh6, rm4 and cx6 (their seeds below).
#    `scripts/train_default.sh --data` builds all of them (about 5 h on one core shared with other
#    jobs; wh6 rm4 cx6 nc2b nc4b cs8 cs8b ad16 ad16b od8 took 19 min on an otherwise idle core).
#    The set of the run before (18 Dec), in this order: od4 obstacle-dense:4 2200 / 2001,
#    nc2 narrow-corridor:2 700 / 2002, nc4 narrow-corridor:4 400 / 2003, od8 obstacle-dense:8
#    300 / 2004, cs8 circle-swap:8 160 / 2005, ad16 agent-dense:16 150 / 2006, cs16
#    circle-swap:16 50 / 2007, ad32 agent-dense:32 40 / 2008, ad64 agent-dense:64 12 / 2009
#    (count / seed); the checkpoint's meta (and meta.init) list every file with its sha256.
# 2. Train (resumable run file in $RUN; rerun with RESUME=1 to continue after a stop, on the
#    same DATA files). INIT=CKPT starts from that checkpoint's weights (--init; a checkpoint that
#    read 3 obstacle-token fields gets zero weights for the others). The 22 Dec run:
#    INIT=<the 18 Dec file: git show e65ebc6:assets/checkpoints/pdm-default.pt> SEED=2 MINUTES=72.
#    The second 22 Dec run continued that run's optimizer in three legs (`pdmsim train FILES
#    --init RUN --init-optimizer --lr 5e-4 --warmup 50|0 --threads 1`; each leg's command line is
#    in the run file's meta): od4 nc4 wd4 nc2b, 992 steps (seed 5); + nc4b cs8 ad16 od8, 2697
#    steps (seed 6); + cs8b ad16b wh6 rm4 cx6, 3700 steps (seed 7, the token layout widened to
#    boxes and movers).
# 3. Ship: re-write the run's EMA weights without the training state into assets/.
#
# Usage: scripts/train_default.sh --data                 (build step 1's files)
#        [INIT=CKPT] [MINUTES=M] [SEED=S] [RESUME=1] scripts/train_default.sh [FILE...]
#        (default FILEs: every file step 1 builds, those of them in $DATA)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/train}
RUN=${RUN:-data/ckpt}
MINUTES=${MINUTES:-45}
SEED=${SEED:-0}
INIT_ARGS=(); if [ -n "${INIT:-}" ]; then INIT_ARGS=(--init "$INIT"); fi
PY=${PY:-.venv/bin/python}
PDMSIM=${PDMSIM:-"env OMP_NUM_THREADS=1 nice -n 5 $PY -m pdmsim"}
if [ "${1:-}" = "--data" ]; then
  mkdir -p "$DATA"
  build() { $PDMSIM dataset "$1" --count "$2" --seed "$3" --workers 1 ${4:+--time-limit $4} \
      -o "$DATA/$5.npz" --summary "$DATA/$5.json" --force; }
  build obstacle-dense:4 800 3001 "" od4
  build narrow-corridor:4 42 3002 "" nc4
  build wide:4 449 3104 20 wd4
  build warehouse:6 300 3201 "" wh6
  build rooms:4 200 3202 "" rm4
  build crossing:6 120 3203 "" cx6
  build narrow-corridor:2 292 4001 "" nc2b
  build narrow-corridor:4 95 4002 "" nc4b
  build circle-swap:8 22 4003 "" cs8
  build circle-swap:8 268 4013 "" cs8b
  build agent-dense:16 11 4004 "" ad16
  build agent-dense:16 116 4014 "" ad16b
  build obstacle-dense:8 42 4005 "" od8
  exit 0
fi
if [ $# -gt 0 ]; then FILES=("$@"); else
  FILES=(); for f in od4 nc4 wd4 nc2b nc4b cs8 cs8b ad16 ad16b od8 wh6 rm4 cx6; do [ -f "$DATA/$f.npz" ] && FILES+=("$DATA/$f.npz"); done
fi
mkdir -p "$RUN"
# One thread: on the shared 2-core machine two threads were 10x slower per step under load.
if [ -n "${RESUME:-}" ]; then
  $PDMSIM train "${FILES[@]}" -o "$RUN/default-run.pt" --resume "$RUN/default-run.pt" --steps 100000 \
      --minutes "$MINUTES" --threads 1
else
  $PDMSIM train "${FILES[@]}" -o "$RUN/default-run.pt" "${INIT_ARGS[@]}" --steps 100000 --minutes "$MINUTES" \
      --threads 1 --seed "$SEED" --eval-every 250 --save-every 250
fi
STEPS=$($PY -c "import torch,sys; print(torch.load(sys.argv[1], weights_only=True)['meta']['steps'])" "$RUN/default-run.pt")
$PDMSIM train "${FILES[@]}" -o assets/checkpoints/pdm-default.pt --resume "$RUN/default-run.pt" \
    --steps "$STEPS" --weights-only --threads 1 --no-progress
