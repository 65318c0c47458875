"""``/v1/jobs``: durable batch renders (submit, list, status, cancel, image, SSE events)."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from ...assets import check_access
from ...errors import FieldError
from ...imageio import FORMATS, MEDIA_TYPES
from ...jobs import STATUSES, JobRecord, NewJob
from ...jobs.results import encode_result as encode
from ...jobs.results import frame_digest
from ...jobs.webhooks import check_url, networks
from ...scene.animation import MAX_FRAME_NUMBER
from ..deps import Owner, Results, Runner, State, Store, owner
from ..errors import Conflict, HTTPError, InsufficientStorage, NotFound
from ..prepare import PreparedJobs, prepare_jobs
from ..responses import FORMAT_DOC, IMAGE_RESPONSES, stats_headers
from ..scenes import negotiate_format
from ..schemas import Job, JobPage, Submitted

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], dependencies=[Depends(owner)])

JOB_PASS_DOC = (
    "one render pass of the finished job (its image.passes, kept by exr, exr32 and tiff jobs): "
    "float channels in exr, exr32 or tiff, normalised in png or jpeg (docs/api-contract.md)"
)


KEEPALIVE_S = 15.0
MAX_OFFSET = 2**53  # SQLite integers are 64-bit: a larger offset is a 422, not an overflow


def _job_or_404(store: Any, job_id: str, who: str | None) -> JobRecord:
    rec = store.get(job_id, who)
    if rec is None:
        raise NotFound(f"no job {job_id!r}")
    return rec


def _build_jobs(state: Any, results: Any, prepared: PreparedJobs, who: str | None) -> list[NewJob]:
    """The jobs to insert, done at once where this caller's result is stored (runs in
    the thread pool: cache lookups read and hash files)."""
    new = []
    for i, sc in enumerate(prepared.scenes):
        job = NewJob(
            scene_json=sc.canonical,
            scene_hash=sc.digest,
            width=sc.width,
            height=sc.height,
            encoding=sc.encoding,
            format=prepared.format,
            priority=prepared.priority,
            name=prepared.name,
        )
        job.notify = prepared.notify
        job.frames = prepared.frames
        if prepared.after:
            job.after = list(prepared.after[i])
            job.after_any_outcome = prepared.after_any_outcome
        # a waiting job waits, cached or not; a sequence's frames are stored per frame
        if state.settings.cache.enabled and not job.after and job.frames is None:
            hit = results.find(sc.digest, prepared.format, who)
            if hit is not None and hit.path.is_relative_to(results.results_dir):
                job.cached_result = str(hit.path.relative_to(results.results_dir))
                job.cached_stats = hit.stats
                job.cached_sha256 = hit.sha256
        new.append(job)
    return new


@router.post(
    "",
    status_code=202,
    response_model=Submitted,
    summary="Queue one scene or a batch",
    responses={
        429: {"description": "queue_full, with Retry-After"},
        409: {"description": "client_token reused for another request"},
        422: {"description": "scene_invalid / limit_exceeded, with JSON paths"},
        507: {"description": "insufficient_storage: the job store cannot write (Retry-After)"},
    },
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/JobRequestDoc"}}
            },
        }
    },
)
async def submit(
    request: Request, state: State, store: Store, results: Results, runner: Runner, who: Owner
) -> JSONResponse:
    """Accepted jobs are committed to SQLite before this answers 202. A scene whose
    result is already stored is done at once (``cache_hit: true``)."""
    body = await request.body()
    check_access(state.assets, body, who)  # asset:sha256: names: this tenant's only
    prepared: PreparedJobs = await state.prepare(prepare_jobs, body)
    if prepared.notify is not None:  # resolved, every address checked (422 notify.url)
        await check_url(prepared.notify["url"], networks(state.settings.webhooks.allow_networks))
    problem = await run_in_threadpool(state.check_storage)
    if problem is not None:
        raise InsufficientStorage(f"{problem}; the jobs were not accepted, try again later")
    new = await run_in_threadpool(_build_jobs, state, results, prepared, who)
    cache_on = state.settings.cache.enabled
    records, created = await run_in_threadpool(
        store.submit,
        new,
        max_queued=state.settings.jobs.max_queued,
        owner=who,
        client_token=prepared.client_token,
        request_hash=prepared.request_hash,
    )
    if created:
        for rec in records:
            # what the runner renders: the scene as accepted (a waiting job, which may
            # wait long, is prepared again from its stored JSON when it runs)
            if rec.status == "queued":
                runner.pending.put(rec.id, prepared.scenes[rec.index])
        hits = sum(1 for j in new if j.cached_result is not None)
        if cache_on:
            state.metrics.result_cache.labels("hit").inc(hits)
            state.metrics.result_cache.labels("miss").inc(len(new) - hits)
        runner.wake()
    all_hit = bool(records) and all(r.cache_hit for r in records)
    headers = {"X-Cache": "hit" if all_hit else "miss"}
    if not created:
        headers["X-Idempotent-Replay"] = "true"
    if len(records) == 1:
        headers["Location"] = f"/v1/jobs/{records[0].id}"
    return JSONResponse(
        {"jobs": [r.as_api() for r in records], "ids": [r.id for r in records]},
        status_code=202,
        headers=headers,
    )


@router.get("", response_model=JobPage, summary="List jobs (newest first)")
def list_jobs(
    store: Store,
    who: Owner,
    status: Annotated[
        list[str] | None,
        Query(
            description="filter: one or more of " + ", ".join(STATUSES) + " (repeat or comma list)"
        ),
    ] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> dict:
    """A page of the caller's jobs."""
    wanted = [s.strip() for item in status or [] for s in item.split(",") if s.strip()]
    bad = [s for s in wanted if s not in STATUSES]
    if bad:
        raise RequestValidationError(
            [
                {
                    "loc": ("query", "status"),
                    "msg": f"unknown status {b!r}: expected one of {', '.join(STATUSES)}",
                    "type": "value_error",
                }
                for b in bad
            ]
        )
    records, total = store.page(owner=who, statuses=wanted, limit=limit, offset=offset)
    return {"jobs": [r.as_api() for r in records], "total": total, "limit": limit, "offset": offset}


