"""The web page in a real browser (Debian's Chromium via Playwright) against a real server.

Each test leaves a screenshot in ``artifacts/screenshots/``; a failing one also leaves
``FAILED-<test>.png``.
"""

from __future__ import annotations

import io
import json
from typing import Any

import httpx
import live_servers  # loaded by conftest.py from tests/client/
import numpy as np
import tessera_client
from PIL import Image
from web_helpers import screenshot

RENDER_TIMEOUT_MS = 180_000  # a cold kernel build plus the render on a slow machine


def open_page(page: Any, server: Any, view: str = "render") -> None:
    """Load the page and wait until its scripts are ready and an example is in the editor."""
    page.goto(f"{server.url}/#{view}")
    page.wait_for_selector("body[data-ready='1']")
    if view == "render":
        page.wait_for_function("document.querySelector('#scene-editor').value.length > 20")


def set_editor(page: Any, scene: dict[str, Any]) -> str:
    """Replace the editor's text with ``scene`` (2-space JSON, as a user would paste it)."""
    text = json.dumps(scene, indent=2)
    page.fill("#scene-editor", text)
    return text


def line_of(text: str, needle: str) -> int:
    """1-based line of the first occurrence of ``needle``."""
    return text[: text.index(needle)].count("\n") + 1


def test_page_loads(page: Any, live_server: Any) -> None:
    open_page(page, live_server)
    assert page.title() == "Tessera"
    page.wait_for_selector("#server-status.ready")
    options = page.eval_on_selector_all("#example-select option", "os => os.map(o => o.value)")
    assert "spec" in options
    assert page.input_value("#example-select") == "spec"
    scene = json.loads(page.input_value("#scene-editor"))
    assert scene == live_servers.example("spec")
    page.wait_for_selector("#devices:has-text('Devices:')")
    screenshot(page, "page-loads")
    assert page.page_errors == []


def test_render_example_and_watch_tiles(page: Any, live_server: Any) -> None:
    open_page(page, live_server)
    page.select_option("#example-select", "spec")
    page.wait_for_function("document.querySelector('#render-status').textContent.includes('spec')")
    # Output settings of the page override the scene; a width of this run misses the cache
    # (also on a long-lived TESSERA_TEST_SERVER).
    width = 600 + live_servers.RUN % 64
    page.fill("#opt-width", str(width))
    page.fill("#opt-height", "480")
    # 64 samples: long enough that the page's event stream is open before the last tile
    # (a stream opened late starts at the next tile; at 9 samples the render sometimes finished
    # first under a full test run's load).
    page.select_option("#opt-samples", "64")
    page.click("#render-btn")
    page.wait_for_selector("#result-image:not([hidden])", timeout=RENDER_TIMEOUT_MS)
    status = page.text_content("#render-status")
    assert status.startswith("done"), status
    natural = page.eval_on_selector("#result-image", "img => [img.naturalWidth, img.naturalHeight]")
    assert natural == [width, 480]
    viewport = page.locator("#viewport")
    # Tiles were drawn as they arrived, from partial images fetched during the render.
    assert int(viewport.get_attribute("data-tiles")) > 0
    assert int(viewport.get_attribute("data-partials")) > 0
    # The download link holds the image in the chosen format.
    assert page.get_attribute("#download", "download").endswith(".png")
    size = page.evaluate(
        "async () => (await (await fetch(document.querySelector('#download').href)).blob()).size"
    )
    assert size > 1000
    assert "rays" in page.inner_text("#render-stats")
    job_id = viewport.get_attribute("data-job")
    with tessera_client.Client(live_server.url) as tc:
        job = tc.get_job(job_id)
    assert job.status == "done" and (job.width, job.height) == (width, 480)
    screenshot(page, "render-example")
    assert page.page_errors == []


# Copies the live canvas each time the page has drawn a partial image (the page counts them
# in #viewport's data-partials right after drawing), so the test sees what the user saw.
SNAPSHOT_PARTIALS = """() => {
  window.__partials = [];
  const vp = document.querySelector('#viewport');
  new MutationObserver(() => {
    if (window.__partials.length >= 3 || vp.dataset.partials === '0') return;
    const c = document.querySelector('#live-canvas');
    window.__partials.push(c.getContext('2d').getImageData(0, 0, c.width, c.height).data.slice());
  }).observe(vp, { attributes: true, attributeFilter: ['data-partials'] });
}"""

