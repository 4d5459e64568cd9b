#!/usr/bin/env bash
# Debian packages the host's tests use beside the venv, installed when missing (run by
# `make test`): mesa-vulkan-drivers, the software Vulkan driver the headless Rerun viewer
# renders with (tests/test_telemetry.py::test_render_rrd_draws_the_whole_run, and the README's
# screenshot command). Without root or apt-get it says what to install and leaves; the test
# then skips with the same advice.
set -euo pipefail

if compgen -G "/usr/share/vulkan/icd.d/*.json" > /dev/null; then
    exit 0
fi
if [[ $(id -u) -ne 0 ]] || ! command -v apt-get > /dev/null; then
    echo "host-packages: no Vulkan driver and no root apt-get here: install mesa-vulkan-drivers" \
         "to run the headless render test (it is skipped without one)" >&2
    exit 0
fi
echo "host-packages: installing mesa-vulkan-drivers (the headless viewer's software Vulkan)" >&2
export DEBIAN_FRONTEND=noninteractive
if ! { apt-get update -qq && apt-get install -y -qq --no-install-recommends \
        mesa-vulkan-drivers > /dev/null; }; then
    echo "host-packages: apt-get could not install mesa-vulkan-drivers (see above); the" \
         "headless render test will be skipped" >&2
fi
