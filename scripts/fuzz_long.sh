#!/usr/bin/env bash
# Fuzzing at scale (issue 15): fault-matrix rows 11, 12 and 14 with 10 000 parameter sets,
# 100 000 messages (10^6-entry arrays every 1 000) and 100 000 service calls, then the
# floods from other processes (python -m benchmarks.robustness). Prints every row's figures;
# docs/safety.md has the last run's. Takes about 15 minutes here.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"

# shellcheck source=scripts/setup_venv.sh
source "$REPO/scripts/setup_venv.sh"
# shellcheck source=scripts/env.sh
source "$REPO/scripts/env.sh"
trap trms_env_cleanup EXIT

TRMS_FUZZ_LONG=1 python -m pytest test/test_fault_matrix.py -q -s -p no:cacheprovider \
    -k 'row11 or row12 or row14' "$@" | grep -E '^\[matrix\]|passed|failed'
python -m benchmarks.robustness
