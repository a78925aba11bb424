#!/usr/bin/env bash
# Create ./.venv (if missing) and install the project with its dev extras.
#
# torch is installed first, pinned (torch==2.13.0), so that stable-baselines3 does not pull
# another build. Which build you get depends on the index pip installs it from:
#
#   TORCH_INDEX_URL   index to install torch from, e.g. the CPU-only build (about 200 MB):
#                       TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu scripts/bootstrap.sh
#                     or a CUDA build (several GB): https://download.pytorch.org/whl/cu126
#                     Unset (default): pip's own configuration (PIP_INDEX_URL, pip.conf), which on
#                     PyPI gives the CUDA build on Linux x86_64 and the CPU build elsewhere.
#   PYTHON            interpreter for the venv (default: python3)
#
# The script prints which index torch comes from.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
if [ -n "${TORCH_INDEX_URL:-}" ]; then
    echo "bootstrap: installing torch==2.13.0 from TORCH_INDEX_URL=${TORCH_INDEX_URL}"
    .venv/bin/python -m pip install -q --index-url "${TORCH_INDEX_URL}" "torch==2.13.0"
else
    configured=${PIP_INDEX_URL:-$(.venv/bin/python -m pip config get global.index-url 2>/dev/null \
        || echo "PyPI, pip's default")}
    echo "bootstrap: installing torch==2.13.0 from pip's configured index (${configured})"
    echo "bootstrap: set TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu for the CPU-only build"
    .venv/bin/python -m pip install -q "torch==2.13.0"
fi
.venv/bin/python -m pip install -q -e ".[dev]"
.venv/bin/python -c "import torch; print('bootstrap: torch', torch.__version__, '(CUDA' if torch.version.cuda else '(CPU', 'build)')"
