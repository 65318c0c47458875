#!/usr/bin/env bash
# Install the Debian packages Tessera's tests use for real when they are missing:
# chromium (browser tests of the web page) and povray (the peer renderer in the bench).
# Everything else (PoCL, OpenImageIO, ...) comes from PyPI into the virtual environment.
set -euo pipefail
need=()
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v povray >/dev/null 2>&1 || need+=(povray)
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "install-system-deps: missing ${need[*]} and cannot apt-get here (not root or no apt);" \
       "the browser tests will fail in CI without chromium" >&2
  exit 0
fi
echo "install-system-deps: apt-get install ${need[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null
apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
