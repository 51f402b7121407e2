#!/usr/bin/env bash
# Set up the environment if needed, then run the end-to-end demo on built-in data.
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$ROOT"
exec fe-fusion-vpr demo "$@"
