#!/usr/bin/env bash
# Set up everything mirefine needs on a fresh machine: the system libLLVM that Dr.Jit's CPU
# backend loads, a local virtual environment, torch (the pinned CPU wheel, first) and the
# package with its test extras; Chromium for the report's browser test where it can. Idempotent;
# `make demo` and `make test` call it.
set -euo pipefail

VENV="${VENV:-.venv}"
PYTHON="${PYTHON:-python3}"
TORCH_SPEC="${TORCH_SPEC:-torch==2.13.0}"
MIN_LLVM=17

have_llvm() {
    # Dr.Jit looks for libLLVM.so* in the system library folders (or DRJIT_LIBLLVM_PATH).
    if [[ -n "${DRJIT_LIBLLVM_PATH:-}" && -f "${DRJIT_LIBLLVM_PATH}" ]]; then return 0; fi
    local f v
    for f in /usr/lib/x86_64-linux-gnu/libLLVM*.so* /usr/lib/aarch64-linux-gnu/libLLVM*.so* \
             /lib/x86_64-linux-gnu/libLLVM*.so* /usr/lib/libLLVM*.so*; do
        [[ -e "$f" ]] || continue
        v=$(basename "$f" | sed -E 's/^libLLVM[-.]?(so\.)?([0-9]+).*/\2/')
        if [[ "$v" =~ ^[0-9]+$ ]] && (( v >= MIN_LLVM )); then return 0; fi
    done
    return 1
}

can_apt() { [[ "$(id -u)" == "0" ]] && command -v apt-get >/dev/null; }

apt_install() {
    # apt_install WHY PACKAGE...: install Debian packages quietly (as root, where apt-get exists)
    echo "bootstrap: installing $2 ($1)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq && apt-get install -y -qq --no-install-recommends "${@:2}" >/dev/null
}

if ! have_llvm; then
    if can_apt; then
        apt_install "Dr.Jit's CPU backend needs libLLVM >= ${MIN_LLVM}" libllvm19
    else
        echo "bootstrap: Dr.Jit needs libLLVM >= ${MIN_LLVM} and none was found." >&2
        echo "  Install it, e.g.:  sudo apt-get install -y libllvm19" >&2
        echo "  or point DRJIT_LIBLLVM_PATH at an existing libLLVM.so (version >= ${MIN_LLVM})." >&2
        exit 1
    fi
fi

# A C compiler for the joint PnP's optional C extension (setup.py): without one the package still
# installs and runs the numpy twins of those loops, a few times slower (docs/dependencies.md).
if ! command -v cc >/dev/null && ! command -v gcc >/dev/null; then
    if can_apt; then
        apt_install "the joint PnP's C extension" gcc libc6-dev
    else
        echo "bootstrap: no C compiler found: the joint PnP runs its numpy loops (install gcc for the C ones)" >&2
    fi
fi

# Chromium for the test that opens a run's HTML page in a real headless browser (Playwright drives
# the system's browser; `playwright install` downloads its own and cannot work offline). Optional:
# without it that test skips and says why, except under CI=true.
if ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then
    if can_apt; then
        apt_install "the report's browser test" chromium \
            || echo "bootstrap: chromium could not be installed; the report's browser test will skip" >&2
    else
        echo "bootstrap: no chromium (e.g. sudo apt-get install chromium): the report's browser test will skip" >&2
    fi
fi

if [[ ! -x "${VENV}/bin/python" ]]; then
    echo "bootstrap: creating ${VENV}"
    "${PYTHON}" -m venv "${VENV}"
fi
PIP=("${VENV}/bin/python" -m pip --disable-pip-version-check -q)
if ! "${VENV}/bin/python" -c "import torch" 2>/dev/null; then
    echo "bootstrap: installing ${TORCH_SPEC} (before the package, so no CUDA build is pulled in)"
    "${PIP[@]}" install "${TORCH_SPEC}"
fi
echo "bootstrap: installing mirefine and its test and ray extras"
"${PIP[@]}" install -e ".[test,ray]"