@router.get("/{job_id}", response_model=Job, summary="A job's status and progress")
def get_job(job_id: str, store: Store, who: Owner) -> dict:
    """Status, progress (tiles done of total; frames for a sequence job), timings, error,
    links; a sequence job's ``frames.states`` (each frame's status and attempts)."""
    rec = _job_or_404(store, job_id, who)
    body = rec.as_api()
    if rec.frames is not None:
        body["frames"]["states"] = [f.as_api(rec.status) for f in store.frames(job_id)]
    return body


@router.delete("/{job_id}", response_model=Job, summary="Cancel a queued or running job")
def cancel_job(job_id: str, state: State, store: Store, runner: Runner, who: Owner) -> dict:
    """A running job stops between tiles; 409 when it had already finished."""
    rec, before = store.cancel(job_id, who)
    if rec is None:
        raise NotFound(f"no job {job_id!r}")
    if before in ("done", "failed", "canceled"):
        raise Conflict(f"job {job_id} is already {before}")
    if before == "running":
        runner.cancel(job_id)
    if before in ("queued", "waiting"):  # a running job is counted when it stops
        runner.pending.discard(job_id)
        state.metrics.renders.labels("job", "canceled").inc()
    body = rec.as_api()
    state.hub.publish(job_id, "done", body)
    return body


