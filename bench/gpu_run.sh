#!/usr/bin/env bash
# The GPU measurements (docs/scaling.md, "The GPU run") in one script: run it when a GPU machine is lent (an H100 + 16 cores,
# ~15 minutes of device time per task in all, 10 minutes per command), dry-run it on the CPU
# first so it is known to work:
#
#   bench/gpu_run.sh --dry-run [OUT]     # CPU, tiny sizes, bf16 forced on: 612 s at load ~15 on 2 cores
#   bench/gpu_run.sh [OUT]               # the GPU run (~9 minutes; FIT_BUDGET_S to change)
#
# A bare GPU machine is enough: no network, no project venv, a Python that already has torch
# (CUDA), numpy, scipy, Pillow and imageio. The script uses that interpreter ($PY, else
# .venv/bin/python when present, else python3), runs the project from this checkout
# (PYTHONPATH), and installs whatever of bench/gpu_wheels.txt the interpreter cannot import
# from bench/wheels/ (pip --no-index; the download command is in bench/gpu_wheels.txt).
# Every run uses the fast path (STILLBOX_FAST_PATH=on: bf16 autocast + channels_last), the
# dry run included, so that the bf16 code path is exercised on the CPU too.
#
# Phases (each prints a table or a line, all into OUT/gpu_run.log):
#   0. machine: nvidia-smi, `stillbox-gen doctor --all-devices`; picks the EGL device whose
#      renderer is NVIDIA's (EGL_DEVICE_ID; Mesa's software device may come first) and stops
#      when there is none (the dry run takes Mesa's)
#   1. generation fps per process on the EGL device: bench/bench_generate.py at 64 / 128 px
#      (render-only and end-to-end, stillbox preset scenes)
#   2. processes per GPU: `stillbox-gen generate --preset stillbox` with 1, 2, 4, 8, 16 workers
#      (all on EGL device 0), frames per wall second of each
#   3. a training step: bench/bench_train.py (fp32 vs bf16 + channels_last, supervised) and
#      bench/bench_precision.py (fp32 vs the fast path for every method: the figures behind
#      trainer/precision.py's policy table for CUDA)
#   4. time to the published error: one `fit --data stream:stillbox:resolution=64` (DepthNet,
#      the default recipe, scenes rendered on the fly, never written) with `--time-budget`
#      FIT_BUDGET_S, validating every FIT_CHUNK steps; the table gives each validation's
#      pose-scale MAE, Abs Rel, RMSE and d<1.25 and the wall time since fit started (cold:
#      worker start-up and the validation scenes included), and when the MAE first reached
#      4.65 m (DepthNet's published mean error at 64 px); best.pt and last.pt are then scored
#      on HELD held-out scenes (another seed: never streamed) with `stillbox-train eval`.
# Never run by the tests. Environment overrides: PY, WHEELS (default bench/wheels),
# FIT_BUDGET_S, FIT_CHUNK, FIT_WORKERS, FIT_BATCH, TARGET_MAE.
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ -z "${PY:-}" ]]; then
  if [[ -x .venv/bin/python ]]; then PY=.venv/bin/python; else PY=$(command -v python3); fi
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"  # the checkout, installed or not
export STILLBOX_FAST_PATH=on  # fit's "auto" = bf16 autocast + channels_last (trainer/precision.py)
WHEELS=${WHEELS:-bench/wheels}
DRY=0
if [[ "${1:-}" == "--dry-run" ]]; then DRY=1; shift; fi
OUT=${1:-/tmp/stillbox_gpu_run}
mkdir -p "$OUT"
LOG="$OUT/gpu_run.log"
: > "$LOG"
TARGET_MAE=${TARGET_MAE:-4.65}

if (( DRY )); then  # CPU, tiny: proves every phase runs, measures nothing worth reporting
  DEVICE=cpu; GEN_RES=(64); GEN_SCENES=2; GEN_FRAMES=3; GEN_REPEAT=1
  SCALE_SCENES=4; SCALE_WORKERS=(1 2); TRAIN_SCENES=10; TRAIN_STEPS=2; TRAIN_ARGS=(--batch-size 4 --threads 1)
  PREC_ARGS=(--rows supervised:64 --rounds 1 --steps 1 --batch-size 2 --threads 1)
  HELD=2; VAL_SCENES=2; FIT_CHUNK=${FIT_CHUNK:-3}; FIT_BUDGET_S=${FIT_BUDGET_S:-20}
  FIT_WORKERS=${FIT_WORKERS:-1}; FIT_BATCH=${FIT_BATCH:-4}
else
  DEVICE=cuda; GEN_RES=(64 128); GEN_SCENES=12; GEN_FRAMES=10; GEN_REPEAT=2
  SCALE_SCENES=160; SCALE_WORKERS=(1 2 4 8 16); TRAIN_SCENES=60; TRAIN_STEPS=20; TRAIN_ARGS=()
  PREC_ARGS=(--rounds 3 --steps 10 --batch-size 32 --threads 0)
  HELD=100; VAL_SCENES=16; FIT_CHUNK=${FIT_CHUNK:-1500}; FIT_BUDGET_S=${FIT_BUDGET_S:-330}
  FIT_WORKERS=${FIT_WORKERS:-14}; FIT_BATCH=${FIT_BATCH:-32}
fi

T_START=$(date +%s)
say() { echo "$@" | tee -a "$LOG"; }
phase() { say "$* [t=$(( $(date +%s) - T_START )) s]"; }
run() { say "\$ $*"; "$@" 2>&1 | tee -a "$LOG"; }

phase "## 0. machine ($(date -u +%FT%TZ), dry_run=$DRY, python $PY)"
# distribution name = import name, for the lines of bench/gpu_wheels.txt
declare -A IMPORT=([simplejpeg]=simplejpeg [OpenEXR]=OpenEXR [tqdm]=tqdm
                   [matplotlib]=matplotlib [trimesh]=trimesh [PyOpenGL]=OpenGL)
missing=()
while read -r req; do
  name=${req%%[=<>]*}
  "$PY" -c "import ${IMPORT[$name]:-$name}" 2> /dev/null || missing+=("$req")
done < <(grep -v '^\s*\(#\|$\)' bench/gpu_wheels.txt)
if (( ${#missing[@]} )); then
  if [[ ! -d "$WHEELS" ]]; then
    say "missing ${missing[*]} and no $WHEELS folder: download it first (bench/gpu_wheels.txt)"
    exit 1
  fi
  # --no-index: only the wheels brought along; a PEP 668 Python takes them as --user
  run "$PY" -m pip install -q --no-index --find-links "$WHEELS" "${missing[@]}" ||
    run "$PY" -m pip install -q --user --break-system-packages --no-index \
      --find-links "$WHEELS" "${missing[@]}"
else
  say "every package of bench/gpu_wheels.txt imports already"
fi
"$PY" -c "import torch, numpy, scipy, PIL, imageio; print('torch', torch.__version__, 'cuda',
torch.version.cuda, 'available', torch.cuda.is_available())" | tee -a "$LOG"
if command -v nvidia-smi > /dev/null; then run nvidia-smi -L; else say "no nvidia-smi"; fi
# Which EGL device is the NVIDIA GPU: doctor renders a test frame on each and names its GL
# renderer ("EGL: 2 device(s), device 1 renders on NVIDIA H100 ...").
"$PY" -m stillbox_gen doctor --all-devices 2>&1 | tee "$OUT/doctor.txt" >> "$LOG" || true
EGL_DEV=$(sed -n 's/.*EGL: [0-9?]* device(s), device \([0-9]*\) renders on .*NVIDIA.*/\1/p' \
  "$OUT/doctor.txt" | head -1)
if [[ -n "$EGL_DEV" ]]; then
  export EGL_DEVICE_ID=$EGL_DEV
  say "EGL device $EGL_DEV is the NVIDIA GPU (EGL_DEVICE_ID=$EGL_DEV)"
elif (( DRY )); then
  export EGL_DEVICE_ID=0
  say "no NVIDIA EGL device (dry run): EGL device 0 ($(grep -o 'device 0 renders on [^:]*' \
    "$OUT/doctor.txt" | head -1))"
else
  say "no EGL device renders on an NVIDIA GPU (see $OUT/doctor.txt): install the driver's EGL"
  say "(libnvidia-egl / the NVIDIA EGL vendor file in /usr/share/glvnd/egl_vendor.d)"
  exit 1
fi

phase "## 1. generation fps per process (stillbox preset scenes, EGL device 0)"
ENC=(pillow)
if "$PY" -c "import simplejpeg" 2> /dev/null; then ENC=(pillow simplejpeg); fi
run "$PY" bench/bench_generate.py --resolutions "${GEN_RES[@]}" --scenes "$GEN_SCENES" \
  --frames "$GEN_FRAMES" --repeat "$GEN_REPEAT" --jpeg-encoder "${ENC[@]}"

phase "## 2. processes per GPU: stillbox preset, 64 px, $SCALE_SCENES scenes"
say "| workers | frames / wall s |"
say "|---:|---:|"
for w in "${SCALE_WORKERS[@]}"; do
  rm -rf "$OUT/gen_w$w"
  line=$("$PY" -m stillbox_gen generate --preset stillbox --scenes "$SCALE_SCENES" \
    --frames "$GEN_FRAMES" --scenes-per-shard 4 --set output.split_fractions=1,0,0 \
    --workers "$w" --out "$OUT/gen_w$w" --quiet | tail -1)
  fps=$(sed -n 's/.*(\([0-9.]*\) frames\/s).*/\1/p' <<< "$line")
  say "| $w | $fps |"
  rm -rf "$OUT/gen_w$w"
done

phase "## 3. training step (bench_train: fp32 vs bf16 + channels_last, device $DEVICE)"
run "$PY" bench/bench_train.py --out "$OUT/bench_train" --scenes "$TRAIN_SCENES" \
  --steps "$TRAIN_STEPS" --device "$DEVICE" "${TRAIN_ARGS[@]}"
phase "## 3b. fp32 vs the fast path per method (bench_precision, device $DEVICE)"
run "$PY" bench/bench_precision.py --device "$DEVICE" --json "$OUT/bench_precision.json" \
  "${PREC_ARGS[@]}"

phase "## 4. one budgeted fit (default recipe) streaming stillbox scenes, to pose-scale MAE <= $TARGET_MAE m"
HELD_DIR="$OUT/heldout"
if [[ ! -f "$HELD_DIR/dataset.json" ]]; then
  # another seed: none of these scenes is ever streamed; all in the "train" list of this set
  run "$PY" -m stillbox_gen generate --preset stillbox --scenes "$HELD" --seed 987654 \
    --set output.split_fractions=1,0,0 --out "$HELD_DIR" --quiet
fi
RUN_DIR="$OUT/fit"
rm -rf "$RUN_DIR"
SPEC="stream:stillbox:resolution=64,val_scenes=$VAL_SCENES"
# One run whose LR schedule (the default recipe's warm-up + cosine) is fitted to the wall-clock
# budget: resuming in chunks of --max-steps would restart the cosine at every chunk. The time
# to the target is read from the run's own validations (the stream's val scenes, every
# FIT_CHUNK steps, wall time in metrics.csv); best.pt and last.pt are then scored on the
# held-out scenes.
T0=$(date +%s.%N)
run "$PY" -m trainer fit --data "$SPEC" --out "$RUN_DIR" \
  --time-budget "$("$PY" -c "print($FIT_BUDGET_S / 60)")" \
  --batch-size "$FIT_BATCH" --workers "$FIT_WORKERS" --device "$DEVICE" \
  --val-every "$FIT_CHUNK" --ckpt-every "$FIT_CHUNK" --image-every 0 --progress-every 30
say "| step | wall s since fit started | val MAE (m, pose scale) | val Abs Rel | val RMSE (m) | val d<1.25 |"
say "|---:|---:|---:|---:|---:|---:|"
"$PY" - "$RUN_DIR/metrics.csv" "$T0" "$TARGET_MAE" <<'PYEOF' | tee -a "$LOG"
import csv, sys
rows, t0, target = {}, float(sys.argv[2]), float(sys.argv[3])
for r in csv.DictReader(open(sys.argv[1])):
    if r["tag"].startswith("val/"):
        rows.setdefault(int(r["step"]), {"t": float(r["wall_time"]) - t0})[r["tag"][4:]] = float(r["value"])
hit = None
for step, v in sorted(rows.items()):
    print(f"| {step} | {v['t']:.0f} | {v['mae']:.3f} | {v['abs_rel']:.3f} | {v['rmse']:.2f} | {v['a1']:.3f} |")
    if hit is None and v["mae"] <= target:
        hit = (step, v["t"])
print(f"val MAE <= {target} m: " + (f"first at step {hit[0]}, {hit[1]:.0f} s after fit started"
                                   if hit else "not reached within the budget"))
PYEOF
for ck in best last; do
  "$PY" -m trainer eval --checkpoint "$RUN_DIR/$ck.pt" --data "$HELD_DIR/64" --split train \
    --device "$DEVICE" --json "$OUT/eval_$ck.json" >> "$LOG" 2>&1
  say "held-out $ck.pt (pose scale): $("$PY" -c "import json,sys; r=json.load(open(sys.argv[1]))['pose_scale']
print('MAE %.3f m, Abs Rel %.3f, RMSE %.2f m, d<1.25 %.3f' % (r['mae'], r['abs_rel'], r['rmse'], r['a1']))" "$OUT/eval_$ck.json")"
done
say "whole script: $(( $(date +%s) - T_START )) s; log: $LOG"
