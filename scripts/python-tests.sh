#!/usr/bin/env bash
# The Python client's tests (clients/python/tests) against the real navd and
# simbot binaries. Makes or reuses a venv, builds the binaries and runs
# pytest; extra arguments go to pytest.
#
#   ./scripts/python-tests.sh            # everything
#   ./scripts/python-tests.sh -k goal -x # a subset
#
# The venv is $GRACENAV_VENV, default $CARGO_TARGET_DIR/python-venv; it is
# (re)installed when it is missing or clients/python/pyproject.toml changed.
# PYTHON picks the interpreter (≥ 3.10). The tests import this checkout's
# package even when the venv's editable install points at another clone.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$(pwd)"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/gracenav-target}"
venv="${GRACENAV_VENV:-$CARGO_TARGET_DIR/python-venv}"

if [ ! -x "$venv/bin/python" ]; then
    "${PYTHON:-python3}" -m venv "$venv"
fi
stamp="$venv/.gracenav-installed"
want="$(sha256sum clients/python/pyproject.toml | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    # eclipse-zenoh pinned to the release shared/ZENOH.md was checked against.
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
        -e "clients/python[test]" "eclipse-zenoh==1.10.2"
    echo "$want" >"$stamp"
fi

# Exactly the units `cargo test --workspace --all-targets` (scripts/test.sh)
# builds: same profile and the same feature unification (dev-dependencies
# included), so after it nothing compiles, and before it nothing is built
# twice. `cargo build --bins` would resolve other features and build a second
# zenoh; its gracenav would be unoptimised, too slow to rebuild a palette.
cargo build --quiet --profile test --workspace --all-targets
export GRACENAV_BIN_DIR="${GRACENAV_BIN_DIR:-$CARGO_TARGET_DIR/debug}"
export PYTHONPATH="$root/clients/python/src${PYTHONPATH:+:$PYTHONPATH}"
exec "$venv/bin/python" -m pytest clients/python/tests "$@"
