#!/usr/bin/env bash
# Install the project with its test dependencies into .venv, lint, and run the whole test suite.
# Usage: bash scripts/test.sh [pytest arguments...]
# Exit status: pytest's, except that "no tests collected" (pytest's 5) is a failure too.
set -uo pipefail
cd "$(dirname "$0")/.."

# The MQTT tests start their own Mosquitto broker (never on the system's port 1883); install it
# from Debian's packages when it is missing.
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then
  if [ "$(id -u)" -eq 0 ]; then
    as_root=()
  elif command -v sudo >/dev/null 2>&1; then
    as_root=(sudo)
  else
    echo "test.sh: mosquitto is not installed and neither root nor sudo is available to install it" \
      "(install the Debian package 'mosquitto')" >&2
    exit 1
  fi
  if ! command -v apt-get >/dev/null 2>&1; then
    echo "test.sh: mosquitto is not installed and apt-get is missing; install an MQTT broker" \
      "'mosquitto' (with mosquitto_passwd) by hand" >&2
    exit 1
  fi
  echo "test.sh: installing mosquitto from Debian's packages" >&2
  { "${as_root[@]}" apt-get update -qq &&
    "${as_root[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto >/dev/null; } ||
    { echo "test.sh: could not install the Debian package 'mosquitto' (apt-get failed)" >&2; exit 1; }
fi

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
