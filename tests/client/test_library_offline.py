"""The client library without a server: httpx.MockTransport plays the contract.

These check what a live server cannot be made to do on demand (a 429 with a given
``Retry-After``, a dropped event stream, bytes split at awkward places) and the public
surface itself. Everything that *can* be checked against the real service is, in
``test_library_live.py``.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import httpx
import pytest
import tessera_client as tc
from tessera_client import _client as client_module

SCENE: dict[str, Any] = {
    "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
    "image": {"width": 8, "height": 6},
    "objects": [{"type": "sphere", "radius": 1}],
}


def job_json(job_id: str = "j_1", status: str = "queued", **extra: Any) -> dict[str, Any]:
    """A Job object as the contract writes it."""
    job = {
        "id": job_id,
        "name": None,
        "batch": None,
        "index": 0,
        "status": status,
        "priority": 0,
        "format": "png",
        "created_at": "2024-05-01T12:00:00Z",
        "started_at": None,
        "finished_at": None,
        "progress": {"tiles_done": 0, "tiles_total": 4},
        "error": None,
        "stats": None,
        "width": 8,
        "height": 6,
        "links": {"self": f"/v1/jobs/{job_id}"},
    }
    job.update(extra)
    return job


def sse(event: str, data: Any) -> bytes:
    return f"event: {event}\ndata: {json.dumps(data)}\n\n".encode()


@pytest.fixture
def sleeps(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """Record the client's back-off sleeps instead of sleeping."""
    recorded: list[float] = []

    async def fake_async_sleep(seconds: float) -> None:
        recorded.append(seconds)

    monkeypatch.setattr(client_module.time, "sleep", recorded.append)
    monkeypatch.setattr(client_module.asyncio, "sleep", fake_async_sleep)
    return recorded


def make_client(handler: Any, **kwargs: Any) -> tc.Client:
    return tc.Client("http://tessera.test", transport=httpx.MockTransport(handler), **kwargs)


# --------------------------------------------------------------------------- surface


def test_all_is_sorted_and_complete() -> None:
    assert tc.__all__ == sorted(tc.__all__)
    for name in tc.__all__:
        assert hasattr(tc, name), name
    public = {n for n in dir(tc) if not n.startswith("_")}
    assert public - set(tc.__all__) == set(), "public names missing from __all__"


def test_public_classes_live_in_the_package() -> None:
    assert tc.Client.__module__ == "tessera_client"
    assert tc.SceneRejected.__module__ == "tessera_client"


def test_exception_tree() -> None:
    assert issubclass(tc.SceneRejected, tc.APIError)
    assert issubclass(tc.LimitExceeded, tc.SceneRejected)
    assert issubclass(tc.APIError, tc.TesseraClientError)
    assert issubclass(tc.RequestTimeout, tc.TransportError)
    assert issubclass(tc.WaitTimeout, TimeoutError)
    assert issubclass(tc.JobFailed, tc.JobError)


def test_options_are_keyword_only() -> None:
    with pytest.raises(TypeError):
        tc.Client("http://x", "token")  # type: ignore[misc]
    c = make_client(lambda r: httpx.Response(200))
    with pytest.raises(TypeError):
        c.render(SCENE, "png")  # type: ignore[misc]


