#!/bin/bash
# How assets/checkpoints/pdm-default.pt is made: the exact commands (figures: docs/diffusion-model.md).
#
# 1. Data: nine pdmsim.dataset/1 files in $DATA (default data/train, ignored by git), built with
#    `pdmsim dataset` (26 min on one core in all; the generators' robots have amax = 4 vmax), in this order:
#      pdmsim dataset obstacle-dense:4    --count 2200 --seed 2001 --workers 1 -o $DATA/od4.npz  --summary $DATA/od4.json
#      pdmsim dataset narrow-corridor:2   --count 700  --seed 2002 --workers 1 -o $DATA/nc2.npz  --summary $DATA/nc2.json
#      pdmsim dataset narrow-corridor:4   --count 400  --seed 2003 --workers 1 -o $DATA/nc4.npz  --summary $DATA/nc4.json
#      pdmsim dataset obstacle-dense:8    --count 300  --seed 2004 --workers 1 -o $DATA/od8.npz  --summary $DATA/od8.json
#      pdmsim dataset circle-swap:8       --count 160  --seed 2005 --workers 1 -o $DATA/cs8.npz  --summary $DATA/cs8.json
#      pdmsim dataset agent-dense:16      --count 150  --seed 2006 --workers 1 -o $DATA/ad16.npz --summary $DATA/ad16.json
#      pdmsim dataset circle-swap:16      --count 50   --seed 2007 --workers 1 -o $DATA/cs16.npz --summary $DATA/cs16.json
#      pdmsim dataset agent-dense:32      --count 40   --seed 2008 --workers 1 -o $DATA/ad32.npz --summary $DATA/ad32.json
#      pdmsim dataset agent-dense:64      --count 12   --seed 2009 --workers 1 -o $DATA/ad64.npz --summary $DATA/ad64.json
#    The checkpoint's meta lists the files it was trained on, with their sha256 (FILES below).
# 2. Train (resumable run file in $RUN; rerun with --resume $RUN_FILE to continue after a stop).
#    INIT=CKPT starts from that checkpoint's weights (--init): the shipped file is the first
#    shipped model (48 min on velocity-limited data, its provenance in meta.init) trained on
#    for MINUTES=65 more with INIT=<that file> and SEED=1 (the file: git show
#    76c8e79:assets/checkpoints/pdm-default.pt > data/ckpt/pdm-default-v1.pt). Without INIT the run starts from scratch.
# 3. Ship: re-write the run's EMA weights without the training state into assets/.
#
# Usage: [INIT=CKPT] [MINUTES=M] [SEED=S] scripts/train_default.sh [FILE...]
#        (default FILEs: the files of step 1 that exist in $DATA)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/train}
RUN=${RUN:-data/ckpt}
MINUTES=${MINUTES:-45}
SEED=${SEED:-0}
INIT_ARGS=(); if [ -n "${INIT:-}" ]; then INIT_ARGS=(--init "$INIT"); fi
PY=${PY:-.venv/bin/python}
PDMSIM=${PDMSIM:-"env OMP_NUM_THREADS=1 nice -n 5 $PY -m pdmsim"}
if [ $# -gt 0 ]; then FILES=("$@"); else
  FILES=(); for f in od4 nc2 nc4 od8 cs8 ad16 cs16 ad32 ad64; do [ -f "$DATA/$f.npz" ] && FILES+=("$DATA/$f.npz"); done
fi
mkdir -p "$RUN"
# One thread: on the shared 2-core machine two threads were 10x slower per step under load.
$PDMSIM train "${FILES[@]}" -o "$RUN/default-run.pt" "${INIT_ARGS[@]}" --steps 100000 --minutes "$MINUTES" \
    --threads 1 --seed "$SEED" --eval-every 250 --save-every 250
STEPS=$($PY -c "import torch,sys; print(torch.load(sys.argv[1], weights_only=True)['meta']['steps'])" "$RUN/default-run.pt")
$PDMSIM train "${FILES[@]}" -o assets/checkpoints/pdm-default.pt --resume "$RUN/default-run.pt" \
    --steps "$STEPS" --weights-only --threads 1 --no-progress
