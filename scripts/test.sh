#!/usr/bin/env bash
# Set up the environment if needed, then run the whole test suite (lint included:
# test/test_package_layers.py runs ruff).
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$ROOT"
# Two workers: many tests wait on subprocesses, DDS or disk, so two share the 2 cores well
# (measured: 576 s against 930 s on one). Pass -n 0 to run on one.
exec python -m pytest -q -n 2 "$@"
