#!/usr/bin/env sh
# The service image's install steps (docker/Dockerfile runs exactly this; CI replays it in
# a clean venv with docker/replay.sh, since no Docker engine runs there).
#   install.sh PREFIX SOURCE   ->  a venv at PREFIX with Tessera from SOURCE, Ray and psycopg
set -eu
prefix="$1"
src="$2"
python3 -m venv "$prefix"
"$prefix/bin/pip" install --quiet --no-cache-dir --upgrade pip
# PoCL comes from its wheel (pocl-binary-distribution, a main dependency); the Dockerfile
# adds Debian's PoCL beside it for CPUs that the wheel's LLVM 14 does not know.
"$prefix/bin/pip" install --quiet --no-cache-dir "$src[cluster,postgres]"
"$prefix/bin/tessera" --version
