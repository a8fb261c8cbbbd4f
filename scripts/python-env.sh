#!/usr/bin/env bash
# Creates (once) the project's Python virtual environment for benchmark peers and independent checkers
# (ONNX Runtime, the official mcap reader) and prints the path of its python.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.requirements.sha"
want="$(sha256sum "$root/scripts/requirements.txt" | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "setting up the Python environment in .venv (first use only)" >&2
    python3 -m venv "$venv" >&2
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$root/scripts/requirements.txt" >&2
    echo "$want" > "$stamp"
fi
echo "$venv/bin/python"
