#!/usr/bin/env bash
# Build the swarmrt image with no registry and no package index inside the build
# (the target of `make images`):
#   1. deploy/build-base.sh       swarmrt-base:bookworm (debootstrap + docker import), cached
#   2. deploy/build-wheelhouse.sh deploy/wheelhouse/ (dependency wheels cached, project wheel
#                                 rebuilt)
#   3. docker build               swarmrt:latest from deploy/Dockerfile, with the small context
#                                 deploy/.build/context (Dockerfile, helpers, wheelhouse only)
# A second run with no change is fully cached.
#
# Usage: deploy/build-images.sh [--base IMAGE] [--tag IMAGE] [--force-base] [--force-wheels]
#   --base IMAGE   use IMAGE as BASE_IMAGE and skip build-base.sh (e.g. python:3.11-slim on a
#                  machine with registry access); default swarmrt-base:bookworm, built locally
#   --tag IMAGE    tag of the result (default swarmrt:latest)
# Environment: BASE_IMAGE and IMAGE are the same as --base and --tag.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
CONTEXT="$HERE/.build/context"
LOCAL_BASE=swarmrt-base:bookworm
BASE="${BASE_IMAGE:-$LOCAL_BASE}"
TAG="${IMAGE:-swarmrt:latest}"
BASE_ARGS=()
WHEEL_ARGS=()

SCRIPT=build-images
# shellcheck source=deploy/common.sh
. "$HERE/common.sh"

while [ $# -gt 0 ]; do
    case "$1" in
        --base) shift; BASE="${1:?--base needs an image}" ;;
        --tag) shift; TAG="${1:?--tag needs an image}" ;;
        --force-base) BASE_ARGS+=(--force) ;;
        --force-wheels) WHEEL_ARGS+=(--force) ;;
        -h|--help) sed -n '2,17p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown argument: $1" ;;
    esac
    shift
done

require_docker

one_build_at_a_time images

T0=$SECONDS
TIMINGS=()
step() {  # step NAME COMMAND...: run and record the duration
    local name="$1" t=$SECONDS
    shift
    "$@"
    TIMINGS+=("$(printf '%-10s %4ds' "$name" $((SECONDS - t)))")
}

# 1. base image
if [ "$BASE" = "$LOCAL_BASE" ]; then
    step base "$HERE/build-base.sh" --image "$BASE" "${BASE_ARGS[@]}"
elif ! docker image inspect "$BASE" >/dev/null 2>&1; then
    log "base image $BASE is not present locally; docker build will try to pull it"
fi

# 2. wheelhouse
step wheelhouse "$HERE/build-wheelhouse.sh" "${WHEEL_ARGS[@]}"

# 3. the build context: only what the Dockerfile uses (hard links: no copying of the wheels).
make_context() {
    rm -rf "$CONTEXT"
    mkdir -p "$CONTEXT/wheelhouse/deps" "$CONTEXT/wheelhouse/project"
    cp -p "$HERE/Dockerfile" "$HERE/entrypoint.sh" "$HERE/healthcheck.py" "$CONTEXT/"
    local f
    for f in "$HERE"/wheelhouse/deps/*.whl "$HERE"/wheelhouse/deps/requirements.txt \
             "$HERE"/wheelhouse/deps/requirements.lock; do
        ln "$f" "$CONTEXT/wheelhouse/deps/" 2>/dev/null || cp -p "$f" "$CONTEXT/wheelhouse/deps/"
    done
    for f in "$HERE"/wheelhouse/project/*.whl; do
        ln "$f" "$CONTEXT/wheelhouse/project/" 2>/dev/null || cp -p "$f" "$CONTEXT/wheelhouse/project/"
    done
}
step context make_context

# 4. the image. Without the buildx plugin a modern docker CLI still has the legacy builder
# (DOCKER_BUILDKIT=0); the Dockerfile works with either.
if ! docker buildx version >/dev/null 2>&1; then
    export DOCKER_BUILDKIT=0
fi
build_image() {
    local log_file="$HERE/.build/docker-build.log"
    if ! docker build --build-arg BASE_IMAGE="$BASE" \
            -t "$TAG" -f "$CONTEXT/Dockerfile" "$CONTEXT" > "$log_file" 2>&1; then
        tail -n 40 "$log_file" >&2
        die "docker build failed (full log: $log_file)"
    fi
    local cached steps
    cached="$(grep -c -e '---> Using cache' -e '^#[0-9]* CACHED' "$log_file" || true)"
    steps="$(grep -c -e '^Step [0-9]*/' -e '^#[0-9]* \[' "$log_file" || true)"
    log "docker build: $TAG from $BASE ($cached cached of $steps steps; log: $log_file)"
}
step image build_image

SIZE="$(docker image inspect -f '{{ .Size }}' "$TAG")"
log "timings:"
for t in "${TIMINGS[@]}"; do log "  $t"; done
log "  total      $((SECONDS - T0))s"
log "images:"
for img in "$BASE" "$TAG"; do
    if docker image inspect "$img" >/dev/null 2>&1; then
        log "  $(printf '%-24s %5d MB' "$img" $(($(docker image inspect -f '{{ .Size }}' "$img") / 1000000)))"
    fi
done
[ "$SIZE" -gt 0 ] || die "image $TAG has no size?"
