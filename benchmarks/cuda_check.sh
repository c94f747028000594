#!/usr/bin/env bash
# The one short, prepared GPU check of issue 8: the sampling benchmark for the paper preset on
# CUDA (target: < 0.15 s per sequence at batch 1, T = 18, CFG 1.5), eager and torch.compile
# with CUDA graphs ('reduce-overhead'), plus the reference comparison on the same card.
#
#   bash benchmarks/cuda_check.sh                 # on a machine with a GPU and PyTorch
#   DEVICE=cpu PRESETS=tiny bash benchmarks/cuda_check.sh   # dry run of the script itself
#
# Needs only torch + numpy + this checkout (PYTHONPATH=., no install), so it runs on a bare
# GPU image. Tables go to ${OUT:-benchmarks/results}/sampling_cuda*.md; the card's name is in
# each table's machine line. Budget: about 5 minutes on an H100 (the reference sampler is the
# slow part); set SECTIONS=sweeps,levers to skip it.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
PY=${PYTHON:-python3}
DEVICE=${DEVICE:-cuda}
PRESETS=${PRESETS:-paper}
SECTIONS=${SECTIONS:-sweeps,reference,levers}
RESULTS=${OUT:-benchmarks/results}
QUICK=()
[ "$PRESETS" = tiny ] && QUICK=(--quick --compile)

"$PY" - <<'EOF' || true
import torch
print("torch", torch.__version__, "cuda", torch.version.cuda, "available", torch.cuda.is_available())
if torch.cuda.is_available():
    print("device", torch.cuda.get_device_name(0))
EOF

# eager fast sampler (+ compile lever with the default mode) and the reference comparison
"$PY" -m benchmarks.sampling --device "$DEVICE" --presets "$PRESETS" --sections "$SECTIONS" \
    --repeats 3 --warmup 2 "${QUICK[@]}" --results-dir "$RESULTS" --name sampling_cuda
# the compile lever again with CUDA graphs (graph capture needs CUDA; skipped on CPU)
if [ "$DEVICE" != cpu ]; then
    "$PY" -m benchmarks.sampling --device "$DEVICE" --presets "$PRESETS" --sections levers \
        --repeats 3 --warmup 2 --compile-mode reduce-overhead --results-dir "$RESULTS" \
        --name sampling_cuda_graphs
fi
