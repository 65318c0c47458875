# Two API replicas on one PostgreSQL job store and one shared results volume, behind a
# load balancer, driving one Ray cluster (the head, the second replica's node, N workers):
#   export RAY_AUTH_TOKEN=$(ray get-auth-token --generate)   # or any long random string
#   docker compose -f docker/compose.yaml up --build --scale worker=3
# http://localhost:8080 is the load balancer; :8000 and :8001 are the replicas themselves.
# Every Tessera container presents the same Ray token (Ray keeps token authentication on).
name: tessera

x-common: &common
  image: tessera:latest
  environment:
    RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN for the cluster}
  shm_size: 2gb  # Ray's object store lives in /dev/shm
  restart: unless-stopped

# What both API replicas share: the job store and the results folder (docs/cluster.md).
x-api-env: &api-env
  RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN for the cluster}
  TESSERA_DATABASE_URL: postgresql://tessera:${POSTGRES_PASSWORD:-tessera}@postgres:5432/tessera
  TESSERA_SHARED_DIR: /shared

x-readyz: &readyz
  test: ["CMD", "python3", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4).status == 200 else 1)"]
  interval: 15s
  timeout: 5s
  start_period: 60s
  retries: 3

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: tessera
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-tessera}
      POSTGRES_DB: tessera
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "tessera", "-d", "tessera"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  head:  # API replica 1 on the Ray head
    <<: *common
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["api"]
    environment: *api-env
    ports:
      - "8000:8000"
    volumes:
      - data:/data
      - shared:/shared
      - cache:/cache
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck: *readyz

  api2:  # API replica 2: a Ray node of its own and a second driver of the same cluster
    <<: *common
    command: ["driver"]
    environment:
      <<: *api-env
      RAY_HEAD: head:6379
    ports:
      - "8001:8000"
    volumes:
      - shared:/shared
      - cache:/cache
    depends_on:
      postgres:
        condition: service_healthy
      head:
        condition: service_healthy
    healthcheck: *readyz

  lb:  # any HTTP load balancer will do: nginx over both replicas, SSE unbuffered
    image: nginx:1.27
    volumes:
      - ./nginx.conf:/etc/nginx/conf.d/default.conf:ro
    ports:
      - "8080:80"
    depends_on:
      head:
        condition: service_healthy
    restart: unless-stopped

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
  shared:
  cache:
  pgdata:
