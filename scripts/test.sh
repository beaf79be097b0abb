#!/usr/bin/env bash
# Set up .venv, run ruff and the whole test suite. `--quick` leaves out the tests marked slow
# (training, closed loop, drive server, DDP); other arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
.venv/bin/ruff check .
args=()
for a in "$@"; do
  if [ "$a" = --quick ]; then args+=(-m "not slow"); else args+=("$a"); fi
done
.venv/bin/python -m pytest -q ${args[@]+"${args[@]}"}
