#!/usr/bin/env bash
# Install Debian's chromium (a real headless browser) for the live view's browser tests
# (tests/tools/test_live_browser.py, slow stage). Idempotent: does nothing when chromium is
# already on PATH. Needs root (or sudo) and the Debian/Ubuntu archive; where it cannot run, the
# browser tests fail with this script's name in their message (they never skip).
set -euo pipefail
if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
if ! $SUDO apt-get install -y --no-install-recommends chromium; then
    $SUDO apt-get update
    $SUDO apt-get install -y --no-install-recommends chromium
fi
command -v chromium >/dev/null 2>&1
