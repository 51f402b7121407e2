#!/usr/bin/env bash
# Set up the environment if needed, then lint and run the whole test suite.
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$ROOT"
ruff check fe_fusion_vpr_ros msg_adapters test bench setup.py
exec python -m pytest -q "$@"
