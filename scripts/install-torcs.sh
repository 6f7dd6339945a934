#!/usr/bin/env bash
# install-torcs.sh — install TORCS (Debian packages) and build the sorlbridge robot into a private
# overlay, writing nothing under /usr except through apt-get. Idempotent: a second run only
# checks and prints "up to date".
#
#   scripts/install-torcs.sh            # overlay in $SORL_TORCS_HOME
#                                       # (default ${XDG_CACHE_HOME:-$HOME/.cache}/sorl/torcs)
#
# Layout of the overlay ($H = $SORL_TORCS_HOME):
#   $H/libs/    -L dir: drivers/sorlbridge/sorlbridge.so, modules -> system modules,
#               drivers/<stock robots> -> system robots (usable as traffic)
#   $H/local/   -l dir: config/raceengine.xml, drivers/sorlbridge/sorlbridge.xml, results/
#   $H/data     -D dir: symlink to the system data dir (/usr/share/games/torcs)
#   $H/races/   example race files (g-track-1.xml)
#   $H/src/     extracted TORCS headers (Debian source package, headers only)
#   $H/build/   robot build tree;  $H/sorlbridge.stamp  hash of the robot sources
#
# How torcs-bin must be run (what the Python launcher does; verified in torcs/sorlbridge/README.md):
#   cd /usr/share/games/torcs            # the data dir MUST be the cwd (else cars are not found
#                                        # and torcs-bin still exits 0)
#   SORL_BRIDGE_PORT=3001 SORL_BRIDGE_TIMEOUT_MS=10000 \
#   LD_LIBRARY_PATH=/usr/lib/x86_64-linux-gnu/torcs/lib \
#     /usr/lib/x86_64-linux-gnu/torcs/torcs-bin -l "$H/local" -L "$H/libs" -D "$H/data" -r RACE.xml
#   (RACE.xml: an absolute path; one driver module=sorlbridge idx=0.)
set -euo pipefail

die() { echo "install-torcs: error: $*" >&2; exit 1; }
say() { echo "install-torcs: $*"; }

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
ROBOT_DIR="$REPO/torcs/sorlbridge"
H="${SORL_TORCS_HOME:-${XDG_CACHE_HOME:-$HOME/.cache}/sorl/torcs}"
APT_ETC="${SORL_APT_ETC:-/etc/apt}"   # where the machine's apt sources live (tests override it)
PACKAGES=(torcs torcs-data libplib-dev)
BUILD_TOOLS=(g++ make xz-utils)
did_work=0

[ -d "$ROBOT_DIR/src" ] || die "robot sources not found in $ROBOT_DIR"
command -v apt-get >/dev/null || die "apt-get not found (Debian/Ubuntu only)"
command -v dpkg-query >/dev/null || die "dpkg-query not found"


installed() {  # installed PKG -> 0 when dpkg has it installed
    [ "$(dpkg-query -W -f='${Status}' "$1" 2>/dev/null || true)" = "install ok installed" ]
}

# --- 1. Debian packages ----------------------------------------------------------------------
missing=()
for p in "${PACKAGES[@]}" "${BUILD_TOOLS[@]}"; do installed "$p" || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
    SUDO=()
    if [ "$(id -u)" -ne 0 ]; then
        command -v sudo >/dev/null || die "not root and sudo not found: cannot apt-get install ${missing[*]}"
        SUDO=(sudo)
    fi
    say "installing ${missing[*]}"
    "${SUDO[@]}" apt-get update -q || die "apt-get update failed"
    DEBIAN_FRONTEND=noninteractive "${SUDO[@]}" apt-get install -y -q "${missing[@]}" \
        || die "apt-get install ${missing[*]} failed"
    did_work=1
fi

TORCS_BIN=$(dpkg-query -L torcs | grep '/torcs-bin$' | head -n1 || true)
[ -n "$TORCS_BIN" ] && [ -x "$TORCS_BIN" ] || die "torcs-bin not found in the torcs package"
TORCS_LIBDIR=$(dirname "$TORCS_BIN")            # /usr/lib/<triplet>/torcs
TORCS_DATADIR=/usr/share/games/torcs
[ -d "$TORCS_DATADIR/cars" ] || die "TORCS data not found in $TORCS_DATADIR (torcs-data)"
for l in libtgf.so librobottools.so; do
    [ -e "$TORCS_LIBDIR/lib/$l" ] || die "$TORCS_LIBDIR/lib/$l missing (torcs package)"
