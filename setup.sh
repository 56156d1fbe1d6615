#!/bin/sh
# fusionkit set-up and entry points.  Usage:
#   ./setup.sh demo   set up .venv if needed, then run the main job (a simulated helmet walk)
#   ./setup.sh test   set up .venv if needed, then run the whole test suite
# Idempotent: the install is redone only when pyproject.toml files change.
set -eu
cd "$(dirname "$0")"
ROOT=$(pwd)
PY=${PYTHON:-python3}

need_libusb() {
    # open3d's module links libusb-1.0 (Debian: libusb-1.0-0)
    ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' && return 1
    [ -e /usr/lib/x86_64-linux-gnu/libusb-1.0.so.0 ] && return 1
    [ -e /lib/x86_64-linux-gnu/libusb-1.0.so.0 ] && return 1
    return 0
}

if need_libusb && command -v apt-get >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    echo "setup: installing libusb-1.0-0 (needed by open3d)" >&2
    $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || {
        $SUDO apt-get update -q >/dev/null 2>&1 && $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null; }
fi

STAMP=.venv/.setup-stamp
WANT=$(cat pyproject.toml plugins_contrib/*/pyproject.toml 2>/dev/null | cksum | cut -d' ' -f1)
if [ ! -x .venv/bin/fusionkit ] || [ "$(cat "$STAMP" 2>/dev/null)" != "$WANT" ]; then
    echo "setup: installing fusionkit into .venv (first time takes about a minute)" >&2
    [ -x .venv/bin/python ] || "$PY" -m venv .venv
    .venv/bin/python -m pip install -q --disable-pip-version-check --upgrade pip >/dev/null 2>&1 || true
    set -- "$@"
    CONTRIB=""
    for d in plugins_contrib/*/; do [ -f "$d/pyproject.toml" ] && CONTRIB="$CONTRIB -e $d"; done
    # shellcheck disable=SC2086
    if ! .venv/bin/python -m pip install -q --disable-pip-version-check -e ".[test]" $CONTRIB \
            > .venv/setup.log 2>&1; then
        grep -v "is ignored: it is neither a file nor a directory" .venv/setup.log | tail -n 30 >&2
        echo "setup: pip install failed (full log: .venv/setup.log)" >&2
        exit 1
    fi
    .venv/bin/fusionkit --version >/dev/null
    echo "$WANT" > "$STAMP"
fi

cmd=${1:-demo}
[ $# -gt 0 ] && shift
case "$cmd" in
    demo) exec .venv/bin/fusionkit demo "$@" ;;
    test) exec .venv/bin/python -m pytest "$@" ;;
    setup) exit 0 ;;
    *) echo "usage: ./setup.sh demo|test|setup [args...]" >&2; exit 2 ;;
esac