# Each snapshot against the final image on the same canvas: per pixel, the final's RGB or
# black (a tile not rendered yet).
COMPARE_PARTIALS = """() => {
  const c = document.querySelector('#live-canvas');
  const fin = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  return window.__partials.map((snap) => {
    let shown = 0, black = 0, bad = 0, first = -1;
    for (let i = 0; i < fin.length; i += 4) {
      const same = snap[i] === fin[i] && snap[i + 1] === fin[i + 1] && snap[i + 2] === fin[i + 2];
      if (same) shown++;
      else if (snap[i] === 0 && snap[i + 1] === 0 && snap[i + 2] === 0) black++;
      else { bad++; if (first < 0) first = i / 4; }
    }
    return { shown, black, bad, first, width: c.width };
  });
}"""


def test_partial_tiles_show_the_final_pixels(page: Any, live_server: Any) -> None:
    """What the page shows while rendering, from its partial images: each pixel as the final
    image has it (its tile is done) or black (not yet), never other pixels (a tile pasted
    flipped or at another brightness)."""
    open_page(page, live_server)
    scene = live_servers.example("spec")
    scene["image"]["background"] = [0.02, 0.03, 0.05 + 1e-6 * (live_servers.RUN % 997)]
    set_editor(page, scene)
    page.fill("#opt-width", "640")
    page.fill("#opt-height", "480")
    page.select_option("#opt-samples", "64")
    page.evaluate(SNAPSHOT_PARTIALS)
    page.click("#render-btn")
    page.wait_for_selector("#result-image:not([hidden])", timeout=RENDER_TIMEOUT_MS)
    assert page.text_content("#render-status").startswith("done")
    results = page.evaluate(COMPARE_PARTIALS)
    assert results, "no partial image was drawn"
    for r in results:
        where = divmod(r["first"], r["width"])[::-1] if r["first"] >= 0 else None
        assert r["bad"] == 0, f"{r['bad']} pixels neither final nor black, first at (x, y) {where}"
    assert any(0 < r["shown"] and r["black"] > 0 for r in results), results  # mid-render
    assert page.page_errors == []


def _render_and_capture(page: Any) -> dict[str, Any]:
    """Click Render; the scene the page sent (POST v1/jobs) once its result is shown."""
    before = page.get_attribute("#viewport", "data-job") or ""
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith("/v1/jobs")) as req:
        page.click("#render-btn")
    page.wait_for_function(  # this job's, not the previous render's, result
        """(prev) => { const vp = document.querySelector('#viewport');
             return vp.dataset.job && vp.dataset.job !== prev && vp.dataset.finished === vp.dataset.job; }""",
        arg=before,
        timeout=RENDER_TIMEOUT_MS,
    )
    assert page.is_visible("#result-image")
    assert page.text_content("#render-status").startswith("done")
    return json.loads(req.value.post_data)["scene"]


