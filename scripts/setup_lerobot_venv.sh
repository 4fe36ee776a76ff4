#!/usr/bin/env bash
# The LeRobot reader's own venv (.venv/lerobot, inside the ignored .venv), for the tests that check `oxe export` with
# LeRobot's LeRobotDataset and LeRobot datasets made by LeRobot's writer. Kept apart from the
# project's venv: lerobot pins torch<2.11 and numpy<2.3, the project's lock does not.
#
# What installs here (measured, docs/lerobot.md): lerobot 0.4.4 (the newest release for Python
# 3.11), without its pins, on torch 2.14.1 + torchvision 0.29.1 (the builds on this machine's
# disk; lerobot's pin would download a CUDA torch of several GB), torchcodec 0.14.0 (LeRobot
# 0.4.4 decodes video through it: torchvision 0.29 has no VideoReader) over Debian's FFmpeg
# libraries, and lerobot-doctor 0.2.0 (an independent checker of LeRobot datasets).
# Beside it, in $VENV/lerobot03 (no venv of its own): lerobot 0.3.3, the last release whose writer
# makes codebase_version v2.1, with datasets 3.6.0 (its upper bound: datasets 4 writes parquet
# feature metadata, "List", that LeRobot 0.3.3 and datasets 3 cannot read back); it runs on this
# venv's python and packages with PYTHONPATH=$VENV/lerobot03 (tests/lerobot_env.py).
#
# Usage: setup_lerobot_venv.sh [PYTHON] [VENV] [v21-writer]; "v21-writer" adds only the 0.3.3
# writer to a venv this script built before.
set -euo pipefail
PYTHON=${1:-python3.11}
VENV=${2:-.venv/lerobot}
MODE=${3:-all}
# uv (the project venv's, beside this venv) installs the 5 GB of torch in under a minute where pip
# takes several; it does not read pip.conf, so the machine's local wheel index (which holds
# torch 2.14.1, torchvision 0.29.1 and their CUDA libraries) is named here when it exists.
UV=${UV:-$(dirname "$VENV")/bin/uv}
LOCAL=()
[ -d /opt/pypi-more/simple ] && LOCAL=(--extra-index-url file:///opt/pypi-more/simple)
PIP=("$UV" pip install --python "$VENV/bin/python" --quiet)

v21_writer() {
  local target="$VENV/lerobot03"
  rm -rf "$target"
  "${PIP[@]}" --no-deps --target "$target" lerobot==0.3.3 datasets==3.6.0
  PYTHONPATH="$target" "$VENV/bin/python" -c "from lerobot.datasets.lerobot_dataset import \
CODEBASE_VERSION as v, LeRobotDataset; import datasets; assert (v, datasets.__version__) == \
('v2.1', '3.6.0'), (v, datasets.__version__)"
  touch "$target/.installed"
}

if [ "$MODE" = v21-writer ]; then
  v21_writer
  exit 0
fi
if ! ldconfig -p | grep -q libavcodec; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get install -y -q libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 \
      libavdevice59 libavfilter8 >/dev/null || { apt-get update -q >/dev/null &&
      apt-get install -y -q libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 \
        libavdevice59 libavfilter8 >/dev/null; }
  else
    echo "setup_lerobot_venv: FFmpeg's shared libraries (libavcodec) are missing; install them" >&2
    exit 1
  fi
fi
rm -rf "$VENV"
"$PYTHON" -m venv "$VENV"
"${PIP[@]}" "${LOCAL[@]}" torch==2.14.1 torchvision==0.29.1
"${PIP[@]}" --no-deps lerobot==0.4.4 'accelerate>=1.10,<2' torchcodec==0.14.0
"${PIP[@]}" 'datasets>=4,<5' 'huggingface-hub>=0.34.2,<0.36' 'av>=15,<16' 'jsonlines>=4,<5' \
  'draccus==0.10.0' 'einops>=0.8,<0.9' 'packaging>=24.2,<26' 'termcolor>=2.4,<4' \
  'opencv-python-headless>=4.9,<4.13' 'gymnasium>=1.1.1,<2' 'deepdiff>=7.0.1,<9' \
  'numpy<2.3' 'setuptools<81' psutil pyyaml safetensors lerobot-doctor==0.2.0
"$VENV/bin/python" -c "from lerobot.datasets.lerobot_dataset import LeRobotDataset; import torchcodec.decoders"
touch "$VENV/.installed"
v21_writer