@router.get(
    "/{job_id}/image",
    response_class=Response,
    responses={**IMAGE_RESPONSES, 409: {"description": "not done (and not ?partial=1)"}},
    summary="The job's image (or, with ?partial=1, the tiles done so far)",
)
async def job_image(
    job_id: str,
    request: Request,
    state: State,
    store: Store,
    results: Results,
    runner: Runner,
    who: Owner,
    format_: Annotated[str | None, Query(alias="format", description=FORMAT_DOC)] = None,
    partial: Annotated[bool, Query(description="while running: the tiles done so far")] = False,
    pass_: Annotated[str | None, Query(alias="pass", description=JOB_PASS_DOC)] = None,
) -> Response:
    """The finished image in the job's format, or another one (``?format=`` / Accept)."""
    rec = await run_in_threadpool(_job_or_404, store, job_id, who)
    if rec.frames is not None:
        raise NotFound(
            f"job {job_id} is a sequence ({rec.frames['spec']}): each frame's image is at "
            f"/v1/jobs/{job_id}/frames/{{n}}/image"
        )
    fmt = negotiate_format(format_, request.headers.get("accept"), default=rec.format)
    media_type = MEDIA_TYPES[fmt]
    filename = f"{rec.id}{FORMATS[fmt].extension}"
    if pass_ is not None:
        data = await _job_pass(rec, job_id, pass_, fmt, results)
        headers = stats_headers(rec.stats, "hit" if rec.cache_hit else "miss", rec.scene_hash)
        headers["Content-Disposition"] = f'inline; filename="{filename}"'
        headers["X-Job-Status"] = rec.status
        return Response(data, media_type=media_type, headers=headers)
    if rec.status != "done":
        if not partial:
            raise Conflict(
                f"job {job_id} is {rec.status}; add ?partial=1 for the tiles done so far"
            )
        encoding = rec.image_encoding()
        passes = runner.passes(job_id)  # progressive jobs: the image is that pass's

        async def snapshot() -> tuple[bytes, int, int] | None:
            # a few snapshots at once (each copies the job's float image)
            async with state.partial_slots:
                snap = await run_in_threadpool(runner.partial, job_id)
                if snap is None:
                    return None
                image, done, total = snap
                del snap
                return await run_in_threadpool(encode, image, fmt, encoding), done, total

        # one snapshot per step and format, shared by every poller (api/partials.py)
        part = await state.partials.get((job_id, fmt, encoding), passes, snapshot)
        have = part is not None
        if part is not None:
            data, done, total = part.data, part.done, part.total
        if not have:  # queued (or between tiles): one cached black image per size
            done, total = 0, rec.tiles_total
            data = await run_in_threadpool(
                state.partial_black, rec.width, rec.height, fmt, encoding
            )
        return Response(
            data,
            media_type=media_type,
            headers={
                "X-Partial": "1",
                "X-Job-Status": rec.status,
                "X-Tiles-Done": str(done),
                "X-Tiles-Total": str(total),
                **({"X-Passes": str(passes)} if have and passes else {}),
                "Cache-Control": "no-store",
                "Content-Disposition": f'inline; filename="{filename}"',
            },
        )
    data = None
    if fmt == rec.format and rec.result_path:
        data = await run_in_threadpool(results.read_job_result, rec.result_path, rec.result_sha256)
    if data is None:
        linear = await run_in_threadpool(
            results.linear_image, rec.scene_hash, rec.owner, (rec.height, rec.width)
        )
        if linear is None:
            # missing or failing its checksum: never served; the job renders again
            if await run_in_threadpool(store.rerun, job_id):
                runner.wake()
                raise Conflict(
                    f"the stored result of job {job_id} is missing or failed its checksum; "
                    "the job was queued to render again"
                )
            raise NotFound(f"the result of job {job_id} is no longer stored")
        data = await run_in_threadpool(encode, linear, fmt, rec.image_encoding(), rec.stats)
    headers = stats_headers(rec.stats, "hit" if rec.cache_hit else "miss", rec.scene_hash)
    headers["Content-Disposition"] = f'inline; filename="{filename}"'
    headers["X-Job-Status"] = rec.status
    return Response(data, media_type=media_type, headers=headers)


@router.get(
    "/{job_id}/frames/{frame}/image",
    response_class=Response,
    responses={
        **IMAGE_RESPONSES,
        404: {"description": "no such job, not a sequence, or the frame is not among its frames"},
        409: {"description": "the frame is not rendered yet (or the job ended without it)"},
    },
    summary="One frame's image of a sequence job",
)
async def frame_image(
    job_id: str,
    frame: int,
    request: Request,
    store: Store,
    results: Results,
    runner: Runner,
    who: Owner,
    format_: Annotated[str | None, Query(alias="format", description=FORMAT_DOC)] = None,
) -> Response:
    """The frame's image once it is rendered (the job may still be rendering the others),
    in the job's format or another one (``?format=`` / Accept), as the job image is."""
    rec = await run_in_threadpool(_job_or_404, store, job_id, who)
    if rec.frames is None:
        raise NotFound(f"job {job_id} is not a sequence job: it has no frames")
    fr = None
    if 0 <= frame <= MAX_FRAME_NUMBER:  # a larger number is no frame (nor an SQL integer)
        fr = await run_in_threadpool(store.frame, job_id, frame)
    if fr is None:
        raise NotFound(f"frame {frame} is not one of job {job_id}'s frames ({rec.frames['spec']})")
    fmt = negotiate_format(format_, request.headers.get("accept"), default=rec.format)
    state = fr.state(rec.status)
    if state != "done":
        raise Conflict(
            f"frame {frame} of job {job_id} is {state}: not rendered"
            + (" yet" if state in ("queued", "running") else "")
            + (f" ({fr.error})" if fr.error else "")
        )
    data = None
    if fmt == rec.format and fr.result_path:
        data = await run_in_threadpool(results.read_job_result, fr.result_path, fr.result_sha256)
    if data is None:
        digest = frame_digest(rec.scene_hash, frame)
        linear = await run_in_threadpool(
            results.linear_image, digest, rec.owner, (rec.height, rec.width)
        )
        if linear is None:
            # missing or failing its checksum: never served; the frame renders again
            if await run_in_threadpool(store.rerun_frame, job_id, frame):
                runner.wake()
                raise Conflict(
                    f"the stored result of frame {frame} of job {job_id} is missing or failed "
                    "its checksum; the frame was queued to render again"
                )
            raise NotFound(f"the result of frame {frame} of job {job_id} is no longer stored")
        data = await run_in_threadpool(encode, linear, fmt, rec.image_encoding(), fr.stats)
    headers = stats_headers(fr.stats, "miss", frame_digest(rec.scene_hash, frame))
    headers["Content-Disposition"] = (
        f'inline; filename="{rec.id}-{frame:04d}{FORMATS[fmt].extension}"'
    )
    headers["X-Job-Status"] = rec.status
    headers["X-Frame"] = str(frame)
    return Response(data, media_type=MEDIA_TYPES[fmt], headers=headers)


