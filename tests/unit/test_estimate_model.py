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
    tiles, small_tiles = 10 * 6, 5 * 3
    assert fe.method == "probe"
    # F: the 8x8 launch's time; c: the half-size frame's time less F and its further
    # launches (the budgets' prior each), per pixel; then F + launches + c x pixels
    t_tiny = fake.F + fake.C * 64 * 4
    took = fake.F + fake.C * 640 * 360 * 4
    c = (took - t_tiny - (small_tiles - 1) * LAUNCH_S_PRIOR) / (640 * 360)
    want = t_tiny + (tiles - 1) * LAUNCH_S_PRIOR + c * 1280 * 720
    assert fe.render_seconds == pytest.approx(want, rel=1e-12)
    # The probe: a warm-up and a timing launch of 8x8, then the frame at half its size.
    assert fake.rects == [(8, 8), (8, 8), (640, 360)]
    assert fe.probe_fraction == 0.25


def test_a_small_frame_is_measured(fake) -> None:
    fe = E.estimate_frame(fake, scene(64, 48))
    assert fe.method == "measured" and fake.rects[-1] == (64, 48)
    assert fe.render_seconds == pytest.approx(fake.F + fake.C * 64 * 48)


def test_a_budget_costs_its_budget(fake) -> None:
    s = parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "image": {"width": 640, "height": 480, "budget_ms": 250},
        }
    )
    fe = E.estimate_frame(fake, s)
    assert fe.method == "budget" and fe.render_seconds == 0.25
