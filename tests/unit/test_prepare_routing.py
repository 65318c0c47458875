"""Where a request body is prepared (tessera.api.prepare): decided on the parsed document,
so a key written with a JSON escape is the key it spells, and bodies that are not UTF-8
are refused before any rule reads them. (The server-side counterpart, with the event
loop's CPU time measured, is tests/api/test_hostile.py.)"""

from __future__ import annotations

import json

import pytest
from tessera.api import guard
from tessera.api.errors import MalformedJSON
from tessera.api.prepare import (
    OFF_LOOP_WORDS,
    WORKER_WORDS,
    mentions,
    prepare_here_or_in_worker,
    prepare_jobs,
    prepare_jobs_remote,
    prepare_render,
    prepare_render_on_loop,
    prepare_render_remote,
)
from tessera.examples import example_text
from tessera.settings import Limits

LIMITS = Limits()


def _spec() -> dict:
    return json.loads(example_text("spec"))


def _escaped(text: str, key: str) -> str:
    """``text`` with every ``"key"`` written with its second letter as a \\u escape."""
    return text.replace(f'"{key}"', f'"{key[0]}\\u{ord(key[1]):04x}{key[2:]}"')


@pytest.mark.parametrize(
    ("doc", "words", "expect"),
    [
        ('{"objects": [{"typ\\u0065": "m\\u0065sh", "file": "a.obj"}]}', WORKER_WORDS, True),
        ('{"scene": {"gl\\u006fbalData": {}}}', WORKER_WORDS, True),
        ('{"scenes": [{}, {"c\\u0061meraData": {}}]}', WORKER_WORDS, True),
        ('{"t\\u0065xtures": {}}', OFF_LOOP_WORDS, True),
        ('{"t\\u0065xtures": {}}', WORKER_WORDS, False),
        ('{"objects": [{"type": "sphere", "name": "meshy"}]}', OFF_LOOP_WORDS, False),
        ('[[[[{"a": ["mesh"]}]]]]', WORKER_WORDS, True),
    ],
)
def test_mentions_reads_the_parsed_document(doc: str, words, expect: bool) -> None:
    assert mentions(json.loads(doc), words) is expect


def test_escaped_mesh_key_is_not_prepared_on_the_loop() -> None:
    scene = _spec()
    scene["objects"].append({"type": "mesh", "file": "grid.obj"})
    body = _escaped(json.dumps(scene), "type").replace('"mesh"', '"m\\u0065sh"').encode()
    assert b'"mesh"' not in body
    assert prepare_render_on_loop(body, LIMITS, None) is None
    plain = prepare_render_on_loop(json.dumps(_spec()).encode(), LIMITS, None)
    assert plain is not None and plain.digest


def test_worker_words_send_a_small_body_to_the_worker() -> None:
    calls = []

    def in_worker(fn, body, limits, texture_dir):
        calls.append(fn)
        return "from the worker"

    cs1230 = {"globalData": {"ambientCoeff": 0.5}, "cameraData": {}, "groups": []}
    body = _escaped(_escaped(json.dumps(cs1230), "globalData"), "cameraData").encode()
    assert prepare_here_or_in_worker(prepare_render, body, LIMITS, None, in_worker) == (
        "from the worker"
    )
    jobs = json.dumps({"scene": cs1230}).encode()
    assert prepare_here_or_in_worker(prepare_jobs, jobs, LIMITS, None, in_worker) == (
        "from the worker"
    )
    assert calls == [prepare_render_remote, prepare_jobs_remote]
    here = prepare_here_or_in_worker(
        prepare_render, json.dumps(_spec()).encode(), LIMITS, None, in_worker
    )
    assert here.digest and len(calls) == 2  # a plain scene stays in this thread


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-16-be", "utf-32", "utf-32-le"])
def test_bodies_that_are_not_utf8_are_refused(encoding: str) -> None:
    body = json.dumps(_spec()).encode(encoding)
    assert json.loads(body)  # the standard library would take it
    with pytest.raises(MalformedJSON) as ei:
        guard.load_json(body)
    assert ei.value.status == 400 and "must be UTF-8" in ei.value.message
    assert encoding.split("-")[0].upper() in ei.value.message


def test_a_utf8_byte_order_mark_is_still_accepted() -> None:
    assert guard.load_json(b"\xef\xbb\xbf" + json.dumps(_spec()).encode())["image"]