def test_quality_and_budget_controls_change_the_request(page: Any, live_server: Any) -> None:
    """The quality slider sends image.quality, the budget slider image.budget_ms; the
    result's X-Passes / X-Samples-Used / X-Stop-Reason are shown and follow the request:
    a loose rmse target stops at the target, the smallest budget (10 ms) at the budget."""
    open_page(page, live_server)
    scene = live_servers.example("spec")
    scene["image"]["background"] = [0.02, 0.03, 0.05 + 1e-6 * (live_servers.RUN % 997)]
    set_editor(page, scene)
    page.fill("#opt-width", "96")
    page.fill("#opt-height", "64")
    assert page.is_disabled("#opt-quality") and page.is_disabled("#opt-budget")
    page.select_option("#opt-quality-metric", "rmse")
    page.focus("#opt-quality")
    page.keyboard.press("End")  # the loosest target: rmse 0.1
    assert page.text_content("#opt-quality-value") == "≤ 0.1"
    sent = _render_and_capture(page)
    assert sent["image"]["quality"] == {"metric": "rmse", "target": 0.1}
    assert "budget_ms" not in sent["image"]
    page.wait_for_selector("#progressive-result:not([hidden])")
    assert page.text_content("#res-stop") == "target"
    assert int(page.text_content("#res-passes")) >= 2  # the first estimate needs two passes
    assert float(page.text_content("#res-samples").split()[0]) >= 2
    assert page.text_content("#res-estimate").startswith("rmse ")
    screenshot(page, "quality-target")

    page.select_option("#opt-quality-metric", "")  # off: no quality sent
    page.check("#opt-budget-on")
    page.focus("#opt-budget")
    page.keyboard.press("Home")  # the smallest budget: 10 ms
    assert page.text_content("#opt-budget-value") == "10 ms"
    sent = _render_and_capture(page)
    assert "quality" not in sent["image"] and sent["image"]["budget_ms"] == 10
    page.wait_for_selector("#progressive-result:not([hidden])")
    assert page.text_content("#res-stop").startswith("budget")
    screenshot(page, "time-budget")

    page.uncheck("#opt-budget-on")  # neither: a plain render, no progressive result shown
    sent = _render_and_capture(page)
    assert "quality" not in sent["image"] and "budget_ms" not in sent["image"]
    assert page.is_hidden("#progressive-result")
    assert page.page_errors == []


def test_invalid_scene_shows_the_error_at_the_field(page: Any, live_server: Any) -> None:
    open_page(page, live_server)
    scene, path = live_servers.invalid_scene()
    text = set_editor(page, scene)
    page.click("#render-btn")
    item = page.locator(f".field-error[data-path='{path}']")
    item.wait_for()
    assert "Input should be greater than 0" in item.inner_text()
    # The offending line is marked in the gutter, and the message sits at that line.
    expected_line = line_of(text, '"radius": -1')
    assert item.get_attribute("data-line") == str(expected_line)
    marked = page.eval_on_selector_all(".gutter .error", "els => els.map(e => e.dataset.line)")
    assert marked == [str(expected_line)]
    mark = page.locator(f".marks .mark[data-line='{expected_line}']")
    assert "greater than 0" in mark.inner_text() and mark.is_visible()
    # The field is selected in the editor.
    selected = page.evaluate(
        "() => { const t = document.querySelector('#scene-editor');"
        " return t.value.slice(t.selectionStart, t.selectionEnd); }"
    )
    assert selected.startswith('"radius": -1')
    assert "rejected" in page.text_content("#render-status")
    screenshot(page, "invalid-scene")
    # Editing clears the marks; a syntax error is shown before anything is sent.
    page.fill("#scene-editor", '{"camera": {"eye": [0, 0, 5],\n  "look_at": [0, 0, 0]\n')
    page.click("#render-btn")
    syntax = page.locator(".field-error[data-path='']")
    syntax.wait_for()
    assert "malformed JSON" in syntax.inner_text()
    assert page.eval_on_selector_all(".gutter .error", "els => els.length") == 1
    screenshot(page, "syntax-error")
    assert page.page_errors == []


def test_output_setting_errors_show_next_to_their_input(page: Any, live_server: Any) -> None:
    open_page(page, live_server)
    page.select_option("#opt-samples", "4")
    page.fill("#opt-width", "0")
    page.click("#render-btn")
    msg = page.locator(".field-msg[data-for='image.width']")
    msg.wait_for()
    assert "greater than or equal to 1" in msg.inner_text()
    assert "invalid" in (page.get_attribute("#opt-width", "class") or "")
    screenshot(page, "setting-error")


def test_cancel_a_render(page: Any, live_server: Any) -> None:
    open_page(page, live_server)
    set_editor(page, live_servers.slow_scene())  # ~15 s on two cores
    page.click("#render-btn")
    page.wait_for_function(
        "Number(document.querySelector('#viewport').dataset.tiles || 0) > 0",
        timeout=RENDER_TIMEOUT_MS,
    )
    assert page.is_enabled("#cancel-btn")
    screenshot(page, "cancel-running")
    page.click("#cancel-btn")
    page.wait_for_function(
        "document.querySelector('#render-status').textContent.includes('canceled')"
    )
    job_id = page.get_attribute("#viewport", "data-job")
    with tessera_client.Client(live_server.url) as tc:
        assert tc.get_job(job_id).status == "canceled"
    assert page.is_hidden("#result-image")
    screenshot(page, "cancel-done")
    assert page.page_errors == []


def test_jobs_view_batch_cancel_open(page: Any, live_server: Any) -> None:
    with tessera_client.Client(live_server.url) as tc:
        slow = tc.submit(live_servers.slow_scene(), name="to-cancel", priority=10)
        open_page(page, live_server, "jobs")
        assert page.is_visible("#jobs-view") and page.is_hidden("#render-view")
        # A batch from the shipped examples: two copies of "spec" at the back of the queue.
        page.check("input[name=batch-example][value=spec]")
        page.fill("#batch-copies", "2")
        page.fill("#batch-name", "web-batch")
        page.fill("#batch-priority", "-1")
        page.click("#batch-submit")
        page.wait_for_function(
            "document.querySelector('#batch-status').textContent.includes('Queued 2')"
        )
        batch = [j for j in tc.list_jobs(limit=500).jobs if j.name == "web-batch"]
        assert len(batch) == 2 and batch[0].batch == batch[1].batch
        # The slow job is listed with its state; Cancel in its row cancels it.
        row = page.locator(f"#jobs-table tr[data-job-id='{slow.id}']")
        row.wait_for()
        assert row.locator(".name").inner_text() == "to-cancel"
        screenshot(page, "jobs-before-cancel")
        row.locator(".cancel-btn").click()
        page.wait_for_selector(f"#jobs-table tr[data-job-id='{slow.id}'][data-status='canceled']")
        assert tc.get_job(slow.id).status == "canceled"
        # The batch then runs; a done row opens its result.
        for job in batch:
            job.wait(timeout=RENDER_TIMEOUT_MS / 1000, raise_on_failure=True)
        done_row = page.locator(f"#jobs-table tr[data-job-id='{batch[0].id}'][data-status='done']")
        done_row.wait_for()
        assert done_row.locator("progress").get_attribute("value") == "1"
        done_row.locator(".open-btn").click()
        page.wait_for_selector("#job-viewer:not([hidden])")
        page.wait_for_function("document.querySelector('#job-preview').naturalWidth > 0")
        natural = page.eval_on_selector("#job-preview", "i => [i.naturalWidth, i.naturalHeight]")
        spec = live_servers.example("spec")["image"]
        assert natural == [spec["width"], spec["height"]]
        assert page.get_attribute("#job-download", "download").endswith(".png")
        screenshot(page, "jobs-view")
    assert page.page_errors == []


def test_token_field(page: Any, server_factory: Any) -> None:
    srv = server_factory(env={"TESSERA_API_KEYS": "web-key"})
    page.goto(srv.url + "/")
    page.wait_for_selector("body[data-ready='1']")
    page.wait_for_function(
        "document.querySelector('#render-status').textContent.includes('bearer token')"
    )
    page.fill("#token", "web-key")
    page.dispatch_event("#token", "change")
    page.wait_for_function("document.querySelector('#scene-editor').value.length > 20")
    assert "spec" in page.eval_on_selector_all(
        "#example-select option", "os => os.map(o => o.value)"
    )
    screenshot(page, "token")


# What the image pane shows of a render: the result image, its download link, stats, the
# progressive result, the job line, the progress bar and the pixels painted on each canvas
# (alpha > 0: the live canvas, the tile overlay and the pass canvas).
SHOWN_RESULT = """() => {
  const painted = [...document.querySelectorAll('#viewport canvas')].map((c) => {
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    let n = 0;
    for (let i = 3; i < d.length; i += 4) if (d[i] !== 0) n++;
    return n;
  });
  const vp = document.querySelector('#viewport');
  return {
    image: !document.querySelector('#result-image').hidden,
    download: !document.querySelector('#download').hidden,
    stats: document.querySelector('#render-stats').children.length,
    progressive: !document.querySelector('#progressive-result').hidden,
    job_line: document.querySelector('#render-job').textContent,
    progress: document.querySelector('#render-progress').value,
    painted,
    finished: vp.dataset.finished ?? null,
  };
}"""

