#!/usr/bin/env bash
# One entry point for the quick start and CI.
#
#   scripts/dev.sh demo        set up .venv (if needed) and run the main job
#   scripts/dev.sh test        set up .venv (if needed) and run the test suite
#   scripts/dev.sh test-slow   the slow end-to-end runs (marked `slow`)
#   scripts/dev.sh docs        build the HTML docs into site/ (strict: a broken reference fails)
#   scripts/dev.sh setup       only create / update the virtual environment
#
# The project's machines carry a CPU build of torch 2.13.0 on disk; installing it
# explicitly *before* the package keeps pip from resolving `torch>=2.1` to a
# multi-GB CUDA wheel.  Elsewhere, set TORCHCAM3D_TORCH to another pin (or to
# "skip" to keep the torch you already have).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY="$VENV/bin/python"
TORCH_PIN=${TORCHCAM3D_TORCH:-torch==2.13.0}

setup() {
    if [ ! -x "$PY" ]; then
        python3 -m venv "$VENV"
    fi
    local stamp="$VENV/.torchcam3d-installed"
    if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
        "$PY" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
        if [ "$TORCH_PIN" != "skip" ]; then
            "$PY" -m pip install -q "$TORCH_PIN"
        fi
        "$PY" -m pip install -q -e ".[dev]"
        touch "$stamp"
    fi
}

cmd=${1:-test}
shift || true
case "$cmd" in
    setup) setup ;;
    demo)
        setup
        "$VENV/bin/torchcam3d" demo "$@"
        ;;
    test)
        setup
        "$PY" -m pytest -q -m "not slow" "$@"
        ;;
    test-slow)
        setup
        "$PY" -m pytest -q -m slow "$@"
        ;;
    docs)
        setup
        "$PY" -m pip install -q -e ".[docs]"
        NO_MKDOCS_2_WARNING=1 "$PY" -m mkdocs build --strict "$@"
        ;;
    *)
        echo "unknown command: $cmd (demo | test | test-slow | docs | setup)" >&2
        exit 2
        ;;
esac
