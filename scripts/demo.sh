#!/usr/bin/env bash
# Set up the environment if needed, then run the end-to-end demo on built-in data.
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$ROOT"
# --live: vpr_node on the simulated drives over DDS (play -> node -> listen), after or instead of the demo.
if [[ "${1:-}" == "--live" ]]; then
  shift
  exec fe-fusion-vpr live-demo "$@"
fi
exec fe-fusion-vpr demo "$@"