NOTHING_SHOWN = {
    "image": False,
    "download": False,
    "stats": 0,
    "progressive": False,
    "job_line": "",
    "progress": 0,
    "painted": [0, 0, 0],
    "finished": None,
}


def _render_small(page: Any) -> None:
    """Render a small scene of its own (no cache hit) and check its result is on screen."""
    set_editor(page, live_servers.small_scene())
    _render_and_capture(page)
    shown = page.evaluate(SHOWN_RESULT)
    assert shown["image"] and shown["download"] and shown["stats"] > 0, shown
    assert shown["job_line"].startswith("job ") and shown["progress"] == 1, shown
    assert shown["painted"][0] > 0, shown
    # a scene without passes or animation: no pass switcher, no frames (the page as before)
    assert page.is_hidden("#pass-switcher") and page.is_hidden("#pass-canvas")
    assert page.is_hidden("#frame-viewer") and page.is_hidden("#sequence-settings")


def test_rejected_or_failed_render_clears_the_previous_result(page: Any, live_server: Any) -> None:
    """A Render the server rejects (422, errors at their fields) or that cannot be sent
    leaves no earlier image, progress, canvas, stats or job line beside its error."""
    open_page(page, live_server)
    _render_small(page)
    scene, path = live_servers.invalid_scene()
    text = set_editor(page, scene)
    page.click("#render-btn")
    item = page.locator(f".field-error[data-path='{path}']")
    item.wait_for()
    page.wait_for_function(
        "document.querySelector('#render-status').textContent.includes('rejected')"
    )
    assert page.evaluate(SHOWN_RESULT) == NOTHING_SHOWN
    # The errors stay at their field in the editor.
    line = line_of(text, '"radius": -1')
    assert item.get_attribute("data-line") == str(line)
    assert page.eval_on_selector_all(".gutter .error", "els => els.map(e => e.dataset.line)") == [
        str(line)
    ]
    screenshot(page, "rejected-clears-result")

    # A submit that fails for another reason (the network refuses it) clears it as well.
    _render_small(page)

    def refuse_submit(route: Any) -> None:
        if route.request.method == "POST":
            route.abort("connectionrefused")
        else:
            route.continue_()

    page.route("**/v1/jobs", refuse_submit)
    page.click("#render-btn")
    page.wait_for_function(
        "document.querySelector('#render-status').textContent.startsWith('Submit failed')"
    )
    assert page.evaluate(SHOWN_RESULT) == NOTHING_SHOWN
    assert page.locator("#scene-errors .field-error").count() == 1
    page.unroute("**/v1/jobs", refuse_submit)
    assert page.page_errors == []


SELECTION = """() => { const t = document.querySelector('#scene-editor');
  return [t.selectionStart, t.selectionEnd, t.value.length]; }"""


def test_error_at_a_missing_field_places_the_caret(page: Any, live_server: Any) -> None:
    """An error at a field the text lacks (or at the whole scene) is placed in its nearest
    present parent: the caret goes just inside it; the whole text is never selected."""
    open_page(page, live_server)
    scene = live_servers.small_scene()
    del scene["camera"]
    text = set_editor(page, scene)
    page.click("#render-btn")
    item = page.locator(".field-error[data-path='camera']")
    item.wait_for()
    assert "Field required" in item.inner_text()
    assert page.eval_on_selector_all(".gutter .error", "els => els.map(e => e.dataset.line)") == [
        "1"
    ]
    inside_root = text.index("{") + 1
    assert page.evaluate(SELECTION) == [inside_root, inside_root, len(text)]
    page.evaluate("() => document.querySelector('#scene-editor').setSelectionRange(0, 0)")
    item.click()  # the list item places it the same way
    assert page.evaluate(SELECTION) == [inside_root, inside_root, len(text)]

    scene = live_servers.small_scene()
    del scene["camera"]["eye"]
    text = set_editor(page, scene)
    page.click("#render-btn")
    page.locator(".field-error[data-path='camera.eye']").wait_for()
    inside_camera = text.index('"camera": {') + len('"camera": {')
    assert page.evaluate(SELECTION) == [inside_camera, inside_camera, len(text)]

    # An error at the whole scene (not an object): the caret, not the text, at its start.
    page.fill("#scene-editor", "[1, 2]")
    page.click("#render-btn")
    page.locator(".field-error[data-path='']").wait_for()
    start, end, length = page.evaluate(SELECTION)
    assert start == end and length == 6, (start, end, length)
    # An error at a field that is there still selects that field (key to value).
    scene, path = live_servers.invalid_scene()
    text = set_editor(page, scene)
    page.click("#render-btn")
    page.locator(f".field-error[data-path='{path}']").wait_for()
    start, end, _ = page.evaluate(SELECTION)
    assert text[start:end] == '"radius": -1.0'
    screenshot(page, "missing-field-caret")
    assert page.page_errors == []


def test_partials_are_drawn_while_polling_without_the_event_stream(
    page: Any, live_server: Any
) -> None:
    """When the event stream cannot be read (a proxy that breaks it), the page polls the job
    and still draws the finished tiles' pixels from partial images while it renders."""
    page.route("**/v1/jobs/*/events", lambda route: route.abort())
    open_page(page, live_server)
    scene = live_servers.small_scene(1280, 720, samples=144)  # a few seconds on two cores
    set_editor(page, scene)
    page.evaluate(SNAPSHOT_PARTIALS)
    page.click("#render-btn")
    page.wait_for_function(
        "document.querySelector('#render-status').textContent.includes('polling')"
    )
    page.wait_for_selector("#result-image:not([hidden])", timeout=RENDER_TIMEOUT_MS)
    assert page.text_content("#render-status").startswith("done")
    results = page.evaluate(COMPARE_PARTIALS)
    assert results, "no partial image was drawn while polling"
    for r in results:
        where = divmod(r["first"], r["width"])[::-1] if r["first"] >= 0 else None
        assert r["bad"] == 0, f"{r['bad']} pixels neither final nor black, first at (x, y) {where}"
    assert any(0 < r["shown"] and r["black"] > 0 for r in results), results  # mid-render
    assert page.page_errors == []


# The RGBA pixels of what an element shows: a canvas's own pixels, or an <img> drawn on a
# canvas of its natural size; [width, height, [r, g, b, a, ...]].
PIXELS_OF = """(sel) => {
  const el = document.querySelector(sel);
  let c = el;
  if (el.tagName === 'IMG') {
    c = document.createElement('canvas');
    c.width = el.naturalWidth;
    c.height = el.naturalHeight;
    c.getContext('2d').drawImage(el, 0, 0);
  }
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  return [c.width, c.height, Array.from(d)];
}"""


def shown_pixels(page: Any, selector: str) -> np.ndarray:
    """(h, w, 4) uint8: the pixels the page shows in ``selector``."""
    w, h, data = page.evaluate(PIXELS_OF, selector)
    return np.array(data, dtype=np.uint8).reshape(h, w, 4)


def png_rgba(data: bytes) -> np.ndarray:
    """(h, w, 4) uint8 codes of a PNG as the file holds them (Pillow applies no gamma)."""
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGBA"))


def passes_scene() -> dict[str, Any]:
    scene = live_servers.small_scene(48, 32)
    scene["image"]["passes"] = ["color", "depth", "normal"]
    return scene


