# Tessera service image: PoCL from its wheel and Debian's (for CPUs newer than the wheel's
# LLVM: device/select.py renders through whichever builds), a non-root user, data and kernel-cache
# volumes, a health check on /readyz. Build from the repository root:
#   docker build -f docker/Dockerfile -t tessera .
# Run alone (local backend):  docker run -p 8000:8000 -v tessera-data:/data tessera serve --host 0.0.0.0 --data-dir /data
# On a Ray cluster:           docker compose -f docker/compose.yaml up --scale worker=N
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    TESSERA_PREFIX=/opt/tessera \
    TESSERA_DATA_DIR=/data \
    TESSERA_CACHE_DIR=/cache \
    PATH=/opt/tessera/bin:$PATH

# Only what the package is built from (no .venv, data or artifacts of a checkout).
COPY pyproject.toml setup.py README.md /src/
COPY service /src/service
COPY kernels /src/kernels
COPY clients /src/clients
COPY docker /src/docker
RUN apt-get update -qq \
    && apt-get install -y -qq --no-install-recommends pocl-opencl-icd \
    && rm -rf /var/lib/apt/lists/*
RUN sh /src/docker/install.sh /opt/tessera /src \
    && install -m 0755 /src/docker/entrypoint.sh /usr/local/bin/tessera-entrypoint \
    && useradd --create-home --uid 10001 tessera \
    && mkdir -p /data /cache && chown tessera:tessera /data /cache \
    && rm -rf /src

USER tessera
WORKDIR /home/tessera
VOLUME ["/data", "/cache"]
EXPOSE 8000 6379

HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python3", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4).status == 200 else 1)"]

ENTRYPOINT ["tessera-entrypoint"]
CMD ["api"]
