#!/usr/bin/env bash
# Build the base image swarmrt-base:bookworm locally, with no container registry:
# debootstrap a minimal Debian bookworm (python3 = 3.11) and `docker import` it.
#
# Why: on air-gapped machines (robot labs, this CI) `docker pull` is impossible, but a Debian
# mirror (or a local apt proxy/mirror) is reachable. The result is a stand-in for
# python:3.11-slim that deploy/Dockerfile accepts through --build-arg BASE_IMAGE=...
#
# Usage: deploy/build-base.sh [--force] [--no-upgrade] [--image NAME:TAG]
#   --force       rebuild even when the image exists and matches the recipe
#   --no-upgrade  skip applying bookworm-updates/bookworm-security after debootstrap
# Environment: DEBIAN_MIRROR (default: the mirror apt on this host uses),
#              DEBIAN_SECURITY_MIRROR, BASE_IMAGE (default swarmrt-base:bookworm).
# Needs root (debootstrap, chroot); installs debootstrap with apt-get when it is missing.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
BUILD_DIR="$HERE/.build"
ROOTFS="$BUILD_DIR/rootfs"
DEB_CACHE="$BUILD_DIR/debootstrap-cache"

IMAGE="${BASE_IMAGE:-swarmrt-base:bookworm}"
SUITE=bookworm
VARIANT=minbase
# python3-venv brings ensurepip (pip inside the venv), so python3-pip is not needed.
# passwd: useradd for the non-root user; tini: PID 1 (signal forwarding, zombie reaping).
INCLUDE="python3,python3-venv,ca-certificates,iproute2,iptables,procps,tini,passwd"
FORCE=0
UPGRADE=1

SCRIPT=build-base
# shellcheck source=deploy/common.sh
. "$HERE/common.sh"

while [ $# -gt 0 ]; do
    case "$1" in
        --force) FORCE=1 ;;
        --no-upgrade) UPGRADE=0 ;;
        --image) shift; IMAGE="${1:?--image needs NAME:TAG}" ;;
        -h|--help) sed -n '2,16p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown argument: $1" ;;
    esac
    shift
done

require_docker

one_build_at_a_time base

# The recipe hash goes into an image label: an image built from another recipe is rebuilt.
RECIPE="suite=$SUITE variant=$VARIANT include=$INCLUDE upgrade=$UPGRADE"
RECIPE_HASH="$(printf '%s' "$RECIPE" | sha256sum | cut -c1-16)"

if [ "$FORCE" = 0 ] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
    have="$(docker image inspect -f '{{ index .Config.Labels "org.swarmrt.base.recipe" }}' "$IMAGE" 2>/dev/null || true)"
    if [ "$have" = "$RECIPE_HASH" ]; then
        log "$IMAGE exists (recipe $RECIPE_HASH), skipping (use --force to rebuild)"
        exit 0
    fi
    log "$IMAGE exists but was built from another recipe (${have:-none} != $RECIPE_HASH): rebuilding"
fi

[ "$(id -u)" = 0 ] || die "debootstrap needs root (run as root or via sudo)"