def test_pass_switcher_shows_the_servers_pass_pngs(page: Any, live_server: Any) -> None:
    """A scene asking for passes: the result gets a Pass select (the scene's passes); depth
    and normal show the server's own ?pass= PNG of that scene (rendered again by
    POST /v1/render here), code for code; colour shows the colour image again. The job keeps
    the passes (exr32) while the download is the PNG picked. The Jobs view's Open of the
    same job finds its passes in the file and switches the same way."""
    open_page(page, live_server)
    scene = passes_scene()
    set_editor(page, scene)
    page.wait_for_selector("#passes-note:not([hidden])")  # png picked: kept as exr32
    assert page.is_hidden("#pass-switcher")
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith("/v1/jobs")) as req:
        page.click("#render-btn")
    page.wait_for_selector("#pass-switcher:not([hidden])", timeout=RENDER_TIMEOUT_MS)
    body = json.loads(req.value.post_data)
    assert (
        body["format"] == "exr32" and body["scene"]["image"]["passes"] == scene["image"]["passes"]
    )
    job_id = page.get_attribute("#viewport", "data-job")
    page.wait_for_selector(f"#viewport[data-finished='{job_id}']")
    options = page.eval_on_selector_all("#pass-select option", "os => os.map(o => o.value)")
    assert options == ["color", "depth", "normal"]
    assert page.get_attribute("#download", "download").endswith(".png")
    colour = shown_pixels(page, "#result-image")

    with httpx.Client(base_url=live_server.url, timeout=RENDER_TIMEOUT_MS / 1000) as c:
        expected = {}
        for name in ("depth", "normal"):
            r = c.post("/v1/render", params={"pass": name, "format": "png"}, json=body["scene"])
            assert r.status_code == 200, r.text
            expected[name] = png_rgba(r.content)
        downloaded = c.get(f"/v1/jobs/{job_id}/image", params={"format": "png"}).content
    assert expected["depth"].shape == (32, 48, 4)
    # the passes differ from each other and from colour: showing the wrong one cannot pass
    assert not np.array_equal(expected["depth"], expected["normal"])
    assert len(np.unique(expected["depth"][..., 0])) > 2  # depth varies over the spheres

    for name in ("depth", "normal"):
        page.select_option("#pass-select", name)
        page.wait_for_selector(f"#viewport[data-pass='{name}']")
        assert page.is_visible("#pass-canvas")
        got = shown_pixels(page, "#pass-canvas")
        bad = np.argwhere(np.any(got != expected[name], axis=-1))
        assert bad.size == 0, f"{name}: {len(bad)} pixels differ, first at (y, x) {bad[0]}"
        screenshot(page, f"pass-{name}")
    page.select_option("#pass-select", "color")
    page.wait_for_selector("#viewport[data-pass='color']")
    assert page.is_hidden("#pass-canvas") and page.is_visible("#result-image")
    assert np.array_equal(shown_pixels(page, "#result-image"), colour)
    assert np.array_equal(colour, png_rgba(downloaded))  # the colour image is the job's PNG
    size = page.evaluate(
        "async () => (await (await fetch(document.querySelector('#download').href)).blob()).size"
    )
    assert size == len(downloaded)

    # the Jobs view: Open reads the passes from the exr32 file
    page.click("#tab-jobs")
    row = page.locator(f"#jobs-table tr[data-job-id='{job_id}'][data-status='done']")
    row.locator(".open-btn").click()
    page.wait_for_selector("#job-pass-switcher:not([hidden])")
    options = page.eval_on_selector_all("#job-pass-select option", "os => os.map(o => o.value)")
    assert options == ["color", "depth", "normal"]
    page.select_option("#job-pass-select", "depth")
    page.wait_for_selector("#job-image[data-pass='depth']")
    assert np.array_equal(shown_pixels(page, "#job-pass-canvas"), expected["depth"])
    screenshot(page, "jobs-view-pass")
    assert page.page_errors == []


def animated_scene() -> dict[str, Any]:
    """The small scene at 48x32 with its camera's eye keyed at frames 1 and 3."""
    scene = live_servers.small_scene(48, 32)
    eyes = {1: [0, 1, 6], 3: [3, 2, 5]}
    scene["animation"] = {
        "tracks": [
            {
                "target": "camera",
                "property": "eye",
                "keys": [{"frame": f, "value": v} for f, v in eyes.items()],
            }
        ]
    }
    return scene


