#!/usr/bin/env bash
# The README's test command: set up ./.venv, lint, check formatting, run the whole suite (CI runs
# this). `bash scripts/test.sh --fast` runs the fast subset instead (`pytest -m "not slow"` on two
# worker processes: every module covered, the end-to-end jobs left out). Both print the slowest 15
# tests and their wall time on the last line; any other arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
fast=0
args=()
for a in "$@"; do
    if [ "$a" = "--fast" ]; then fast=1; else args+=("$a"); fi
done
bash scripts/bootstrap.sh
export SDL_VIDEODRIVER=${SDL_VIDEODRIVER:-dummy} MPLBACKEND=${MPLBACKEND:-Agg}
.venv/bin/ruff check .
.venv/bin/ruff format --check .
start=$(date +%s)
if [ "$fast" = 1 ]; then
    .venv/bin/python -m pytest -m "not slow" -n 2 --durations=15 ${args[@]+"${args[@]}"}
    label="fast subset"
else
    .venv/bin/python -m pytest --durations=15 ${args[@]+"${args[@]}"}
    label="full suite"
fi
echo "test.sh: $label in $(($(date +%s) - start)) s of wall time on $(nproc) cores"
