#!/usr/bin/env bash
# The main job on the embedded (in-process) engine: set up if needed, then run it.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
exec "$root/.venv/bin/ncs" main --out "${NCS_OUT:-$root/out/main}" "$@"
