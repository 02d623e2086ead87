#!/usr/bin/env bash
# Install the project with its test dependencies into .venv, lint, and run the whole test suite.
# Usage: bash scripts/test.sh [pytest arguments...]
# Exit status: pytest's, except that "no tests collected" (pytest's 5) is a failure too.
set -uo pipefail
cd "$(dirname "$0")/.."

python3 -m venv .venv || exit 1
# shellcheck disable=SC1091
. .venv/bin/activate
python -m pip install --quiet --upgrade pip || exit 1
python -m pip install --quiet -e '.[test]' || exit 1

ruff check . || { echo "test.sh: ruff found problems" >&2; exit 1; }

python -m pytest "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "test.sh: pytest collected no tests; that is a failure, not a pass" >&2
  exit 1
fi
exit "$rc"
