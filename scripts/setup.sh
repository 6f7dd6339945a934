#!/usr/bin/env bash
# setup.sh — everything sorl needs on a fresh Debian machine: a Python 3.11+ virtual environment
# with sorl and its test extras in .venv, and TORCS with the sorlbridge robot (install-torcs.sh).
# Idempotent: a second run only checks.
#
#   scripts/setup.sh            # Python + TORCS
#   scripts/setup.sh --no-torcs # Python only
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV="${SORL_VENV:-$REPO/.venv}"
PY="${PYTHON:-python3}"
say() { echo "setup: $*"; }
die() { echo "setup: error: $*" >&2; exit 1; }
sudo_() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

command -v "$PY" >/dev/null || die "$PY not found; install Python 3.11 (apt-get install python3)"
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || die "$PY is $("$PY" --version 2>&1); sorl needs Python >= 3.11"

if [ ! -x "$VENV/bin/python" ]; then
  if ! "$PY" -m venv "$VENV" 2>/dev/null; then
    say "python venv module missing; installing python3-venv"
    sudo_ apt-get update -q && sudo_ apt-get install -y -q python3-venv \
      || die "cannot install python3-venv (apt-get failed)"
    rm -rf "$VENV"
    "$PY" -m venv "$VENV" || die "cannot create $VENV"
  fi
fi

# Exact versions with hashes (requirements.lock, refreshed by scripts/lock.sh), so that a fresh
# clone tests what was tested; then sorl itself without resolving anything again.
# SORL_NO_LOCK=1 installs from pyproject.toml's ranges instead (another Python than 3.11).
LOCK="$REPO/requirements.lock"
STAMP="$VENV/.sorl-setup"
WANT=$(cat "$REPO/pyproject.toml" "$LOCK" | sha256sum | cut -d' ' -f1)-${SORL_NO_LOCK:-0}
if [ "$(cat "$STAMP" 2>/dev/null)" != "$WANT" ]; then
  say "installing sorl and its test extras into $VENV"
  "$VENV/bin/pip" install -q --upgrade pip || die "pip upgrade failed (is PyPI reachable?)"
  if [ "${SORL_NO_LOCK:-0}" = 1 ]; then
    "$VENV/bin/pip" install -q -e "$REPO[test,ray,stats,video,ui]" || die "pip install failed; see above"
  else
    "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
      || die "requirements.lock is for Python 3.11; rerun with SORL_NO_LOCK=1 to install from the ranges"
    "$VENV/bin/pip" install -q --require-hashes -r "$LOCK" \
      || die "pip install -r requirements.lock failed; see above"
    "$VENV/bin/pip" install -q --no-deps -e "$REPO" || die "pip install -e . failed; see above"
    # a venv made before the lock may hold packages it no longer lists: remove them
    EXTRA=$("$VENV/bin/python" - "$LOCK" <<'PY'
import re, sys
from importlib.metadata import distributions
norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()
locked = {norm(m.group(1)) for m in re.finditer(r"^([A-Za-z0-9_.-]+)==", open(sys.argv[1]).read(), re.M)}
keep = locked | {"sorl", "pip", "setuptools", "wheel"}
print(" ".join(sorted({norm(d.metadata["Name"]) for d in distributions()} - keep)))
PY
)
    if [ -n "$EXTRA" ]; then
      say "removing packages not in requirements.lock: $EXTRA"
      # shellcheck disable=SC2086
      "$VENV/bin/pip" uninstall -q -y $EXTRA
    fi
  fi
  echo "$WANT" > "$STAMP"
else
  say "python environment up to date ($VENV)"
fi

if [ "${1:-}" != "--no-torcs" ]; then
  "$REPO/scripts/install-torcs.sh"
  # Xvfb, xdotool, Mesa: only `sorl torcs drive --render` and its test need them
  "$REPO/scripts/install-render.sh"
fi
