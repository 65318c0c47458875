"""The estimate's arithmetic on a fake clock: a fake engine whose launches cost a fixed
time plus a time per pixel-sample must be predicted exactly as the module docstring of
tessera.estimate says, and the probe must cover the frame as stated."""

from __future__ import annotations

import pytest
from tessera import estimate as E
from tessera.engine import compile_with_assets
from tessera.progressive import LAUNCH_S_PRIOR
from tessera.scene.parse import parse_scene


class FakeEngine:
    """Compiles for real; a launch of w x h pixels advances the clock by F + c w h s."""

    F, C = 0.004, 2e-7

    def __init__(self, clock: list[float]) -> None:
        self.clock = clock
        self.rects: list[tuple[int, int]] = []
        self.max_scene_bytes = None

    def compile(self, scene, **kw):
        return compile_with_assets(scene)

    def render_compiled(self, cs, **kw):
        self.rects.append((cs.width, cs.height))
        self.clock[0] += self.F + self.C * cs.width * cs.height * cs.samples


@pytest.fixture
def fake(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(E.time, "perf_counter", lambda: clock[0])
    return FakeEngine(clock)


def scene(w: int, h: int, samples: int = 1):
    return parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "image": {"width": w, "height": h, "samples": samples},
            "objects": [{"type": "sphere"}],
        }
    )


def test_a_big_frame_is_predicted_from_the_probe(fake) -> None:
    fe = E.estimate_frame(fake, scene(1280, 720, 4))
    tiles = 10 * 6
    want = fake.F + (tiles - 1) * LAUNCH_S_PRIOR + fake.C * 1280 * 720 * 4
    assert fe.method == "probe"
    assert fe.render_seconds == pytest.approx(want, rel=1e-12)
    # The probe: a warm-up and a timing launch of 8x8, then whole 128-pixel blocks.
    assert fake.rects[:2] == [(8, 8), (8, 8)]
    blocks = fake.rects[2:]
    probed = sum(w * h for w, h in blocks)
    assert probed * 4 >= E.EXACT_PIXEL_SAMPLES and fe.probe_fraction == probed / (1280 * 720)
    assert fe.probe_fraction <= 0.25


def test_a_small_frame_is_measured(fake) -> None:
    fe = E.estimate_frame(fake, scene(64, 48))
    assert fe.method == "measured" and fake.rects[-1] == (64, 48)
    assert fe.render_seconds == pytest.approx(fake.F + fake.C * 64 * 48)


def test_probe_blocks_spread_over_rows_and_columns() -> None:
    blocks = E.probe_blocks(3840, 2160, 3840 * 2160)
    rows = {y for _, y, _, _ in blocks}
    cols = {x for x, _, _, _ in blocks}
    assert len(rows) >= 10 and len(cols) >= 10
    assert all(w <= 128 and h <= 128 for *_, w, h in blocks)
    px = sum(w * h for *_, w, h in blocks)
    assert E.PROBE_SHARE * 3840 * 2160 - 128 * 128 <= px <= 2 * E.PROBE_SHARE * 3840 * 2160


def test_a_budget_costs_its_budget(fake) -> None:
    s = parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "image": {"width": 640, "height": 480, "budget_ms": 250},
        }
    )
    fe = E.estimate_frame(fake, s)
    assert fe.method == "budget" and fe.render_seconds == 0.25
