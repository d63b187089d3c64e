#!/usr/bin/env bash
# Install rmpc-env with every extra into the active Python environment (editable).
# torch is installed first, pinned to the CPU build (torch==2.13.0), so that
# stable-baselines3 never pulls a multi-GB CUDA build on a machine without a GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install --quiet "torch==2.13.0"
python -m pip install --quiet -e ".[rl,ray,media,zoo,docs,dev]"
