#!/usr/bin/env bash
# Installs what the tests need beyond cargo, from Debian's packages:
# - Chromium and ChromeDriver for the station's browser test;
# - GStreamer's development files, base and good plugins and gst-launch-1.0 for the camera's
#   `gstreamer` feature (its build and its end-to-end test);
# - iproute2 (`ip netns`, veth pairs) for the two-host tests and `demo --two-hosts`.
# Idempotent: installs only what is missing.
set -euo pipefail
need=()
[ -x /usr/bin/chromedriver ] && [ -x /usr/bin/chromium ] || need+=(chromium chromium-driver)
if ! pkg-config --exists gstreamer-app-1.0 gstreamer-video-1.0 2>/dev/null \
    || ! command -v gst-launch-1.0 >/dev/null \
    || ! gst-inspect-1.0 jpegenc >/dev/null 2>&1; then
    need+=(pkg-config libgstreamer1.0-dev libgstreamer-plugins-base1.0-dev
        gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-tools)
fi
command -v ip >/dev/null || need+=(iproute2)
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ]; then
    echo "setup: missing ${need[*]}; run as root: apt-get install -y ${need[*]}" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq "${need[@]}" >/dev/null
test -x /usr/bin/chromedriver
pkg-config --exists gstreamer-app-1.0
echo "setup: installed ${need[*]}"
