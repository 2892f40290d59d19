"""The attention GIF of ``kgrl explain`` (paper Figure 4, animated): its frames, their size, bad options."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from kgrl.errors import ConfigError
from kgrl.explain import AttentionTrace, animate_trace


def synthetic_trace(steps: int, frame_shape: tuple[int, int] = (48, 64)) -> AttentionTrace:
    rng = np.random.default_rng(0)
    get_key = rng.uniform(size=steps)
    return AttentionTrace(
        weights={"inner": list(1 - get_key), "get_key": list(get_key)},
        actions=[0] * steps,
        rewards=[0.0] * steps,
        events=[(2, "pick up key")],
        frames=[rng.integers(0, 256, size=(*frame_shape, 3), dtype=np.uint8) for _ in range(steps)],
    )


@pytest.mark.parametrize(("steps", "stride", "frames"), [(7, 1, 7), (7, 3, 3), (6, 3, 2), (1, 4, 1)])
def test_the_gif_has_one_frame_per_stride_steps_at_the_requested_height(tmp_path, steps, stride, frames):
    path = animate_trace(synthetic_trace(steps), tmp_path / "a.gif", title="t", stride=stride, size=64)
    gif = Image.open(path)
    assert gif.n_frames == frames  # steps 0, stride, 2 stride, ...
    # The env's frame scaled to 64 pixels high (64 * 64 / 48 wide) beside a plot twice as wide as high.
    assert gif.size == (85 + 128, 64)
    gif.seek(gif.n_frames - 1)
    assert gif.convert("RGB").size == (85 + 128, 64)


def test_the_gif_shows_the_env_frame_and_moves_its_cursor(tmp_path):
    trace = synthetic_trace(5)
    trace.frames = [np.full((48, 64, 3), 40 * i, dtype=np.uint8) for i in range(5)]  # one grey level a step
    gif = Image.open(animate_trace(trace, tmp_path / "a.gif", stride=2, size=48))
    panels = []
    for i, step in enumerate([0, 2, 4]):
        gif.seek(i)
        image = np.asarray(gif.convert("RGB")).astype(int)
        # The env's frame fills the left, below the step's label.
        assert np.abs(image[40:, :60] - 40 * step).max() <= 8
        panels.append(image[:, 64:])
    assert np.abs(panels[0] - panels[1]).sum() > 0 and np.abs(panels[1] - panels[2]).sum() > 0


@pytest.mark.parametrize(("option", "value", "says"), [("stride", 0, "stride"), ("size", 8, "size")])
def test_a_stride_or_size_the_gif_cannot_use_is_refused_by_name(tmp_path, option, value, says):
    with pytest.raises(ConfigError, match=says):
        animate_trace(synthetic_trace(3), tmp_path / "a.gif", **{option: value})
    assert not (tmp_path / "a.gif").exists()
