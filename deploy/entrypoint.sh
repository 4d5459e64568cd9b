#!/bin/sh
# ENTRYPOINT of the swarmrt image: runs `swarmrt "$@"`.
# As PID 1 a process must reap orphans and its default signal actions do not apply (SIGTERM
# from `docker stop` would be ignored): put tini in front when the image has it. Under
# `docker run --init` (or compose `init: true`) docker-init is PID 1 already: exec directly.
if [ "$$" = 1 ] && command -v tini >/dev/null 2>&1; then
    exec tini -g -- swarmrt "$@"
fi
exec swarmrt "$@"
