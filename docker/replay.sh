#!/usr/bin/env bash
# Replay the image without a Docker engine: the Dockerfile's install step (install.sh) into
# a clean venv, then the image's default command (entrypoint.sh api: a Ray head and the
# API on it, token authentication on), a health check on /readyz as the HEALTHCHECK does,
# one render through it, and a clean stop. tests/unit/test_docker.py runs it in CI.
#   docker/replay.sh [WORKDIR]
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
work="${1:-$(mktemp -d /tmp/tdr.XXXXXX)}"  # short: Ray's socket paths must stay < 108 bytes
prefix="$work/venv"
mkdir -p "$work/data" "$work/cache"

echo "== install.sh (the Dockerfile's RUN step)"
sh "$root/docker/install.sh" "$prefix" "$root"

port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
ray_port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
export TESSERA_PREFIX="$prefix" TESSERA_DATA_DIR="$work/data" TESSERA_CACHE_DIR="$work/cache"
export TESSERA_PORT="$port" RAY_PORT="$ray_port"
export RAY_AUTH_TOKEN="$(python3 -c 'import secrets; print(secrets.token_hex(32))')"
export RAY_TMPDIR="$work"

cleanup() {
    [ -n "${pid:-}" ] && kill -TERM "$pid" 2>/dev/null && wait "$pid" 2>/dev/null || true
    # only this replay's Ray processes (their command lines name its temp folder), not
    # another cluster on the machine as `ray stop` would
    pkill -TERM -f "$work/" 2>/dev/null || true
    sleep 2
    pkill -KILL -f "$work/" 2>/dev/null || true
}
trap cleanup EXIT

echo "== entrypoint.sh api (the image's CMD) on port $port, Ray on $ray_port"
sh "$root/docker/entrypoint.sh" api > "$work/api.log" 2>&1 &
pid=$!
health="import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:$port/readyz', timeout=4).status == 200 else 1)"
for _ in $(seq 120); do
    if "$prefix/bin/python" -c "$health" 2>/dev/null; then break; fi
    if ! kill -0 "$pid" 2>/dev/null; then cat "$work/api.log"; echo "the API exited"; exit 1; fi
    sleep 1
done
"$prefix/bin/python" -c "$health" || { cat "$work/api.log"; echo "/readyz never answered 200"; exit 1; }

echo "== a render through the Ray backend"
"$prefix/bin/python" - "$port" <<'PY'
import json, sys, urllib.request
port = sys.argv[1]
devices = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/v1/devices", timeout=10))["devices"]
assert devices and all(d["backend"] == "ray" for d in devices), devices
from importlib.resources import files
scene = json.loads(files("tessera.examples").joinpath("tiny.json").read_text())
req = urllib.request.Request(f"http://127.0.0.1:{port}/v1/render", data=json.dumps(scene).encode(),
                             headers={"content-type": "application/json", "accept": "image/png"})
png = urllib.request.urlopen(req, timeout=60).read()
assert png[:8] == b"\x89PNG\r\n\x1a\n", png[:16]
print(f"ok: {len(devices)} device(s) on the cluster, a {len(png)}-byte PNG")
PY
echo "== stop"
kill -TERM "$pid"
wait "$pid" || true
pid=
echo "replay ok"
