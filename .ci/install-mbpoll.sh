#!/usr/bin/env bash
# Install Debian's mbpoll (an independent Modbus client) for the Modbus tests. Idempotent: does
# nothing when mbpoll is already on PATH. Needs root (or sudo) and the Debian/Ubuntu archive.
set -euo pipefail
if command -v mbpoll >/dev/null 2>&1; then
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
if ! $SUDO apt-get install -y --no-install-recommends mbpoll; then
    $SUDO apt-get update
    $SUDO apt-get install -y --no-install-recommends mbpoll
fi
command -v mbpoll >/dev/null 2>&1
