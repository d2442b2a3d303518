#!/usr/bin/env bash
# Create .venv (idempotent) with the pinned dependencies and every package under src/ installed
# in editable mode. Re-running is cheap: it only reinstalls when requirements.txt or a setup.py
# changed since the last successful run.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="${PYTHON:-python3}"
venv="$root/.venv"
stamp="$venv/.ncs-setup-stamp"
want="$( (cat requirements.txt src/*/setup.py src/*/package.xml; ls src/*/*/__init__.py) | sha256sum | cut -d" " -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$venv/bin/ncs" ]; then
  exit 0
fi
if [ ! -x "$venv/bin/python" ]; then
  "$py" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r requirements.txt
pkgs=()
for d in src/*/; do
  [ -f "$d/setup.py" ] && pkgs+=(-e "$d")
done
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps "${pkgs[@]}"
echo "$want" > "$stamp"
echo "set-up: $venv ready" >&2
