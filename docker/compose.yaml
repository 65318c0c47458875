# The API server on the Ray head and N Ray worker nodes:
#   export RAY_AUTH_TOKEN=$(ray get-auth-token --generate)   # or any long random string
#   docker compose -f docker/compose.yaml up --build --scale worker=3
# Every container presents the same token (Ray keeps token authentication on).
name: tessera

x-common: &common
  image: tessera:latest
  environment:
    RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN for the cluster}
  shm_size: 2gb  # Ray's object store lives in /dev/shm
  restart: unless-stopped

services:
  head:
    <<: *common
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["api"]
    ports:
      - "8000:8000"
    volumes:
      - data:/data
      - cache:/cache
    healthcheck:
      test: ["CMD", "python3", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4).status == 200 else 1)"]
      interval: 15s
      timeout: 5s
      start_period: 60s
      retries: 3

  worker:
    <<: *common
    command: ["worker"]
    environment:
      RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN for the cluster}
      RAY_HEAD: head:6379
    volumes:
      - cache:/cache  # compiled kernels shared by the workers of one host
    depends_on:
      head:
        condition: service_healthy

volumes:
  data:
  cache:
