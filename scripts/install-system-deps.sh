#!/usr/bin/env bash
# Install the Debian packages Tessera uses when they are missing.
#   install-system-deps.sh            everything: the runtime's and the tests'
#   install-system-deps.sh --runtime  only what rendering needs (make serve)
# Runtime: pocl-opencl-icd, Debian's PoCL. The PoCL wheel from PyPI (a main dependency)
# carries LLVM 14, which cannot build for CPUs newer than it (an AMD Zen 5 is "generic"
# to it: "unknown target CPU 'generic'"); Debian's PoCL picks a target it knows, and
# Tessera renders through whichever PoCL builds (service/tessera/device/select.py).
# Tests: chromium (browser tests of the web page) and povray (the peer renderer in the
# bench), postgresql (the job-store tests start a throwaway server: tessera/bench/pgtemp.py).
# Everything else (OpenImageIO, ...) comes from PyPI into the virtual environment.
set -euo pipefail
need=()
[ -e /etc/OpenCL/vendors/pocl.icd ] || need+=(pocl-opencl-icd)
if [ "${1:-}" != "--runtime" ]; then
  command -v chromium >/dev/null 2>&1 || need+=(chromium)
  command -v povray >/dev/null 2>&1 || need+=(povray)
  ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || need+=(postgresql)
fi
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "install-system-deps: missing ${need[*]} and cannot apt-get here (not root or no apt);" \
       "without pocl-opencl-icd a CPU newer than the PoCL wheel's LLVM cannot render," \
       "without chromium the browser tests fail in CI" >&2
  exit 0
fi
echo "install-system-deps: apt-get install ${need[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null
apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
