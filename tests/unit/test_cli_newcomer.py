"""Command-line details a newcomer meets (issue 26), without a server: ``validate``,
``devices --local``, the device table of a Ray cluster, ``--server`` without a scheme,
cached jobs' progress, did-you-mean for unknown names."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import tessera.cli as cli
import tessera.cli.devices as devices_cli
from tessera.cli._remote import ProgressBar, server_url, tiles_text
from tessera.errors import SceneError
from tessera.examples import example_path
from tessera.scene import parse_scene


def main(capsys, *args: str) -> tuple[int, str, str]:
    try:
        status = cli.main(list(args))
    except SystemExit as e:
        status = int(e.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


def _spec() -> dict:
    return json.loads(example_path("spec").read_text())


# --------------------------------------------------------------------------- validate


def test_validate_accepts_a_good_scene(capsys, tmp_path: Path) -> None:
    path = tmp_path / "ok.json"
    path.write_text(json.dumps(_spec()))
    status, out, err = main(capsys, "validate", str(path))
    assert (status, err) == (0, "")
    assert out.strip() == f"{path}: ok"


def test_validate_prints_the_api_s_messages_by_path(capsys, tmp_path: Path) -> None:
    scene = _spec()
    scene["objects"][1]["radius"] = -1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(scene))
    broken = tmp_path / "broken.json"
    broken.write_text('{"image": ')
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps(_spec()))
    status, out, err = main(capsys, "validate", str(ok), str(bad), str(broken))
    assert status == 2
    assert f"{ok}: ok" in out
    assert f"{bad}: invalid (1 error)" in err
    assert "objects[1].radius: Input should be greater than 0" in err
    assert f"{broken}: invalid" in err and "malformed JSON" in err


def test_validate_applies_the_server_limits_and_names_the_setting(
    capsys, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TESSERA_LIMITS__MAX_OBJECTS", "2")
    path = tmp_path / "ok.json"
    path.write_text(json.dumps(_spec()))
    status, _, err = main(capsys, "validate", str(path))
    assert status == 2
    assert "above this server's limit of 2" in err and "TESSERA_LIMITS__MAX_OBJECTS" in err


def test_validate_a_missing_file(capsys, tmp_path: Path) -> None:
    status, _, err = main(capsys, "validate", str(tmp_path / "none.json"))
    assert status == 1 and "cannot read" in err


# --------------------------------------------------------------------------- devices


def test_devices_local_needs_no_server(capsys) -> None:
    status, out, _ = main(capsys, "devices", "--local", "--json", "--server", "http://127.0.0.1:9")
    assert status == 0
    devices = json.loads(out)["devices"]
    assert devices, "PoCL gives this machine at least one CPU device"
    assert [d["index"] for d in devices] == list(range(len(devices)))
    assert all({"name", "platform", "type", "driver", "left_out"} <= set(d) for d in devices)
    assert any(d["type"] == "cpu" and not d["left_out"] for d in devices)
    status, table, _ = main(capsys, "devices", "--local")
    assert status == 0 and devices[0]["name"] in table


class _FakeClient:
    def __init__(self, rows: list[dict]) -> None:
        self.rows = rows

    def __enter__(self) -> _FakeClient:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def devices(self) -> list:
        return [
            SimpleNamespace(
                raw=r,
                id=r["id"],
                type="cpu",
                healthy=True,
                tiles=3,
                busy_seconds=0.5,
                rays=10,
                name="pthread-EPYC",
                platform="PoCL",
                error=None,
            )
            for r in self.rows
        ]


def test_ray_devices_show_their_node(capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    rows = [
        {"id": 0, "backend": "ray", "host": "node-a", "node": "10.0.0.1"},
        {"id": 1, "backend": "ray", "host": "node-b", "node": "10.0.0.2"},
    ]
    monkeypatch.setattr(devices_cli, "client", lambda args: _FakeClient(rows))
    status, out, _ = main(capsys, "devices")
    assert status == 0
    lines = out.splitlines()
    assert "NODE" in lines[0]
    assert "node-a" in lines[1] and "node-b" in lines[2]  # identical models, told apart


def test_local_devices_table_has_no_node_column(capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    rows = [{"id": 0, "backend": "local", "node": "this-host"}]
    monkeypatch.setattr(devices_cli, "client", lambda args: _FakeClient(rows))
    status, out, _ = main(capsys, "devices")
    assert status == 0 and "NODE" not in out


# --------------------------------------------------------------------------- small things


@pytest.mark.parametrize(
    ("given", "url"),
    [
        ("127.0.0.1:8000", "http://127.0.0.1:8000"),
        ("localhost", "http://localhost"),
        ("https://render.example:443/", "https://render.example:443"),
        ("http://127.0.0.1:8000", "http://127.0.0.1:8000"),
    ],
)
def test_server_url(given: str, url: str) -> None:
    assert server_url(given) == url


def test_cached_job_progress_reads_as_cached() -> None:
    assert tiles_text(0, 0, True) == "from the result cache (no tiles rendered)"
    assert tiles_text(3, 12, False) == "3/12 tiles"
    assert tiles_text(0, 0, False) == "0/? tiles"
    bar = ProgressBar("j_x", stream=open("/dev/null", "w"))  # noqa: SIM115
    job = SimpleNamespace(
        status="done",
        progress=SimpleNamespace(tiles_done=0, tiles_total=0),
        raw={"cache_hit": True},
    )
    bar.update_job(job)
    line = bar.line()
    assert "from the result cache" in line and "100.0%" in line and "0/" not in line


def test_unknown_material_and_texture_names_get_a_did_you_mean() -> None:
    scene = _spec()
    scene["objects"][0]["material"] = "rde"
    with pytest.raises(SceneError) as e:
        parse_scene(scene)
    assert "unknown material 'rde'" in str(e.value) and "did you mean 'red'?" in str(e.value)
    scene = _spec()
    scene["textures"] = {"bricks": {"data": "AAAA"}}
    name = next(iter(scene["materials"]))
    scene["materials"][name]["texture"] = {"image": "brick"}
    with pytest.raises(SceneError) as e:
        parse_scene(scene)
    assert "unknown texture 'brick'" in str(e.value) and "did you mean 'bricks'?" in str(e.value)


# --------------------------------------------------------------------------- bench


@pytest.mark.parametrize(
    ("flags", "folder"),
    [
        ([], "artifacts/bench"),
        (["--quick"], "artifacts/bench-quick"),
        (["--quality"], "artifacts/quality"),
        (["--quality", "--quick"], "artifacts/quality-quick"),
        (["--scale"], "artifacts/scale"),
    ],
)
def test_bench_writes_under_artifacts_by_default(flags: list[str], folder: str) -> None:
    from tessera.cli.bench import default_out

    args = cli.build_parser(["bench"]).parse_args(["bench", *flags])
    assert args.out is None  # not given: the mode's folder under artifacts/
    assert default_out(args) == folder


def test_the_bench_plot_needs_nothing_beyond_a_plain_install() -> None:
    import tomllib

    root = Path(__file__).resolve().parents[2]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    assert any(d.replace(" ", "").startswith("matplotlib") for d in project["dependencies"])
    ignored = (root / ".gitignore").read_text().split()
    assert "/artifacts/" in ignored
