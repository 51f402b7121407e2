#!/usr/bin/env bash
# Set up the environment if needed, then run the whole test suite (lint included:
# test/test_package_layers.py runs ruff).
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$ROOT"
exec python -m pytest -q "$@"
