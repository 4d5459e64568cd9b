#!/usr/bin/env bash
# Fill deploy/wheelhouse/ with everything the image installs, so that `docker build` needs no
# package index (pip install --no-index --find-links) — the same path serves robots that never
# see the internet: copy the wheelhouse over and `pip install --no-index --find-links` there.
#
#   deploy/wheelhouse/deps/     binary wheels of the project's runtime dependencies
#                               ([project].dependencies: no extras, no dev tools, no torch)
#                               for CPython 3.11 / manylinux x86_64 (glibc <= 2.36, bookworm),
#                               plus requirements.txt (what the image installs) and
#                               requirements.lock (what was resolved).
#   deploy/wheelhouse/project/  the swarmrt wheel, rebuilt on every run from the working tree
#                               (tracked + untracked, not ignored files); reproducible
#                               (SOURCE_DATE_EPOCH), so unchanged code gives a byte-identical
#                               wheel and a cached image layer.
#
# The dependency download is skipped while deps/.stamp matches (hash of the dependency list,
# and the target platform); use --force to download again.
#
# Usage: deploy/build-wheelhouse.sh [--force]
# Environment: PYTHON (host interpreter for the build tools, default python3.11 or python3),
#              PIP_INDEX_URL etc. are honoured by pip as usual.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/.." && pwd)"
BUILD_DIR="$HERE/.build"
WHEELHOUSE="$HERE/wheelhouse"
DEPS="$WHEELHOUSE/deps"
PROJECT="$WHEELHOUSE/project"
BUILDENV="$BUILD_DIR/buildenv"
FORCE=0

SCRIPT=build-wheelhouse
# shellcheck source=deploy/common.sh
. "$HERE/common.sh"

while [ $# -gt 0 ]; do
    case "$1" in
        --force) FORCE=1 ;;
        -h|--help) sed -n '2,23p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown argument: $1" ;;
    esac
    shift
done

one_build_at_a_time wheelhouse

# Target interpreter of the image: CPython 3.11 on x86_64 Linux with glibc 2.36 (bookworm).
# pip does not expand manylinux_2_X to older glibc versions by itself, so list them all.
TARGET_PY=3.11
TARGET_ABI=cp311
PLATFORMS=()
for minor in $(seq 36 -1 17); do PLATFORMS+=("manylinux_2_${minor}_x86_64"); done
PLATFORMS+=(manylinux2014_x86_64 manylinux_2_12_x86_64 manylinux2010_x86_64
            manylinux_2_5_x86_64 manylinux1_x86_64)
PLATFORM_ARGS=()
for p in "${PLATFORMS[@]}"; do PLATFORM_ARGS+=(--platform "$p"); done

T0=$SECONDS
mkdir -p "$BUILD_DIR" "$DEPS" "$PROJECT"

# --- build tools: a private venv with the project's [build-system].requires ----------------
if [ -z "${PYTHON:-}" ]; then
    if command -v python3.11 >/dev/null; then PYTHON=python3.11; else PYTHON=python3; fi
fi
command -v "$PYTHON" >/dev/null || die "no host python ($PYTHON); set PYTHON=..."
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' ||
    die "$PYTHON is older than 3.11 (tomllib is needed to read pyproject.toml)"

BUILD_REQS="$("$PYTHON" - "$ROOT/pyproject.toml" <<'EOF'
import sys, tomllib
with open(sys.argv[1], "rb") as f:
    print("\n".join(tomllib.load(f)["build-system"]["requires"]))
EOF
)"
BUILDENV_KEY="$(printf '%s\n%s\n' "$("$PYTHON" -VV)" "$BUILD_REQS" | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$BUILDENV/.stamp" 2>/dev/null)" != "$BUILDENV_KEY" ]; then
    log "creating the build-tools venv ($BUILDENV)"
    rm -rf "$BUILDENV"
    "$PYTHON" -m venv "$BUILDENV"
    "$BUILDENV/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
    mapfile -t reqs <<<"$BUILD_REQS"
    "$BUILDENV/bin/python" -m pip install --quiet --disable-pip-version-check "${reqs[@]}" wheel
    echo "$BUILDENV_KEY" > "$BUILDENV/.stamp"
fi
PIP=("$BUILDENV/bin/python" -m pip --disable-pip-version-check)

# --- runtime dependencies ------------------------------------------------------------------
"$BUILDENV/bin/python" - "$ROOT/pyproject.toml" > "$BUILD_DIR/requirements.txt" <<'EOF'
import sys, tomllib
with open(sys.argv[1], "rb") as f:
    project = tomllib.load(f)["project"]
print("# runtime dependencies of %s (generated from pyproject.toml by build-wheelhouse.sh)"
      % project["name"])
for dep in project.get("dependencies", []):
    print(dep)
EOF
if grep -Eiq '^[[:space:]]*torch([^a-z0-9_.-]|$)' "$BUILD_DIR/requirements.txt"; then
    die "torch is a runtime dependency in pyproject.toml: the image must stay without it"
