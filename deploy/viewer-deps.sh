#!/bin/sh
# The system packages of the viewer test (tests/test_recording_viewer.py): Xvfb and Mesa's
# software Vulkan driver, so that the real Rerun viewer renders without a display or a GPU.
# Installed with apt as root; elsewhere nothing is installed and the viewer test says why it
# is skipped.  Quiet when they are there already.
set -eu
need=""
command -v Xvfb >/dev/null 2>&1 || need="xvfb"
[ -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ] || need="$need mesa-vulkan-drivers"
[ -z "$need" ] && exit 0
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "viewer-deps: not root with apt-get: not installing$need (the viewer test will be skipped)" >&2
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get install -y -q $need >/dev/null 2>&1 \
    || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q $need >/dev/null; } \
    || echo "viewer-deps: apt-get could not install$need (the viewer test will be skipped)" >&2
