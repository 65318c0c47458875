# Tessera service image: PoCL and OpenImageIO come from PyPI wheels, so the base needs only
# Python. Build from the repository root:  docker build -f docker/Dockerfile -t tessera .
# (Not built in CI: the CI machines have no Docker engine.)
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 TESSERA_DATA_DIR=/data TESSERA_CACHE_DIR=/cache
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY service ./service
COPY kernels ./kernels
COPY clients ./clients
RUN pip install . && useradd --create-home tessera && mkdir -p /data /cache && chown tessera /data /cache
USER tessera
EXPOSE 8000
VOLUME ["/data", "/cache"]
CMD ["tessera", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
