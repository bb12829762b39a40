# Sourced by tools/demo.sh and tools/test.sh: creates .venv and installs hahoi-batch into it once
# (again when pyproject.toml or tools/constraints.txt changes). Needs python3 >= 3.11 with venv; reaches only PyPI.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${HAHOI_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
if [[ ! -x "$VENV/bin/python" ]]; then
  echo "creating virtual environment $VENV" >&2
  "$PY" -m venv "$VENV"
fi
stamp="$VENV/.hahoi-installed"
want="$(cat "$ROOT/pyproject.toml" "$ROOT/tools/constraints.txt" | sha256sum | cut -d' ' -f1)"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "$want" ]]; then
  echo "installing hahoi-batch and its dependencies into $VENV (about a minute)" >&2
  "$VENV/bin/python" -m pip install -q --upgrade pip >&2
  # torch first and pinned: a plain requirement would pull a multi-GB CUDA build
  "$VENV/bin/python" -m pip install -q "torch==2.13.0" >&2
  # the versions the tests last passed on (tools/constraints.txt): new upstream releases change results
  "$VENV/bin/python" -m pip install -q -c "$ROOT/tools/constraints.txt" -e "$ROOT[dev]" >&2
  echo "$want" > "$stamp"
fi
export PATH="$VENV/bin:$PATH"
export RAY_USAGE_STATS_ENABLED=0
