#!/usr/bin/env bash
# One entry point for the two README commands: sets up .venv (idempotent), then runs the job.
#   bash scripts/ucfnet-env.sh repro   # the whole pipeline on the embedded default data (dvc repro)
#   bash scripts/ucfnet-env.sh test    # the test suite
# UCFNET_TORCH_CONSTRAINT=<file> picks another torch pin (default: constraints-cpu.txt, the CPU wheel);
# set it to "none" on a GPU machine to let pip choose a CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT="$PWD"
VENV="$ROOT/.venv"
PYTHON="${PYTHON:-python3}"
CONSTRAINT="${UCFNET_TORCH_CONSTRAINT:-$ROOT/constraints-cpu.txt}"

if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
# shellcheck disable=SC1091
. "$VENV/bin/activate"

STAMP="$VENV/.ucfnet-installed"
WANT="$(cat pyproject.toml "$CONSTRAINT" 2>/dev/null | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  python -m pip install --quiet --upgrade pip
  if [ "$CONSTRAINT" = "none" ]; then
    python -m pip install --quiet -e ".[dev,export]"
  else
    python -m pip install --quiet -c "$CONSTRAINT" -e ".[dev,export]"
  fi
  echo "$WANT" > "$STAMP"
fi

export PREFECT_HOME="${PREFECT_HOME:-$ROOT/.prefect}"
export DVC_NO_ANALYTICS=1
export PYTHONUNBUFFERED=1

case "${1:-}" in
  repro)
    shift
    exec dvc repro "$@"
    ;;
  test)
    shift
    exec python -m pytest "$@"
    ;;
  *)
    echo "usage: bash scripts/ucfnet-env.sh {repro|test} [extra args for dvc repro / pytest]" >&2
    exit 2
    ;;
esac
