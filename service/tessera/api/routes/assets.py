"""``/v1/assets/{sha256}``: uploaded mesh assets, content-addressed (tessera/assets.py).

``PUT`` streams the body to a temporary file while hashing it, refuses it when its sha256
is not the path's (400), when it would take the tenant past its quota or past the largest
asset (413, before a byte is stored when Content-Length says so), when its type is not a
.glb/.obj/.ply or it does not read as one (422, read in a worker process as a render
would); only then is it renamed into the store. ``HEAD`` says whether this tenant has it
(200) or must upload it (404). A scene names it as ``"file": "asset:sha256:<hex>"``.
"""

from __future__ import annotations

import hashlib
from typing import Any

from fastapi import APIRouter, Depends, Request, Response
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from ...assets import HEX, PREFIX, AssetStore, check_file, sniff
from ...errors import FieldError
from ..deps import Owner, State, owner
from ..errors import HTTPError, Unavailable

router = APIRouter(prefix="/v1/assets", tags=["assets"], dependencies=[Depends(owner)])

HEAD_BYTES = 4096  # what the type is sniffed from


def _store(state: Any) -> AssetStore:
    if state.assets is None:
        raise Unavailable("the asset store is not open")
    return state.assets


def _digest_or_400(sha256: str) -> str:
    if HEX.fullmatch(sha256) is None:
        raise HTTPError(
            400,
            "bad_digest",
            "the path names an asset by its sha256: 64 lowercase hex digits",
            errors=[FieldError("sha256", "must be 64 lowercase hex digits")],
        )
    return sha256


def _too_large(limit: int, why: str) -> HTTPError:
    return HTTPError(413, "limit_exceeded", why, errors=[FieldError("body", why)])


@router.head(
    "/{sha256}",
    summary="Does this tenant have the asset?",
    responses={
        200: {"description": "stored; scenes may name it"},
        404: {"description": "upload it"},
    },
)
async def head_asset(sha256: str, state: State, who: Owner) -> Response:
    store = _store(state)
    if not store.owns(who, _digest_or_400(sha256)):
        return Response(status_code=404)
    return Response(status_code=200, headers={"X-Asset": PREFIX + sha256})


@router.put(
    "/{sha256}",
    summary="Upload an asset (its sha256 in the path)",
    responses={
        200: {"description": "this tenant had it already: nothing stored"},
        201: {"description": "stored"},
        400: {"description": "bad_digest / digest_mismatch"},
        413: {"description": "limit_exceeded: the asset or the tenant's quota"},
        422: {"description": "not a .glb, .obj or .ply mesh that reads"},
    },
)
async def put_asset(sha256: str, request: Request, state: State, who: Owner) -> Response:
    store = _store(state)
    hex_ = _digest_or_400(sha256)
    lim = state.settings.limits
    body = {"asset": PREFIX + hex_, "sha256": hex_}
    if store.owns(who, hex_):  # a repeated upload: the bytes are not even kept
        async for _ in request.stream():
            pass
        return _json(200, {**body, "created": False})
    room = lim.asset_quota_bytes - await run_in_threadpool(store.used, who)
    limit = min(lim.max_asset_bytes, room)
    why = (
        f"the asset is larger than {lim.max_asset_bytes} bytes"
        if limit == lim.max_asset_bytes
        else f"the asset would take this tenant past its quota of {lim.asset_quota_bytes} "
        f"bytes ({max(room, 0)} left)"
    )
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise _too_large(limit, why)
    tmp = store.temp()
    try:
        h = hashlib.sha256()
        size = 0
        head = b""
        with open(tmp, "wb") as f:
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit:
                    raise _too_large(limit, why)
                if len(head) < HEAD_BYTES:
                    head += chunk[: HEAD_BYTES - len(head)]
                h.update(chunk)
                f.write(chunk)
        got = h.hexdigest()
        if got != hex_:
            raise HTTPError(
                400,
                "digest_mismatch",
                f"the body's sha256 is {got}, not the {hex_} the path names",
                errors=[FieldError("sha256", f"the body's sha256 is {got}")],
            )
        ext = sniff(head)
        if ext is None:
            raise HTTPError(
                422,
                "asset_invalid",
                "an asset is a mesh file: glTF binary (.glb), OBJ or PLY (by content)",
                errors=[FieldError("body", "not a .glb, .obj or .ply file")],
            )
        tris = await run_in_threadpool(
            state.workers.call, check_file, str(tmp), ext, lim.max_scene_bytes
        )
        new = await run_in_threadpool(store.commit, who, hex_, tmp, ext, size)
    except ClientDisconnect:
        raise HTTPError(400, "interrupted", "the upload ended before its body did") from None
    finally:
        tmp.unlink(missing_ok=True)  # committed: already renamed away
    # shared: another tenant had stored these bytes (they are kept once)
    out = {**body, "created": True, "shared": not new, "size": size, "type": ext[1:]}
    out["triangles"] = tris
    return _json(201, out)


def _json(status: int, body: dict) -> Response:
    from fastapi.responses import JSONResponse

    return JSONResponse(body, status_code=status)
