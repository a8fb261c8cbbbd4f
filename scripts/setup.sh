#!/usr/bin/env bash
# Installs what the tests need beyond cargo: Debian's Chromium and ChromeDriver for the station's
# browser test. Idempotent: does nothing when /usr/bin/chromedriver is already there.
set -euo pipefail
if [ -x /usr/bin/chromedriver ] && [ -x /usr/bin/chromium ]; then
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "setup: /usr/bin/chromedriver is missing; run as root: apt-get install -y chromium chromium-driver" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq chromium chromium-driver >/dev/null
test -x /usr/bin/chromedriver
echo "setup: installed $(/usr/bin/chromium --version) and $(/usr/bin/chromedriver --version | head -1)"