done
SRC_VERSION=$(dpkg-query -W -f='${source:Version}' torcs)   # e.g. 1.3.7+dfsg-5
[ -n "$SRC_VERSION" ] || die "cannot read the torcs source version from dpkg"

mkdir -p "$H" || die "cannot create $H"
H=$(cd "$H" && pwd)

# --- 2. TORCS headers from Debian's source package -------------------------------------------
SRC_ROOT="$H/src"
HEADERS_OK="$SRC_ROOT/headers.ok"
if [ "$(cat "$HEADERS_OK" 2>/dev/null || true)" != "$SRC_VERSION" ]; then
    APT_DIR="$H/apt"
    rm -rf "$APT_DIR" "$SRC_ROOT"
    mkdir -p "$APT_DIR/sources.list.d" "$APT_DIR/lists/partial" "$APT_DIR/cache/archives/partial" \
        "$SRC_ROOT/dl"
    # deb-src entries derived from the machine's Debian sources (deb822 and classic formats).
    : > "$APT_DIR/sources.list"
    if [ -n "${SORL_TORCS_DEBSRC:-}" ]; then  # explicit one-line entry, e.g. for odd mirrors
        echo "$SORL_TORCS_DEBSRC" > "$APT_DIR/sources.list"
    fi
    for f in "$APT_ETC"/sources.list "$APT_ETC"/sources.list.d/*.list; do
        [ -f "$f" ] || continue
        awk '/^[ \t]*deb[ \t]/ && /debian/ { sub(/^[ \t]*deb/, "deb-src"); print }' "$f" \
            >> "$APT_DIR/sources.list"
    done
    for f in "$APT_ETC"/sources.list.d/*.sources; do
        [ -f "$f" ] || continue
        # Paragraph mode: keep enabled "deb" stanzas on Debian URIs, turn them into deb-src.
        awk 'BEGIN { RS = ""; ORS = "\n\n" }
             {
                 n = split($0, L, "\n"); out = ""; deb = 0; uri = 0; off = 0
                 for (i = 1; i <= n; i++) {
                     line = L[i]
                     if (line ~ /^#/) continue
                     if (line ~ /^Types:/) { if (line ~ /[ \t]deb([ \t]|$)/) deb = 1; line = "Types: deb-src" }
                     if (line ~ /^URIs:/ && line ~ /debian/) uri = 1
                     if (line ~ /^Enabled:[ \t]*no/) off = 1
                     out = out line "\n"
                 }
                 if (deb && uri && !off) printf "%s\n", out
             }' "$f" >> "$APT_DIR/sources.list.d/sorl-src.sources"
    done
    if ! grep -q . "$APT_DIR/sources.list" && ! grep -qs . "$APT_DIR/sources.list.d/sorl-src.sources"; then
        die "no Debian 'deb' entry in $APT_ETC/sources.list{,.d/} to derive deb-src from (set SORL_TORCS_DEBSRC)"
    fi
    APT_OPTS=(-o "Dir::Etc::SourceList=$APT_DIR/sources.list"
              -o "Dir::Etc::SourceParts=$APT_DIR/sources.list.d"
              -o "Dir::State::Lists=$APT_DIR/lists"
              -o "Dir::Cache=$APT_DIR/cache"
              -o "APT::Sandbox::User=$(id -un)")
    say "fetching the torcs $SRC_VERSION source package (headers only are kept)"
    apt-get "${APT_OPTS[@]}" -q update >/dev/null \
        || die "apt-get update with the private deb-src list ($APT_DIR) failed"
    (cd "$SRC_ROOT/dl" && apt-get "${APT_OPTS[@]}" -q source --download-only "torcs=$SRC_VERSION" >/dev/null) \
        || die "apt-get source --download-only torcs=$SRC_VERSION failed"
    ORIG=$(ls "$SRC_ROOT"/dl/torcs_*.orig.tar.* 2>/dev/null | head -n1 || true)
    [ -n "$ORIG" ] || die "no torcs orig tarball downloaded into $SRC_ROOT/dl"
    say "extracting headers from $(basename "$ORIG")"
    tar -xf "$ORIG" -C "$SRC_ROOT" --wildcards --no-wildcards-match-slash \
        '*/src/interfaces/*' '*/src/libs/tgf/*' '*/src/libs/robottools/*' \
        '*/src/libs/math/*' '*/src/linux/*' \
        || die "tar could not extract the headers from $ORIG"
    TOP=$(find "$SRC_ROOT" -mindepth 1 -maxdepth 1 -type d -name 'torcs-*' | head -n1)
    [ -n "$TOP" ] && [ -f "$TOP/src/interfaces/car.h" ] && [ -f "$TOP/src/libs/math/linalg_t.h" ] \
        || die "the extracted source tree lacks src/interfaces/car.h or src/libs/math/linalg_t.h"
    ln -sfn "$(basename "$TOP")" "$SRC_ROOT/torcs"
    [ "${SORL_TORCS_KEEP_SOURCE:-0}" = 1 ] || rm -rf "$SRC_ROOT/dl" "$APT_DIR"
    echo "$SRC_VERSION" > "$HEADERS_OK"
    did_work=1
fi

# --- 3. Build the robot (rebuilt when its sources or the TORCS version change) ---------------
STAMP="$H/sorlbridge.stamp"
SO_DST="$H/libs/drivers/sorlbridge/sorlbridge.so"
hash=$( { echo "torcs=$SRC_VERSION"; sha256sum "$0";
          cd "$ROBOT_DIR" && find Makefile src sorlbridge.xml -type f -print0 | LC_ALL=C sort -z \
              | xargs -0 sha256sum; } \
        | sha256sum | cut -d' ' -f1 )
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$hash" ] || [ ! -f "$SO_DST" ]; then
    say "building sorlbridge"
    rm -rf "$H/build"
    make -s -C "$ROBOT_DIR" TORCS_SRC="$SRC_ROOT/torcs" TORCS_LIB="$TORCS_LIBDIR/lib" \
        BUILD="$H/build" >/dev/null || die "building the sorlbridge robot failed (make -C $ROBOT_DIR)"
    mkdir -p "$(dirname "$SO_DST")"
    # Install by rename so that running torcs-bin processes keep their mapped copy intact.
    cp "$H/build/sorlbridge.so" "$SO_DST.tmp.$$" && mv -f "$SO_DST.tmp.$$" "$SO_DST" \
        || die "cannot install $SO_DST"
    echo "$hash" > "$STAMP"
    did_work=1
fi

# --- 4. Overlay (cheap; refreshed every run) ------------------------------------------------
put() {  # put SRC DST: copy when different, by rename
    if ! cmp -s "$1" "$2"; then
        mkdir -p "$(dirname "$2")"
        cp "$1" "$2.tmp.$$" && mv -f "$2.tmp.$$" "$2" || die "cannot write $2"
        did_work=1
    fi
}
link() {  # link TARGET NAME
    if [ "$(readlink "$2" 2>/dev/null || true)" != "$1" ]; then
        mkdir -p "$(dirname "$2")"
        ln -sfn "$1" "$2" || die "cannot link $2 -> $1"
        did_work=1
    fi
}
link "$TORCS_LIBDIR/modules" "$H/libs/modules"
for d in "$TORCS_LIBDIR"/drivers/*/; do
    name=$(basename "$d")
    [ "$name" = sorlbridge ] || link "$TORCS_LIBDIR/drivers/$name" "$H/libs/drivers/$name"
