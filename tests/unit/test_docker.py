"""docker/: what can be checked without a Docker engine (none runs on these machines).

* The Dockerfile's promises, read from its instructions: a non-root user, a health check
  on /readyz, data and cache volumes, the install done by docker/install.sh (the script
  the replay runs too), the entry point script.
* compose.yaml parsed with a YAML loader and checked against what ``docker compose up
  --scale worker=N`` needs: a head with the API and its port, workers with no fixed host
  port or container name, the same Ray token for every Tessera container; and two API
  replicas on one PostgreSQL service and one shared results volume, behind nginx.
* The shell scripts parse (``sh -n``).
* docker/replay.sh: the Dockerfile's install step into a clean venv, then the image's
  default command (a Ray head and the API on it), /readyz and one render. It installs the
  package with its dependencies (about a minute), so it runs in CI (``CI=true``) or when
  ``TESSERA_DOCKER_REPLAY=1``; elsewhere it is skipped, saying so.
"""

from __future__ import annotations

import os
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined."""
    out: list[tuple[str, str]] = []
    text = (DOCKER / "Dockerfile").read_text()
    logical = ""
    for line in text.splitlines():
        if line.strip().startswith("#") and not logical:
            continue
        logical += line.rstrip("\\").strip() + " "
        if line.rstrip().endswith("\\"):
            continue
        if logical.strip():
            word, _, rest = logical.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
        logical = ""
    return out


def test_dockerfile_runs_as_a_user_with_health_check_and_volumes() -> None:
    ins = instructions()
    kinds = [k for k, _ in ins]
    assert kinds[0] == "FROM"
    users = [a for k, a in ins if k == "USER"]
    assert users and users[-1] not in ("root", "0"), "the image must not run as root"
    health = " ".join(a for k, a in ins if k == "HEALTHCHECK")
    assert "/readyz" in health, "the health check must ask /readyz"
    volumes = " ".join(a for k, a in ins if k == "VOLUME")
    assert '"/data"' in volumes and '"/cache"' in volumes
    runs = " ".join(a for k, a in ins if k == "RUN")
    assert "docker/install.sh" in runs, "the install must be the script the replay runs"
    assert "tessera-entrypoint" in " ".join(a for k, a in ins if k == "ENTRYPOINT")
    env = " ".join(a for k, a in ins if k == "ENV")
    assert "TESSERA_DATA_DIR=/data" in env and "TESSERA_CACHE_DIR=/cache" in env
    for k, a in ins:  # every COPY source exists in the repository
        if k == "COPY":
            *sources, _dest = shlex.split(a)
            for src in sources:
                assert (ROOT / src).exists(), f"COPY {src}: not in the repository"


def test_compose_file_scales_workers_and_shares_the_token() -> None:
    yaml = pytest.importorskip("yaml", reason="PyYAML comes with the test and cluster extras")
    doc = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = doc["services"]
    assert set(services) >= {"head", "worker"}
    head, worker = services["head"], services["worker"]
    assert head["command"] == ["api"] and worker["command"] == ["worker"]
    assert any(str(p).endswith(":8000") for p in head["ports"]), head["ports"]
    assert "ports" not in worker and "container_name" not in worker, "workers must scale"
    assert (ROOT / head["build"]["context"].replace("..", ".")).exists()
    assert (ROOT / head["build"]["dockerfile"]).exists()
    assert "/readyz" in " ".join(head["healthcheck"]["test"])
    assert worker["depends_on"]["head"]["condition"] == "service_healthy"
    for name, svc in services.items():
        for vol in svc.get("volumes", []):
            src = vol.split(":")[0]
            assert src in doc["volumes"] or (DOCKER / src).exists(), f"{name}: volume {vol}"
        if svc.get("image") != "tessera:latest":
            continue  # PostgreSQL, the load balancer
        token = svc["environment"]["RAY_AUTH_TOKEN"]
        assert token.startswith("${RAY_AUTH_TOKEN"), f"{name}: every container needs the token"
    assert worker["environment"]["RAY_HEAD"].startswith("head:")


def test_compose_file_runs_two_api_replicas_on_one_postgres() -> None:
    yaml = pytest.importorskip("yaml", reason="PyYAML comes with the test and cluster extras")
    doc = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = doc["services"]
    pg = services["postgres"]
    assert pg["image"].startswith("postgres:") and "pg_isready" in pg["healthcheck"]["test"]
    assert any(v.endswith(":/var/lib/postgresql/data") for v in pg["volumes"])
    replicas = {n: s for n, s in services.items() if s.get("command") in (["api"], ["driver"])}
    assert len(replicas) == 2, list(replicas)
    urls = {s["environment"]["TESSERA_DATABASE_URL"] for s in replicas.values()}
    assert len(urls) == 1 and "@postgres:5432/" in urls.pop()
    for name, svc in replicas.items():
        assert svc["depends_on"]["postgres"]["condition"] == "service_healthy", name
        shared = svc["environment"]["TESSERA_SHARED_DIR"]
        assert any(v == f"shared:{shared}" for v in svc["volumes"]), f"{name}: no shared results"
        assert "/readyz" in " ".join(svc["healthcheck"]["test"])
        assert any(str(p).endswith(":8000") for p in svc["ports"])
    assert replicas["api2"]["environment"]["RAY_HEAD"].startswith("head:")
    conf = (DOCKER / "nginx.conf").read_text()
    assert "server head:8000" in conf and "server api2:8000" in conf
    assert "proxy_buffering off" in conf  # SSE streams through the balancer
    entry = (DOCKER / "entrypoint.sh").read_text()
    assert "driver)" in entry


@pytest.mark.parametrize("script", ["install.sh", "entrypoint.sh", "replay.sh"])
def test_scripts_parse(script: str) -> None:
    shell = "bash" if script == "replay.sh" else "sh"
    r = subprocess.run([shell, "-n", str(DOCKER / script)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_replay_the_image_without_docker(tmp_path_factory: pytest.TempPathFactory) -> None:
    if not (os.environ.get("CI") == "true" or os.environ.get("TESSERA_DOCKER_REPLAY") == "1"):
        pytest.skip(
            "installs the package into a fresh venv (~1 min): runs in CI (CI=true) "
            "or with TESSERA_DOCKER_REPLAY=1"
        )
    work = Path(
        subprocess.run(
            ["mktemp", "-d", "/tmp/tdr.XXXXXX"], capture_output=True, text=True, check=True
        ).stdout.strip()
    )
    try:
        r = subprocess.run(
            ["bash", str(DOCKER / "replay.sh"), str(work)],
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert r.returncode == 0 and "replay ok" in r.stdout, r.stdout[-4000:] + r.stderr[-4000:]
    finally:
        subprocess.run(["rm", "-rf", str(work)])
