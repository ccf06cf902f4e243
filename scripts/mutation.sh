#!/usr/bin/env bash
# Sampled mutation testing of the core with mutmut 3 (docs/testing.md, "Mutation testing").
#
#   scripts/mutation.sh [SAMPLE_SIZE] [SEED]        default: 400 mutants, seed 0
#
# Generates every mutant of torchcam3d/{lie,cameras,geometry,optim,render} and
# torchcam3d/refine/metrics.py into mutants/ ([tool.mutmut] in pyproject.toml), draws a
# stratified random sample (scripts/mutation_sample.py), runs each sampled mutant against the
# tests that cover it (mutmut's own stats) with one worker, and prints the per-area table and
# the kill rate over the non-equivalent mutants (scripts/mutation_equivalent.txt).
# RESUME=1 runs only the sampled mutants that have no result yet in mutants/; MUTATION_GEN_JOBS
# and MUTATION_JOBS set the worker processes of mutant generation and of the run (default 1).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-400}
SEED=${2:-0}
PY=${PYTHON:-.venv/bin/python}
MUTMUT=${MUTMUT:-$(dirname "$PY")/mutmut}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} TORCHCAM3D_TEST_THREADS=${TORCHCAM3D_TEST_THREADS:-1}

"$PY" scripts/mutation_sample.py generate
if [[ "${RESUME:-0}" == 1 ]]; then
    mapfile -t names < <("$PY" scripts/mutation_sample.py pending "$N" "$SEED")
else
    mapfile -t names < <("$PY" scripts/mutation_sample.py sample "$N" "$SEED")
fi
if ((${#names[@]})); then
    "$MUTMUT" run --max-children "${MUTATION_JOBS:-1}" "${names[@]}" || true
fi
"$PY" scripts/mutation_sample.py table "$N" "$SEED"
