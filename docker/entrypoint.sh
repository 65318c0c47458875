#!/usr/bin/env sh
# The image's entry point, one role per container (docker/compose.yaml):
#   entrypoint.sh api      the Ray head plus the HTTP API on it (--backend ray)
#   entrypoint.sh driver   another API server: a Ray node joining RAY_HEAD and the HTTP API
#                          on it, driving the same cluster (several replicas share the jobs
#                          through TESSERA_DATABASE_URL and TESSERA_SHARED_DIR)
#   entrypoint.sh worker   a Ray worker node joining RAY_HEAD (default head:6379)
#   entrypoint.sh ARGS...  tessera ARGS (e.g. serve: the local backend, no Ray)
# Ray keeps token authentication on: every container gets the same RAY_AUTH_TOKEN.
set -eu
bin="${TESSERA_PREFIX:-/opt/tessera}/bin"
ray_port="${RAY_PORT:-6379}"
case "${1:-api}" in
api)
    : "${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN (ray get-auth-token --generate) for every container}"
    "$bin/ray" start --head --port="$ray_port" --include-dashboard=false --disable-usage-stats
    exec "$bin/tessera" serve --host 0.0.0.0 --port "${TESSERA_PORT:-8000}" \
        --data-dir "${TESSERA_DATA_DIR:-/data}" --backend ray --ray-address "127.0.0.1:$ray_port"
    ;;
driver)
    : "${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN (the head's token) for every container}"
    "$bin/ray" start --address="${RAY_HEAD:-head:$ray_port}" --disable-usage-stats
    exec "$bin/tessera" serve --host 0.0.0.0 --port "${TESSERA_PORT:-8000}" \
        --data-dir "${TESSERA_DATA_DIR:-/data}" --backend ray --ray-address "${RAY_HEAD:-head:$ray_port}"
    ;;
worker)
    : "${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN (the head's token) for every container}"
    exec "$bin/ray" start --address="${RAY_HEAD:-head:$ray_port}" --block --disable-usage-stats
    ;;
*)
    exec "$bin/tessera" "$@"
    ;;
esac
