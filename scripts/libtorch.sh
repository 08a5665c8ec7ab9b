# shellcheck shell=bash
# Sourced by scripts/trainer and scripts/test: makes sure tch finds libtorch.
#
# Why a venv: tch 0.26 needs PyTorch 2.13.0, and the libtorch download site is
# not reachable from every machine, but PyPI is. `pip install torch==2.13.0`
# brings a complete libtorch (about 4.7 GB). It lives in a user cache, not in
# the clone, so a second clone (CI's, say) reuses it instead of paying again.
#
# Order of precedence:
#   1. LIBTORCH already set by the user: used as it is, nothing installed.
#   2. TRAINER_VENV (default ~/.cache/trainer/torch-2.13.0) holding torch 2.13.0:
#      reused.
#   3. otherwise the venv is created there and torch 2.13.0 installed into it.
# Extra Python packages the test suite and fixture scripts use (gymnasium,
# tensorboard) go into the same venv.

TRAINER_TORCH_VERSION=2.13.0
TRAINER_VENV=${TRAINER_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/trainer/torch-$TRAINER_TORCH_VERSION}
export TRAINER_VENV

trainer_torch_dir() {
    "$TRAINER_VENV/bin/python" -c 'import torch, pathlib; print(pathlib.Path(torch.__file__).parent)' 2>/dev/null
}

ensure_libtorch() {
    if [ -n "${LIBTORCH:-}" ]; then
        if [ ! -d "$LIBTORCH/lib" ]; then
            echo "error: LIBTORCH=$LIBTORCH has no lib/ folder; unset it or point it at a libtorch 2.13.0" >&2
            return 2
        fi
        return 0
    fi
    local have
    have=$("$TRAINER_VENV/bin/python" -c 'import torch; print(torch.__version__.split("+")[0])' 2>/dev/null || true)
    if [ "$have" != "$TRAINER_TORCH_VERSION" ]; then
        echo "libtorch: installing PyTorch $TRAINER_TORCH_VERSION from PyPI into $TRAINER_VENV (about 4.7 GB, once per machine)" >&2
        mkdir -p "$(dirname "$TRAINER_VENV")"
        python3 -m venv "$TRAINER_VENV" || return 1
        "$TRAINER_VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
            "torch==$TRAINER_TORCH_VERSION" || return 1
    fi
    LIBTORCH=$(trainer_torch_dir) || return 1
    export LIBTORCH
}

# ensure_python_packages PKG...: installs each PKG into the venv (created if
# need be, e.g. when LIBTORCH came from elsewhere) unless it is importable,
# and exports TRAINER_PYTHON, the interpreter that has them.
# Each argument is "import_name=pip_spec", or "bin:name=pip_spec" for a
# package that ships a program (found in the venv's bin/) instead of a module,
# or "py:STATEMENTS=pip_spec" where being importable is not enough: the spec
# is installed unless the Python statements (no '=' in them) run without
# error, e.g. a version bound another package's install may have broken.
ensure_python_packages() {
    local py="$TRAINER_VENV/bin/python" want=()
    if [ ! -x "$py" ]; then
        mkdir -p "$(dirname "$TRAINER_VENV")"
        python3 -m venv "$TRAINER_VENV" || return 1
    fi
    for item in "$@"; do
        local have=${item%%=*}
        case "$have" in
            bin:*) [ -x "$TRAINER_VENV/bin/${have#bin:}" ] || want+=("${item#*=}") ;;
            py:*) "$py" -c "${have#py:}" 2>/dev/null || want+=("${item#*=}") ;;
            *) "$py" -c "import $have" 2>/dev/null || want+=("${item#*=}") ;;
        esac
    done
    if [ ${#want[@]} -gt 0 ]; then
        echo "python: installing ${want[*]} into $TRAINER_VENV" >&2
        "$py" -m pip install --quiet --disable-pip-version-check "${want[@]}" || return 1
    fi
    export TRAINER_PYTHON="$py"
}