def _pass_error(msg: str) -> HTTPError:
    return HTTPError(422, "invalid_request", msg, errors=[FieldError("pass", msg)])


async def _job_pass(rec, job_id: str, name: str, fmt: str, results) -> bytes:
    """``GET /v1/jobs/{id}/image?pass=``: one pass from the job's stored file."""
    from ...imageio import read_channels
    from ...jobs.results import result_metadata
    from ...passes import FLOAT_FORMATS, PASS_NAMES, encode_passes, from_channels

    if name not in PASS_NAMES:
        raise _pass_error(f"unknown pass {name!r}; must be one of {', '.join(PASS_NAMES)}")
    if rec.status != "done":
        raise Conflict(f"job {job_id} is {rec.status}; its passes come with its finished image")
    if rec.format not in FLOAT_FORMATS:
        raise _pass_error(
            f"job {job_id} was rendered as {rec.format}, which keeps the colour image only; "
            "submit it with format exr, exr32 or tiff to keep its passes"
        )
    data = None
    if rec.result_path:
        data = await run_in_threadpool(results.read_job_result, rec.result_path, rec.result_sha256)
    if data is None:
        raise NotFound(f"the result file of job {job_id} is no longer stored")
    chans, _ = await run_in_threadpool(read_channels, data)
    color, passes = from_channels(chans)
    if name != "color" and name not in passes:
        raise _pass_error(f"pass {name!r} is not in job {job_id}'s image.passes")
    names = ("color", *passes)
    meta = result_metadata(rec.stats, rec.image_encoding())
    return await run_in_threadpool(
        lambda: encode_passes(color, passes, names, fmt, rec.image_encoding(), meta, only=name)
    )


def _sse(name: str, data: dict) -> str:
    return f"event: {name}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


@router.get(
    "/{job_id}/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
    summary="Server-Sent Events: status, a tile event per finished tile, pass events "
    "(quality / budget_ms scenes), done",
)
async def job_events(job_id: str, state: State, store: Store, who: Owner) -> StreamingResponse:
    """``status`` (Job) now and on each change, ``tile`` per finished tile, ``pass`` after
    each pass of a progressive job (image.quality / image.budget_ms: passes, samples, the
    estimate), then ``done`` (Job, also for failed and canceled) and the stream closes."""
    await run_in_threadpool(_job_or_404, store, job_id, who)
    sub = state.hub.subscribe(job_id)  # before reading the state again: no change is lost

    async def stream():
        try:
            yield "retry: 2000\n\n"
            rec = await run_in_threadpool(store.get, job_id)
            if rec is None:
                return
            yield _sse("status", rec.as_api())
            if rec.final:
                yield _sse("done", rec.as_api())
                return
            while True:
                try:
                    event = await asyncio.wait_for(sub.queue.get(), KEEPALIVE_S)
                except TimeoutError:
                    yield ": keepalive\n\n"
                    continue
                if event is None:  # server shutting down
                    return
                yield _sse(event.name, event.data)
                if event.name == "done":
                    return
        finally:
            state.hub.unsubscribe(sub)

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