fi

DEPS_KEY="$({
    cat "$BUILD_DIR/requirements.txt"
    echo "py=$TARGET_PY abi=$TARGET_ABI ${PLATFORMS[*]}"
} | sha256sum | cut -d' ' -f1)"

deps_up_to_date() {
    [ -f "$DEPS/.stamp" ] || return 1
    [ "$(head -n1 "$DEPS/.stamp")" = "$DEPS_KEY" ] || return 1
    local f
    while IFS= read -r f; do [ -f "$DEPS/$f" ] || return 1; done < <(tail -n +2 "$DEPS/.stamp")
}

if [ "$FORCE" = 0 ] && deps_up_to_date; then
    log "dependency wheels up to date ($(($(wc -l < "$DEPS/.stamp") - 1)) files), skipping download"
else
    T1=$SECONDS
    log "downloading dependency wheels for CPython $TARGET_PY manylinux x86_64"
    # Into a fresh directory, swapped in only on success: no stale or partial wheelhouse.
    NEW="$WHEELHOUSE/.deps.new"
    rm -rf "$NEW"
    mkdir -p "$NEW"
    "${PIP[@]}" download --quiet --dest "$NEW" --only-binary=:all: \
        --implementation cp --python-version "$TARGET_PY" --abi "$TARGET_ABI" \
        "${PLATFORM_ARGS[@]}" -r "$BUILD_DIR/requirements.txt"
    if ls "$NEW" | grep -Eiq '^(torch|nvidia)[-_]'; then
        die "torch or CUDA wheels were pulled in by a dependency: $(ls "$NEW" | grep -Ei '^(torch|nvidia)')"
    fi
    cp "$BUILD_DIR/requirements.txt" "$NEW/requirements.txt"
    # requirements.lock: name==version of every wheel (what the image gets, for the record).
    for w in "$NEW"/*.whl; do
        b="$(basename "$w")"
        echo "$b" | awk -F- '{ print $1 "==" $2 }'
    done | sort -f > "$NEW/requirements.lock"
    {
        echo "$DEPS_KEY"
        (cd "$NEW" && ls -1 ./*.whl requirements.txt requirements.lock | sed 's|^\./||')
    } > "$NEW/.stamp"
    rm -rf "$DEPS"
    mv "$NEW" "$DEPS"
    log "downloaded $(ls "$DEPS"/*.whl | wc -l) wheels ($(du -sh "$DEPS" | cut -f1)) in $((SECONDS - T1))s"
fi

# --- the project wheel: always rebuilt from the working tree ----------------------------------
T2=$SECONDS
SRC="$BUILD_DIR/src"
rm -rf --one-file-system "$SRC"
mkdir -p "$SRC"
# Copy only what is in the repo (tracked or untracked-but-not-ignored files that exist): no
# .venv, no stale build/ or *.egg-info left over from editable installs.
if git -C "$ROOT" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
    (cd "$ROOT" && git ls-files -z --cached --others --exclude-standard |
        while IFS= read -r -d '' f; do [ -f "$f" ] && printf '%s\0' "$f"; done |
        tar --null -T - -cf -) | tar -C "$SRC" -xf -
else
    (cd "$ROOT" && tar -cf - --exclude=./.git --exclude=./.venv --exclude=./build \
        --exclude='*.egg-info' --exclude=./deploy/wheelhouse --exclude=./deploy/.build \
        --exclude=./results --exclude='__pycache__' .) | tar -C "$SRC" -xf -
fi
OUT="$BUILD_DIR/project-wheel"
rm -rf "$OUT"
mkdir -p "$OUT"
SOURCE_DATE_EPOCH=315532800 "${PIP[@]}" wheel --quiet --no-deps --no-build-isolation --no-index \
    --wheel-dir "$OUT" "$SRC" > "$BUILD_DIR/project-wheel.log" 2>&1 || {
    cat "$BUILD_DIR/project-wheel.log" >&2
    die "building the project wheel failed"
}
NEW_WHEEL="$(ls "$OUT"/*.whl)"
[ "$(echo "$NEW_WHEEL" | wc -l)" = 1 ] || die "expected one project wheel, got: $NEW_WHEEL"
OLD_WHEEL="$PROJECT/$(basename "$NEW_WHEEL")"
if [ -f "$OLD_WHEEL" ] && cmp -s "$NEW_WHEEL" "$OLD_WHEEL"; then
    log "project wheel unchanged: $(basename "$NEW_WHEEL")"
else
    rm -f "$PROJECT"/*.whl
    mv "$NEW_WHEEL" "$PROJECT/"
    log "project wheel built: $(basename "$NEW_WHEEL") in $((SECONDS - T2))s"
fi
rm -rf --one-file-system "$SRC" "$OUT"

log "wheelhouse ready in $((SECONDS - T0))s: $WHEELHOUSE ($(du -sh "$WHEELHOUSE" | cut -f1))"
