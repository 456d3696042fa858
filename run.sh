#!/usr/bin/env bash
# sdv: set up a virtual environment with the pinned dependencies, then do the work.
#   ./run.sh demo    the main job: one language-conditioned drive on the shipped defaults
#   ./run.sh test    the linter and formatter check (ruff), the type checker (mypy), the test suite (what CI runs)
#   ./run.sh lint    the linter, the formatter check and the type checker alone
#   ./run.sh <cli> [args]   any console script of the package, e.g. ./run.sh sdv-sim-bench
set -euo pipefail
cd "$(dirname "$0")"
VENV=${SDV_VENV:-.venv}
if [ ! -x "$VENV/bin/python" ] || [ requirements.txt -nt "$VENV/.sdv-installed" ] || [ requirements-dev.txt -nt "$VENV/.sdv-installed" ] || [ setup.py -nt "$VENV/.sdv-installed" ] \
   || [ requirements-nodeps.txt -nt "$VENV/.sdv-installed" ] || [ requirements-build.txt -nt "$VENV/.sdv-installed" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q --upgrade pip
  "$VENV/bin/pip" install -q -r requirements-dev.txt
  "$VENV/bin/pip" install -q --no-deps -r requirements-nodeps.txt
  "$VENV/bin/pip" install -q -r requirements-build.txt
  "$VENV/bin/pip" install -q -e . --no-deps
  touch "$VENV/.sdv-installed"
fi
# the message packages (interfaces/): built into the venv when missing or changed, else a no-op
"$VENV/bin/python" interfaces/build.py
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
unset ROS_LOCALHOST_ONLY
cmd=${1:-demo}
shift || true
case "$cmd" in
  demo) exec "$VENV/bin/sdv-demo" "$@" ;;
  test) "$VENV/bin/ruff" check -q . && "$VENV/bin/ruff" format --check -q . && "$VENV/bin/python" -m mypy \
          && exec "$VENV/bin/python" -m pytest -q -n 2 test "$@" ;;
  lint) "$VENV/bin/ruff" check . "$@" && "$VENV/bin/ruff" format --check . && exec "$VENV/bin/python" -m mypy ;;
  *)    exec "$VENV/bin/$cmd" "$@" ;;
esac
