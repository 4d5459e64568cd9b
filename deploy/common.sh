# Shared by the deploy/build-*.sh scripts (sourced, not run). Set SCRIPT (the name logs carry)
# and HERE (this folder) before sourcing it.

log() { printf '[%s] %s\n' "$SCRIPT" "$*" >&2; }
die() { log "error: $*"; exit 1; }

# The docker CLI, and a daemon that answers.
require_docker() {
    command -v docker >/dev/null || die "docker CLI not found"
    docker info >/dev/null 2>&1 || die "cannot talk to the Docker daemon (docker info failed)"
}

# One build of a kind at a time: several engineers and test runs share this tree and the
# Docker daemon. Holds $HERE/.build/NAME.lock on fd 9 until the script exits.
one_build_at_a_time() {
    mkdir -p "$HERE/.build"
    exec 9>"$HERE/.build/$1.lock"
    if ! flock -n 9; then
        log "waiting for another $1 build to finish"
        flock 9
    fi
}