def test_sequence_job_shows_each_frame(page: Any, live_server: Any) -> None:
    """An animated scene with Frames filled is one sequence job; the page counts its frames,
    lists them, and the frame picked on the slider or the list shows the server's image of
    that frame; the page never asks for the job's /image (404 for a sequence). The Jobs
    view opens the same job's frames."""
    missing: list[str] = []
    page.on("response", lambda r: missing.append(r.url) if r.status == 404 else None)
    open_page(page, live_server)
    assert page.is_hidden("#sequence-settings")
    scene = animated_scene()
    set_editor(page, scene)
    page.wait_for_selector("#sequence-settings:not([hidden])")
    assert page.get_attribute("#opt-frames", "placeholder") == "1-3"  # the keyed frames
    page.fill("#opt-frames", "1-3")
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith("/v1/jobs")) as req:
        page.click("#render-btn")
    body = json.loads(req.value.post_data)
    assert body["frames"] == "1-3" and "chunk" not in body and body["scene"] == scene
    page.wait_for_selector("#viewport[data-finished]", timeout=RENDER_TIMEOUT_MS)
    job_id = page.get_attribute("#viewport", "data-job")
    assert page.get_attribute("#viewport", "data-finished") == job_id
    status = page.text_content("#render-status")
    assert status.startswith("done · 3 frames (1-3)"), status
    assert page.is_visible("#frame-viewer")
    states = page.eval_on_selector_all(
        "#frame-list button", "bs => bs.map(b => [b.dataset.frame, b.className])"
    )
    assert states == [["1", "done"], ["2", "done"], ["3", "done"]]
    assert page.eval_on_selector("#render-progress", "p => p.value") == 1
    assert "frames" in page.inner_text("#render-stats")

    with httpx.Client(base_url=live_server.url) as c:
        expected = {}
        for f in (1, 2, 3):
            r = c.get(f"/v1/jobs/{job_id}/frames/{f}/image", params={"format": "png"})
            assert r.status_code == 200, r.text
            expected[f] = png_rgba(r.content)
    assert not np.array_equal(expected[1], expected[2])  # the camera moves
    assert not np.array_equal(expected[2], expected[3])

    # the slider: Home is frame 1, one step right frame 2
    page.focus("#frame-slider")
    page.keyboard.press("Home")
    page.wait_for_selector("#viewport[data-frame='1']")
    assert np.array_equal(shown_pixels(page, "#result-image"), expected[1])
    page.keyboard.press("ArrowRight")
    page.wait_for_selector("#viewport[data-frame='2']")
    assert page.text_content("#frame-label") == "2"
    assert np.array_equal(shown_pixels(page, "#result-image"), expected[2])
    live = shown_pixels(page, "#live-canvas")  # the canvas under the image: the same frame
    assert np.array_equal(live, expected[2])
    page.wait_for_function("document.querySelector('#download').download.endsWith('_0002.png')")
    screenshot(page, "sequence-frame-2")
    # the list: frame 3
    page.click("#frame-list button[data-frame='3']")
    page.wait_for_selector("#viewport[data-frame='3']")
    assert np.array_equal(shown_pixels(page, "#result-image"), expected[3])

    # the Jobs view: the row counts frames; Open shows the frames (no /image request)
    page.click("#tab-jobs")
    row = page.locator(f"#jobs-table tr[data-job-id='{job_id}'][data-status='done']")
    row.wait_for()
    assert row.locator(".tiles").inner_text() == "3/3 frames"
    row.locator(".open-btn").click()
    page.wait_for_selector("#job-image[data-frame='1']")
    assert page.is_visible("#job-frame-viewer")
    page.click("#job-frame-list button[data-frame='2']")
    page.wait_for_selector("#job-image[data-frame='2']")
    assert np.array_equal(shown_pixels(page, "#job-preview"), expected[2])
    assert page.get_attribute("#job-download", "download").endswith("_0002.png")
    screenshot(page, "jobs-view-sequence")
    assert missing == [], missing
    assert page.page_errors == []


def test_a_bad_frame_list_is_shown_at_the_frames_field(page: Any, live_server: Any) -> None:
    """The server's refusal of ``frames`` (a request field, not the scene's) is shown next to
    the Frames input and listed, not placed on a line of the scene's text."""
    open_page(page, live_server)
    set_editor(page, animated_scene())
    page.wait_for_selector("#sequence-settings:not([hidden])")
    page.fill("#opt-frames", "3-1")
    page.click("#render-btn")
    msg = page.locator(".field-msg[data-for='frames']")
    msg.wait_for()
    assert "ends before it starts" in msg.inner_text()
    assert "invalid" in (page.get_attribute("#opt-frames", "class") or "")
    item = page.locator(".field-error[data-path='frames']")
    assert "ends before it starts" in item.inner_text()
    assert item.get_attribute("data-line") is None
    assert page.eval_on_selector_all(".gutter .error", "els => els.length") == 0
    assert page.is_hidden("#frame-viewer")
    assert page.page_errors == []