# --- mirrors: the same Debian mirror apt on this host uses --------------------------------
# Prints the URI of the first enabled Debian archive source (not -security, not third party).
detect_mirror() {
    local f
    shopt -s nullglob
    # deb822 .sources files: stanzas with URIs:/Suites:
    for f in /etc/apt/sources.list.d/*.sources; do
        awk -v want="$1" '
            function flush() {
                if (uri != "" && enabled && types ~ /(^|[ \t])deb([ \t]|$)/) {
                    n = split(suites, s, /[ \t]+/)
                    for (i = 1; i <= n; i++) if (s[i] == want) { print uri; found = 1; exit }
                }
                uri = ""; suites = ""; types = ""; enabled = 1
            }
            BEGIN { enabled = 1 }
            /^[ \t]*#/ { next }
            /^[ \t]*$/ { flush(); next }
            tolower($1) == "types:"   { $1 = ""; types = $0 }
            tolower($1) == "uris:"    { uri = $2 }
            tolower($1) == "suites:"  { $1 = ""; suites = $0 }
            tolower($1) == "enabled:" { enabled = (tolower($2) != "no") }
            END { if (!found) flush() }
        ' "$f"
    done
    # one-line format: deb [options] URI SUITE COMPONENTS...
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [ -r "$f" ] || continue
        awk -v want="$1" '
            $1 == "deb" {
                i = 2
                if ($i ~ /^\[/) { while ($i !~ /\]$/ && i < NF) i++; i++ }
                if ($(i + 1) == want) { print $i; exit }
            }
        ' "$f"
    done
    shopt -u nullglob
}

MIRROR="${DEBIAN_MIRROR:-$(detect_mirror "$SUITE" | head -n1)}"
SECURITY_MIRROR="${DEBIAN_SECURITY_MIRROR:-$(detect_mirror "$SUITE-security" | head -n1)}"
if [ -z "$MIRROR" ]; then
    MIRROR=http://deb.debian.org/debian
    log "no Debian $SUITE source in /etc/apt/sources.list*: falling back to $MIRROR"
fi
: "${SECURITY_MIRROR:=${MIRROR%/debian}/debian-security}"
MIRROR="${MIRROR%/}"
SECURITY_MIRROR="${SECURITY_MIRROR%/}"
log "mirror: $MIRROR (security: $SECURITY_MIRROR)"

# --- tools -------------------------------------------------------------------------------
if ! command -v debootstrap >/dev/null; then
    command -v apt-get >/dev/null || die "debootstrap is missing and there is no apt-get to install it"
    log "installing debootstrap"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null
fi
KEYRING=/usr/share/keyrings/debian-archive-keyring.gpg
if [ ! -r "$KEYRING" ] && command -v apt-get >/dev/null; then
    log "installing debian-archive-keyring"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debian-archive-keyring >/dev/null || true
fi
KEYRING_ARGS=()
[ -r "$KEYRING" ] && KEYRING_ARGS=(--keyring="$KEYRING")

# --- rootfs --------------------------------------------------------------------------------
# Unmount whatever debootstrap/chroot left mounted under the rootfs (deepest first), then
# delete it without ever crossing into a still-mounted file system (host /proc, /dev ...).
cleanup_rootfs() {
    [ -e "$ROOTFS" ] || return 0
    local m
    for m in $(awk -v r="$ROOTFS" '$2 == r || index($2, r "/") == 1 { print $2 }' /proc/mounts | sort -r); do
        umount "$m" 2>/dev/null || umount -l "$m" || true
    done
    rm -rf --one-file-system "$ROOTFS"
}
on_exit() {
    local rc=$?
    if [ "$rc" != 0 ]; then
        log "failed (exit $rc): removing the half-built rootfs"
    fi
    cleanup_rootfs || log "warning: could not remove $ROOTFS completely"
}
trap on_exit EXIT

mkdir -p "$BUILD_DIR" "$DEB_CACHE"
if [ -e "$ROOTFS" ]; then
    log "removing a leftover rootfs from an earlier run"
    cleanup_rootfs
fi

T0=$SECONDS
log "debootstrap --variant=$VARIANT $SUITE (include: $INCLUDE)"
debootstrap --variant="$VARIANT" --arch=amd64 --include="$INCLUDE" \
    --cache-dir="$DEB_CACHE" "${KEYRING_ARGS[@]}" \
    "$SUITE" "$ROOTFS" "$MIRROR" > "$BUILD_DIR/debootstrap.log" 2>&1 || {
    tail -n 30 "$BUILD_DIR/debootstrap.log" >&2
    [ -f "$ROOTFS/debootstrap/debootstrap.log" ] && tail -n 30 "$ROOTFS/debootstrap/debootstrap.log" >&2
    die "debootstrap failed (full log: $BUILD_DIR/debootstrap.log)"
}
log "debootstrap done in $((SECONDS - T0))s"

# apt sources of the image: the same mirrors, with updates and security.
cat > "$ROOTFS/etc/apt/sources.list" <<EOF
deb $MIRROR $SUITE main
deb $MIRROR $SUITE-updates main
deb $SECURITY_MIRROR $SUITE-security main
EOF

# Keep the image slim, now and for packages installed later in derived images
# (the same rules as Debian's official slim images).
cat > "$ROOTFS/etc/dpkg/dpkg.cfg.d/01-swarmrt-slim" <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/groff/*
path-exclude /usr/share/info/*
path-exclude /usr/share/lintian/*
path-exclude /usr/share/linda/*
path-exclude /usr/share/locale/*
EOF
cat > "$ROOTFS/etc/apt/apt.conf.d/01-swarmrt-slim" <<'EOF'
APT::Install-Recommends "false";
APT::Install-Suggests "false";
Acquire::Languages "none";
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
Dir::Cache::pkgcache "";
Dir::Cache::srcpkgcache "";
EOF

if [ "$UPGRADE" = 1 ]; then
    T1=$SECONDS
    log "applying $SUITE-updates and $SUITE-security"
    cp -L /etc/resolv.conf "$ROOTFS/etc/resolv.conf" 2>/dev/null || true
    mount -t proc proc "$ROOTFS/proc"
    {
        chroot "$ROOTFS" apt-get update -q &&
        DEBIAN_FRONTEND=noninteractive chroot "$ROOTFS" apt-get -y -q \
            -o Dpkg::Options::=--force-confdef -o Dpkg::Options::=--force-confold upgrade
    } > "$BUILD_DIR/upgrade.log" 2>&1 || {
        tail -n 30 "$BUILD_DIR/upgrade.log" >&2
        die "apt-get upgrade in the rootfs failed (full log: $BUILD_DIR/upgrade.log)"
    }
    umount "$ROOTFS/proc"
    log "upgrade done in $((SECONDS - T1))s"
fi

# Slim down: apt caches and lists, docs, man pages, locales, logs; no host identity.
chroot "$ROOTFS" apt-get clean
rm -rf "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/var/cache/apt/* "$ROOTFS"/var/cache/debconf/*-old \
       "$ROOTFS"/var/lib/dpkg/*-old "$ROOTFS"/debootstrap
find "$ROOTFS/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete
find "$ROOTFS/usr/share/doc" -mindepth 1 -type d -empty -delete
rm -rf "$ROOTFS"/usr/share/man/* "$ROOTFS"/usr/share/info/* "$ROOTFS"/usr/share/groff/* \
       "$ROOTFS"/usr/share/lintian/* "$ROOTFS"/usr/share/locale/*
find "$ROOTFS/var/log" -type f -delete
rm -rf "$ROOTFS"/tmp/* "$ROOTFS"/var/tmp/* "$ROOTFS"/root/.cache
: > "$ROOTFS/etc/resolv.conf"   # Docker provides resolv.conf, hosts and hostname at run time
: > "$ROOTFS/etc/hostname"
rm -f "$ROOTFS/etc/machine-id" "$ROOTFS/var/lib/dbus/machine-id"

PY_VERSION="$(chroot "$ROOTFS" python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
[ "$PY_VERSION" = 3.11 ] || die "the rootfs has python $PY_VERSION, expected 3.11"
chroot "$ROOTFS" python3 -c 'import ensurepip, venv' || die "python3-venv/ensurepip missing in the rootfs"

log "importing into $IMAGE"
T2=$SECONDS
# /dev, /proc and /sys are provided by the container runtime: leave them empty in the image.
tar --numeric-owner --xattrs -C "$ROOTFS" \
    --exclude=./dev/* --exclude=./proc/* --exclude=./sys/* -c . |
    docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'CMD ["/bin/bash"]' \
        --change "LABEL org.swarmrt.base.recipe=$RECIPE_HASH" \
        --change "LABEL org.swarmrt.base.mirror=$MIRROR" \
        --change "LABEL org.opencontainers.image.description=\"Debian $SUITE $VARIANT + python3 (debootstrap, docker import)\"" \
        --message "deploy/build-base.sh: debootstrap $SUITE from $MIRROR" \
        - "$IMAGE" >/dev/null
log "import done in $((SECONDS - T2))s"

SIZE="$(docker image inspect -f '{{ .Size }}' "$IMAGE")"
log "built $IMAGE: $((SIZE / 1000000)) MB, python $PY_VERSION, total $((SECONDS - T0))s"