def test_works_without_the_renderer_package(tmp_path: Path) -> None:
    """tessera_client must import and talk without ``tessera`` (the renderer) importable."""
    code = textwrap.dedent(
        """
        import sys, importlib.abc
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "tessera" or name.startswith("tessera."):
                    raise ImportError("blocked: " + name)
        sys.meta_path.insert(0, Block())
        import httpx, tessera_client as tc
        def handler(request):
            body = {"jobs": [{"id": "j_1", "status": "queued"}], "ids": ["j_1"]}
            return httpx.Response(202, json=body)
        c = tc.Client("http://x", transport=httpx.MockTransport(handler))
        job = c.submit({"camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]}})
        assert job.id == "j_1" and job.status == "queued"
        assert not any(m == "tessera" or m.startswith("tessera.") for m in sys.modules)
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# --------------------------------------------------------------------------- SSE parser


def test_sse_decoder_rules() -> None:
    stream = (
        b": keep-alive comment\r\n"
        b'event: status\r\ndata: {"a": 1}\r\n\r\n'
        b"data: line one\rdata: line two\r\r"  # CR line ends; default event "message"
        b"id: 7\nevent: tile\ndata:no-space\nretry: 1500\n\n"
        b"event: empty\n\n"  # no data: not dispatched
        b"event: done\ndata: caf\xc3\xa9\n\n"
        b"event: unterminated\ndata: dropped"  # no blank line before EOF: discarded
    )
    expected = [
        tc.ServerSentEvent("status", '{"a": 1}', None, None),
        tc.ServerSentEvent("message", "line one\nline two", None, None),
        tc.ServerSentEvent("tile", "no-space", "7", 1500),
        tc.ServerSentEvent("done", "café", "7", 1500),
    ]
    whole = tc.SSEDecoder()
    assert whole.feed(stream) + whole.close() == expected
    # Any split of the bytes gives the same events: inside a CRLF, inside UTF-8, ...
    bytewise = tc.SSEDecoder()
    events = []
    for i in range(len(stream)):
        events += bytewise.feed(stream[i : i + 1])
    assert events + bytewise.close() == expected


# --------------------------------------------------------------------------- retries


def test_retry_on_429_honours_retry_after(sleeps: list[float]) -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(json.loads(request.content))
        if len(calls) < 3:
            return httpx.Response(
                429,
                headers={"Retry-After": "2"},
                json={"error": {"code": "queue_full", "message": "queue full", "errors": []}},
            )
        return httpx.Response(202, json={"jobs": [job_json()], "ids": ["j_1"]})

    job = make_client(handler).submit(SCENE)
    assert job.id == "j_1"
    assert sleeps == [2.0, 2.0]
    # The same client_token every time: the server sees one submit, retried.
    tokens = {c["client_token"] for c in calls}
    assert len(tokens) == 1 and tokens != {None}


def test_retry_backoff_without_retry_after_then_gives_up(sleeps: list[float]) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(
            503, json={"error": {"code": "unavailable", "message": "engine starting", "errors": []}}
        )

    client = make_client(handler, retry=tc.Retry(total=3, backoff=0.5, jitter=0))
    with pytest.raises(tc.ServerError) as info:
        client.render(SCENE)
    assert sleeps == [0.5, 1.0, 2.0]
    assert info.value.status_code == 503
    assert "engine starting" in str(info.value)


def test_retry_after_http_date_and_too_long(sleeps: list[float]) -> None:
    responses = [
        httpx.Response(429, headers={"Retry-After": "Wed, 21 Oct 2015 07:28:00 GMT"}),
        httpx.Response(429, headers={"Retry-After": "3600"}),
    ]

    client = make_client(lambda r: responses.pop(0), retry=tc.Retry(max_retry_after=60))
    with pytest.raises(tc.QueueFull) as info:
        client.submit(SCENE)
    assert sleeps == [0.0]  # a date in the past: retry at once; an hour: give up
    assert info.value.retry_after == 3600.0


def test_no_retry_when_disabled(sleeps: list[float]) -> None:
    client = make_client(lambda r: httpx.Response(429, headers={"Retry-After": "1"}), retry=0)
    with pytest.raises(tc.QueueFull):
        client.submit(SCENE)
    assert sleeps == []


def test_connect_errors_are_retried_read_timeouts_on_post_are_not(sleeps: list[float]) -> None:
    attempts = {"n": 0}

    def flaky(request: httpx.Request) -> httpx.Response:
        attempts["n"] += 1
        if attempts["n"] == 1:
            raise httpx.ConnectError("refused", request=request)
        return httpx.Response(200, json={"devices": []})

    assert make_client(flaky, retry=tc.Retry(jitter=0)).devices() == []
    assert sleeps == [0.5]

    def slow(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("slow", request=request)

    with pytest.raises(tc.RequestTimeout):
        make_client(slow).render(SCENE)
    assert sleeps == [0.5]


def test_async_retry_on_429(sleeps: list[float]) -> None:
    responses = [
        httpx.Response(429, headers={"Retry-After": "1.5"}),
        httpx.Response(200, content=b"PNG", headers={"X-Rays": "48", "X-Cache": "miss"}),
    ]

    async def handler(request: httpx.Request) -> httpx.Response:
        return responses.pop(0)

    async def main() -> tc.RenderResult:
        async with tc.AsyncClient("http://t", transport=httpx.MockTransport(handler)) as c:
            return await c.render_result(SCENE)

    result = asyncio.run(main())
    assert result.data == b"PNG" and result.rays == 48 and result.cache_hit is False
    assert sleeps == [1.5]


# --------------------------------------------------------------------------- errors, token


def test_scene_rejected_carries_field_paths() -> None:
    body = {
        "error": {
            "code": "scene_invalid",
            "message": "invalid scene",
            "errors": [{"path": "objects[0].radius", "message": "Input should be greater than 0"}],
        }
    }
    client = make_client(lambda r: httpx.Response(422, json=body))
    with pytest.raises(tc.SceneRejected) as info:
        client.render(SCENE)
    err = info.value
    assert err.status_code == 422 and err.code == "scene_invalid"
    assert err.errors == [tc.FieldError("objects[0].radius", "Input should be greater than 0")]
    assert "objects[0].radius: Input should be greater than 0" in str(err)


def test_error_without_contract_body() -> None:
    client = make_client(lambda r: httpx.Response(502, text="Bad Gateway from a proxy"))
    with pytest.raises(tc.ServerError, match="Bad Gateway from a proxy"):
        client.devices()


def test_bearer_token_and_env(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append((str(request.url), request.headers.get("authorization")))
        return httpx.Response(200, json={"devices": []})

    make_client(handler, token="s3cret").devices()
    monkeypatch.setenv("TESSERA_TOKEN", "from-env")
    monkeypatch.setenv("TESSERA_SERVER", "http://env.test:9000/")
    tc.Client(transport=httpx.MockTransport(handler)).devices()
    assert seen == [
        ("http://tessera.test/v1/devices", "Bearer s3cret"),
        ("http://env.test:9000/v1/devices", "Bearer from-env"),
    ]


# --------------------------------------------------------------------------- scenes


def test_scene_inputs(tmp_path: Path) -> None:
    bodies: list[Any] = []

    def handler(request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content)
        bodies.append(body)
        n = len(body.get("scenes", [None]))
        jobs = [job_json(f"j_{i}", index=i) for i in range(n)]
        return httpx.Response(202, json={"jobs": jobs, "ids": [j["id"] for j in jobs]})

    path = tmp_path / "scene.json"
    path.write_text(json.dumps(SCENE))
    client = make_client(handler)
    assert isinstance(client.submit(SCENE), tc.Job)
    assert isinstance(client.submit(path), tc.Job)
    assert isinstance(client.submit(str(path)), tc.Job)
    assert isinstance(client.submit(json.dumps(SCENE)), tc.Job)
    jobs = client.submit([SCENE, path], priority=3, name="batch", format="exr")
    assert [j.id for j in jobs] == ["j_0", "j_1"]
    for body in bodies[:4]:
        assert body["scene"] == SCENE
    assert bodies[4]["scenes"] == [SCENE, SCENE]
    assert bodies[4]["priority"] == 3 and bodies[4]["name"] == "batch"
    assert bodies[4]["format"] == "exr"


def test_scene_model_input() -> None:
    scene_module = pytest.importorskip("tessera.scene")
    model = scene_module.parse_scene(SCENE)
    bodies: list[Any] = []

    def handler(request: httpx.Request) -> httpx.Response:
        bodies.append(json.loads(request.content))
        return httpx.Response(200, content=b"img")

    make_client(handler).render(model)
    # What was sent is the same scene: it validates back into an equal model.
    assert scene_module.parse_scene(bodies[0]) == model


def test_bad_scene_file_is_reported_like_the_server(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"camera": ')
    client = make_client(lambda r: pytest.fail("nothing should be sent"))
    with pytest.raises(tc.SceneRejected, match="malformed JSON in .*bad.json"):
        client.submit(bad)
    with pytest.raises(FileNotFoundError):
        client.submit(tmp_path / "missing.json")


# --------------------------------------------------------------------------- jobs, events


def test_events_and_wait_follow_the_stream() -> None:
    stream = (
        b": hello\n\n"
        + sse("status", job_json(status="running"))
        + sse(
            "tile",
            {"x": 0, "y": 0, "w": 4, "h": 3, "tiles_done": 1, "tiles_total": 4, "device": "cpu0"},
        )
        + sse("mystery", {"ignored": True})
        + sse("done", job_json(status="done", progress={"tiles_done": 4, "tiles_total": 4}))
    )

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path.endswith("/events"):
            assert request.headers["accept"] == "text/event-stream"
            return httpx.Response(
                200, content=stream, headers={"content-type": "text/event-stream"}
            )
        if request.url.path.endswith("/image"):
            return httpx.Response(
                200, content=b"partial" if request.url.params.get("partial") else b"final"
            )
        return httpx.Response(200, json=job_json())

    client = make_client(handler)
    job = client.get_job("j_1")
    events = list(job.events())
    assert [e.type for e in events] == ["status", "tile", "done"]
    tile = events[1]
    assert isinstance(tile, tc.TileEvent) and (tile.w, tile.h, tile.device) == (4, 3, "cpu0")
    assert job.status == "done" and job.progress.fraction == 1.0
    job2 = client.get_job("j_1")
    assert job2.wait(timeout=5) is job2 and job2.ok
    assert job2.image() == b"final" and job2.image(partial=True) == b"partial"


def test_dropped_stream_is_resumed_from_the_job_state(sleeps: list[float]) -> None:
    states = iter([job_json(status="running"), job_json(status="failed", error="device lost")])

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path.endswith("/events"):  # closes before "done", every time
            return httpx.Response(200, content=sse("status", job_json(status="running")))
        return httpx.Response(200, json=next(states))

    job = make_client(handler).wait_job("j_1")
    assert job.status == "failed" and job.error == "device lost"
    with pytest.raises(tc.JobFailed, match="device lost"):
        job.raise_for_status()


def test_wait_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path.endswith("/events"):
            raise httpx.ReadTimeout("silence", request=request)
        return httpx.Response(200, json=job_json(status="running"))

    with pytest.raises(tc.WaitTimeout) as info:
        make_client(handler).wait_job("j_1", timeout=0.2)
    assert info.value.job.status == "running"


def test_async_job_flow() -> None:
    stream = sse("status", job_json(status="running")) + sse("done", job_json(status="done"))

    async def handler(request: httpx.Request) -> httpx.Response:
        if request.method == "POST":
            return httpx.Response(202, json={"jobs": [job_json()], "ids": ["j_1"]})
        if request.url.path.endswith("/events"):
            return httpx.Response(200, content=stream)
        if request.method == "DELETE":
            return httpx.Response(
                409, json={"error": {"code": "conflict", "message": "already done", "errors": []}}
            )
        return httpx.Response(200, json=job_json(status="done"))

    async def main() -> None:
        async with tc.AsyncClient("http://t", transport=httpx.MockTransport(handler)) as c:
            job = await c.submit(SCENE)
            assert isinstance(job, tc.AsyncJob)
            kinds = [e.type async for e in job.events()]
            assert kinds == ["status", "done"] and job.status == "done"
            assert (await job.wait(timeout=5)).ok
            with pytest.raises(tc.Conflict, match="already done"):
                await job.cancel()

    asyncio.run(main())


def test_list_and_iter_jobs() -> None:
    all_jobs = [job_json(f"j_{i}") for i in range(5)]

    def handler(request: httpx.Request) -> httpx.Response:
        p = request.url.params
        limit, offset = int(p["limit"]), int(p["offset"])
        assert p.get("status") == "queued"
        page = all_jobs[offset : offset + limit]
        return httpx.Response(
            200, json={"jobs": page, "total": len(all_jobs), "limit": limit, "offset": offset}
        )

    client = make_client(handler)
    page = client.list_jobs(status="queued", limit=2)
    assert page.total == 5 and [j.id for j in page.jobs] == ["j_0", "j_1"]
    assert [j.id for j in client.iter_jobs(status="queued", page_size=2)] == [
        f"j_{i}" for i in range(5)
    ]


def test_submit_sends_dependencies_and_notify_and_reads_waiting_jobs() -> None:
    """Issue 23: ``after``, ``after_any_outcome`` and ``notify`` travel as the contract
    names them; a ``waiting`` job is not finished."""
    sent: list[dict] = []

    def handler(request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content)
        sent.append(body)
        n = len(body.get("scenes") or [body.get("scene")])
        jobs = [job_json(f"j_{k}", "waiting", after=["j_a"]) for k in range(n)]
        return httpx.Response(202, json={"jobs": jobs, "ids": [j["id"] for j in jobs]})

    hook = {"url": "https://hooks.example.com/x", "events": ["done"]}
    with tc.Client("http://t", transport=httpx.MockTransport(handler)) as c:
        job = c.submit(SCENE, after=["j_a"], after_any_outcome=True, notify=hook)
        assert job.status == "waiting" and not job.finished
        c.submit([SCENE, SCENE], after={1: [0, "j_a"]})
        c.submit(SCENE)
    assert sent[0]["after"] == ["j_a"] and sent[0]["after_any_outcome"] is True
    assert sent[0]["notify"] == hook
    assert sent[1]["after"] == {"1": [0, "j_a"]} and "after_any_outcome" not in sent[1]
    assert not {"after", "after_any_outcome", "notify"} & set(sent[2])
