#!/usr/bin/env bash
# LeRobot reads our export: makes a virtual environment with lerobot 0.4.4 and its pinned torch
# (apart from the project's, whose torch, diffusers and huggingface-hub are newer than
# lerobot allows), exports a peg dataset as a LeRobotDataset v3.0 folder, loads it with
# lerobot.datasets.lerobot_dataset.LeRobotDataset from the folder (no hub access) and compares
# every frame with the HDF5 file (check_lerobot.py).
#
#   benchmarks/interop/run_lerobot_check.sh [DATASET.h5 [EXPORT_DIR [RESULTS.json]]]
#
# Environment: PYTHON (the project's interpreter, default python), LEROBOT_VENV (where the
# lerobot environment lives or is made, default outputs/lerobot-venv: a few GB of downloads
# the first time). Without DATASET.h5 on disk it collects 3 peg demonstrations into it first.
set -euo pipefail
cd "$(dirname "$0")/../.."

PYTHON=${PYTHON:-python}
VENV=${LEROBOT_VENV:-outputs/lerobot-venv}
H5=${1:-outputs/data/peg_interop.h5}
EXPORT=${2:-outputs/lerobot/peg_interop}
RESULTS=${3:-benchmarks/interop/lerobot_check_peg.json}

if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  # lerobot 0.4.4 pins torch < 2.11, torchvision < 0.26, diffusers < 0.36,
  # huggingface-hub < 0.36, opencv-python-headless < 4.13; h5py reads our file.
  "$VENV/bin/python" -m pip install -q "lerobot==0.4.4" "torch==2.10.0" h5py
fi

if [ ! -f "$H5" ]; then
  "$PYTHON" -m dipcom_drake.collect --task peg --episodes 3 --out "$H5"
fi
"$PYTHON" -m dipcom_drake.dataset export --format lerobot "$H5" "$EXPORT" --overwrite
export HF_HUB_OFFLINE=1
# Decoded with PyAV (through torchvision), which needs nothing from the machine ...
"$VENV/bin/python" benchmarks/interop/check_lerobot.py "$H5" "$EXPORT" --video-backend pyav \
  --out "$RESULTS"
# ... and with torchcodec, LeRobot's default decoder, where FFmpeg's shared libraries are
# installed (Debian: libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4
# libavdevice59 libavfilter8).
if "$VENV/bin/python" -c "import torchcodec.decoders" >/dev/null 2>&1; then
  "$VENV/bin/python" benchmarks/interop/check_lerobot.py "$H5" "$EXPORT" \
    --video-backend torchcodec --out "${RESULTS%.json}_torchcodec.json"
else
  echo "torchcodec cannot load FFmpeg here: checked with pyav only"
fi