done
link "$TORCS_DATADIR" "$H/data"
mkdir -p "$H/local/results" "$H/races"
tmp=$(mktemp)
trap 'rm -f "$tmp"' EXIT
cat > "$tmp" <<'XML'
<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<!-- sorl: race engine modules for console (-r) races; written by scripts/install-torcs.sh -->
<params name="" type="template" mode="mw">
  <section name="Modules">
    <attstr name="track" val="track"/>
    <attstr name="simu" val="simuv2"/>
    <attstr name="graphic" val="ssggraph"/>
  </section>
  <section name="Movie Capture">
    <attstr name="enable capture" in="yes,no" val="no"/>
  </section>
</params>
XML
put "$tmp" "$H/local/config/raceengine.xml"
put "$ROBOT_DIR/sorlbridge.xml" "$H/local/drivers/sorlbridge/sorlbridge.xml"
put "$ROBOT_DIR/races/g-track-1.xml" "$H/races/g-track-1.xml"

[ -f "$TORCS_LIBDIR/modules/simu/simuv2.so" ] || die "$TORCS_LIBDIR/modules/simu/simuv2.so missing"
[ -f "$TORCS_LIBDIR/modules/track/track.so" ] || die "$TORCS_LIBDIR/modules/track/track.so missing"

if [ "$did_work" = 0 ]; then say "up to date"; fi
echo "sorl: TORCS ready at $H"
