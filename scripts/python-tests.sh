#!/usr/bin/env bash
# The Python client's tests (clients/python/tests) against the real navd and
# simbot binaries. Makes or reuses a venv, builds the binaries with the test
# profile (the very artifacts `cargo test` builds, so nothing compiles twice)
# and runs pytest; extra arguments go to pytest.
#
#   ./scripts/python-tests.sh            # everything
#   ./scripts/python-tests.sh -k goal -x # a subset
#
# The venv is $GRACENAV_VENV, default $CARGO_TARGET_DIR/python-venv; it is
# (re)installed when it is missing, when the checkout moved or when
# clients/python/pyproject.toml changed. PYTHON picks the interpreter (≥ 3.10).
set -euo pipefail
cd "$(dirname "$0")/.."
root="$(pwd)"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/gracenav-target}"
venv="${GRACENAV_VENV:-$CARGO_TARGET_DIR/python-venv}"

if [ ! -x "$venv/bin/python" ]; then
    "${PYTHON:-python3}" -m venv "$venv"
fi
stamp="$venv/.gracenav-installed"
want="$root $(sha256sum clients/python/pyproject.toml | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    # eclipse-zenoh pinned to the release shared/ZENOH.md was checked against.
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
        -e "clients/python[test]" "eclipse-zenoh==1.10.2"
    echo "$want" >"$stamp"
fi

cargo build --quiet --profile test --workspace --bins
export GRACENAV_BIN_DIR="${GRACENAV_BIN_DIR:-$CARGO_TARGET_DIR/debug}"
exec "$venv/bin/python" -m pytest clients/python/tests "$@"
