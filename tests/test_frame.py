"""The frame a person can read (safeshare_env.frame): authority in colour and words, the legend,
the arrows, and a view that follows the state; render_mode='human' headless."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import safeshare_env  # noqa: F401
from safeshare_env.frame import PANEL_COLORS, FollowView, FrameRenderer, FrameState, region_name
from safeshare_env.render import COLORS
from safeshare_env.sets import AdmissibleSet, box_17

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def _state(p, authority=-1, **kw):
    base = dict(p=np.asarray(p, dtype=float), trail=np.zeros((0, 2)), authority=authority, t=1.25,
                u_h=np.array([1.0, 0.0]), u_s=np.array([0.0, 1.0]), input_scale=1.0, margin=0.5, region=0,
                env_id="safeshare/Box-v0", filter_label="state")
    base.update(kw)
    return FrameState(**base)


@pytest.fixture(scope="module")
def frames():
    return FrameRenderer(AdmissibleSet(*box_17()), FollowView([-1.0, -0.5], [3.0, 4.0]))


def _has(img, color):
    return bool(np.any(np.all(img == np.array(color, dtype=np.uint8), axis=-1)))


def test_authority_shows_as_the_border_colour_and_the_panel_label(frames):
    op = frames.draw(_state([1.0, 1.0], -1))
    ct = frames.draw(_state([1.0, 1.0], 0, region=2))
    P = frames.plane
    assert tuple(op[P // 2, 1]) == COLORS["operator"] and tuple(ct[P // 2, 1]) == COLORS["controller"]
    # the authority label's box in the panel has the same colour
    panel_op, panel_ct = op[:, P:], ct[:, P:]
    assert _has(panel_op, COLORS["operator"]) and not _has(panel_op, COLORS["controller"][:2] + (1,))
    assert np.sum(np.all(panel_ct == COLORS["controller"], axis=-1)) > 1000  # the label box, not only a swatch
    assert op.shape == (P, P + frames.panel_width, 3) and op.dtype == np.uint8


def test_legend_swatches_and_arrows_are_drawn(frames):
    img = frames.draw(_state([1.0, 1.0]))
    panel = img[:, frames.plane:]
    for key in ("trail", "goal", "reference", "operator", "controller"):
        assert _has(panel, COLORS[key]), key  # every element of the plane has its swatch
    plane = img[:, : frames.plane]
    r, c = frames.renderer.world_to_pixel(np.array([1.0, 1.0]))
    # u_h = (1, 0): the stick arrow runs right of p; u_s = (0, 1): the applied arrow runs up
    assert tuple(plane[int(r), int(c) + 40]) == PANEL_COLORS["stick"]
    assert tuple(plane[int(r) - 40, int(c)]) == PANEL_COLORS["applied"]
    assert region_name(None) == "-" and region_name(1) == "hysteresis"
    with pytest.raises(ValueError, match="region code must be 0, 1 or 2"):
        region_name(5)


def test_view_follows_the_state_by_half_windows():
    v = FollowView([0.0, 0.0], [4.0, 4.0], pad=0.0)
    assert not v.follow([2.0, 2.0])
    assert v.follow([9.0, 2.0])  # far to the right
    assert v.low[0] + v.edge * v.side <= 9.0 <= v.high[0] - v.edge * v.side
    assert v.low[1] == 0.0  # the other axis stays
    v.reset()
    np.testing.assert_array_equal(v.low, [0.0, 0.0])
    with pytest.raises(ValueError, match="need low < high"):
        FollowView([0.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="edge must be in"):
        FollowView([0.0, 0.0], [1.0, 1.0], edge=0.5)


def test_env_frame_follows_p_out_of_the_fitted_window():
    env = gym.make("safeshare/Obstacle-v0", render_mode="rgb_array")
    env.reset(seed=0)
    base = env.unwrapped
    fitted = base.render()
    home = base._renderer.view.low.copy()
    for _ in range(40):  # unfiltered, a full stick down-left leaves the fitted window
        env.step(np.array([-1.0, -1.0], dtype=np.float32))
    p = base.state[:2]
    frame = base.render()
    view = base._renderer.view
    assert not np.array_equal(view.low, home)
    assert np.all(view.low < p) and np.all(p < view.high)
    r, c = base._renderer.renderer.world_to_pixel(p)
    # p is drawn, not only its trail (up-right of its centre: the arrows run down-left)
    assert tuple(frame[int(r) - 3, int(c) + 3]) == COLORS["operator"]
    assert frame.shape == fitted.shape
    env.reset(seed=0)
    np.testing.assert_array_equal(base._renderer.view.low, home)  # a new episode: the fitted view


def test_human_render_mode_opens_a_window_headless():
    pytest.importorskip("pygame")
    env = gym.make("safeshare/Box-v0", render_mode="human", safety_filter="state")
    assert "human" in env.metadata["render_modes"]
    env.reset(seed=0)
    assert env.step(np.zeros(2, dtype=np.float32))[0].dtype == np.float32
    assert env.render() is None
    assert env.unwrapped._window is not None
    env.close()
    assert env.unwrapped._window is None
