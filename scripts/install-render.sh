#!/usr/bin/env bash
# install-render.sh — the Debian packages `sorl torcs drive --render DIR` needs on top of
# scripts/install-torcs.sh: a virtual X server, synthetic key presses for TORCS's menus, and
# Mesa's software OpenGL. Idempotent: with everything present it only prints "up to date".
#
#   xvfb             Xvfb, the X server TORCS's window lives in
#   xdotool          the Return presses that walk TORCS's menus to the race
#   libgl1-mesa-dri  swrast/llvmpipe, OpenGL without a GPU (torcs pulls it in; checked anyway)
#
# Screenshots are taken with Pillow's ImageGrab (XCB), already in the Python environment.
set -euo pipefail

die() { echo "install-render: error: $*" >&2; exit 1; }
say() { echo "install-render: $*"; }

PACKAGES=(xvfb xdotool libgl1-mesa-dri)

command -v apt-get >/dev/null || die "apt-get not found (Debian/Ubuntu only); install ${PACKAGES[*]} yourself"
command -v dpkg-query >/dev/null || die "dpkg-query not found"

installed() {  # installed PKG -> 0 when dpkg has it installed
    [ "$(dpkg-query -W -f='${Status}' "$1" 2>/dev/null || true)" = "install ok installed" ]
}

missing=()
for p in "${PACKAGES[@]}"; do installed "$p" || missing+=("$p"); done
if [ ${#missing[@]} -eq 0 ]; then
    say "up to date (${PACKAGES[*]})"
else
    SUDO=()
    if [ "$(id -u)" -ne 0 ]; then
        command -v sudo >/dev/null || die "not root and sudo not found: cannot apt-get install ${missing[*]}"
        SUDO=(sudo)
    fi
    say "installing ${missing[*]}"
    "${SUDO[@]}" apt-get update -q >/dev/null || die "apt-get update failed"
    DEBIAN_FRONTEND=noninteractive "${SUDO[@]}" apt-get install -y -q --no-install-recommends \
        "${missing[@]}" >/dev/null || die "apt-get install ${missing[*]} failed"
    say "installed ${missing[*]}"
fi

command -v Xvfb >/dev/null || die "Xvfb still not on PATH after installing xvfb"
command -v xdotool >/dev/null || die "xdotool still not on PATH after installing xdotool"
compgen -G "/usr/lib/*/dri/swrast_dri.so" >/dev/null || die "swrast_dri.so not found after installing libgl1-mesa-dri"
