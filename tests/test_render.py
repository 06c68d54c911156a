"""The numpy rasteriser for 2-D environments."""

import numpy as np
import pytest

from safeshare_env.render import COLORS, PlaneRenderer
from safeshare_env.sets import AdmissibleSet, box_17, set_18

LOW, HIGH = np.array([-2.0, -1.5]), np.array([5.0, 5.0])


@pytest.fixture
def renderer():
    return PlaneRenderer(AdmissibleSet(*box_17()), LOW, HIGH, size=(400, 400))


def pixel(r: PlaneRenderer, img, point):
    row, col = r.world_to_pixel(np.asarray(point, float))
    return tuple(int(v) for v in img[row, col])


def test_frame_shape_and_dtype(renderer):
    img = renderer.draw(np.zeros((0, 2)), np.array([1.0, 1.0]), True)
    assert img.shape == (400, 400, 3) and img.dtype == np.uint8
    r = PlaneRenderer(AdmissibleSet(*box_17()), LOW, HIGH, size=(300, 200))
    assert r.draw([[0, 0], [1, 1]], [0.5, 0.5], False).shape == (300, 200, 3)
    assert r.background.shape == (300, 200, 3)


def test_background_inside_vs_outside_box_17(renderer):
    bg = renderer.background
    # set (17): p1 >= -1, -0.5 <= p2 <= 4
    for q in ([0.5, 1.0], [3.0, 3.0], [-0.5, -0.2], [4.5, 3.8]):
        assert pixel(renderer, bg, q) == COLORS["admissible"], q
    for q in ([-1.5, 1.0], [2.0, -1.0], [2.0, 4.5], [-1.8, 4.8]):
        assert pixel(renderer, bg, q) == COLORS["forbidden"], q
    # the boundary p1 = -1 is dark
    assert pixel(renderer, bg, [-1.0, 2.0]) == COLORS["boundary"]
    assert pixel(renderer, bg, [2.5, 4.0]) == COLORS["boundary"]
    # the inside mask agrees with the set
    S, T = box_17()
    rows, cols = np.meshgrid(np.arange(400), np.arange(400), indexing="ij")
    xs = LOW[0] + (cols + 0.5) * (HIGH[0] - LOW[0]) / 400
    ys = HIGH[1] - (rows + 0.5) * (HIGH[1] - LOW[1]) / 400
    want = np.all(np.stack([xs, ys], -1) @ S.T + T <= 0, axis=-1)
    np.testing.assert_array_equal(renderer.inside, want)


def test_obstacle_is_shaded():
    S, T, obs = set_18()
    r = PlaneRenderer(AdmissibleSet(S, T, obs), [0.0, 0.0], [5.0, 4.0])
    assert pixel(r, r.background, [3.0, 1.5]) == COLORS["forbidden"]  # inside the diamond
    assert pixel(r, r.background, [1.0, 1.5]) == COLORS["admissible"]
    assert pixel(r, r.background, [1.0, 3.5]) == COLORS["forbidden"]  # above p2 = 3


def test_disc_colour_follows_authority(renderer):
    p = np.array([1.0, 1.0])
    op = renderer.draw(np.zeros((0, 2)), p, True)
    ct = renderer.draw(np.zeros((0, 2)), p, False)
    assert pixel(renderer, op, p) == COLORS["operator"]
    assert pixel(renderer, ct, p) == COLORS["controller"]
    diff = np.any(op != ct, axis=-1)
    assert 50 < diff.sum() < 400  # a disc of radius 6 px, nothing else changed
    with pytest.raises(TypeError, match="bool"):
        renderer.draw(np.zeros((0, 2)), p, 1)


def test_trail_goal_and_reference(renderer):
    trail = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    before = renderer.background.copy()
    img = renderer.draw(trail, [3.5, 3.5], True, goal=[4.0, 1.0], reference=[0.5, 3.0])
    for q in ([1.0, 0.0], [2.0, 1.0], [0.2, 0.0]):
        assert pixel(renderer, img, q) == COLORS["trail"], q
    assert pixel(renderer, img, [4.0, 1.0]) == COLORS["goal"]
    assert pixel(renderer, img, [0.5, 3.0]) == COLORS["reference"]
    # the polyline is connected: every column between the two x's of the first segment is hit
    row, c0 = renderer.world_to_pixel(np.array([0.0, 0.0]))
    _, c1 = renderer.world_to_pixel(np.array([2.0, 0.0]))
    hit = np.all(img[row, c0 : c1 + 1] == COLORS["trail"], axis=-1)
    assert hit.all()
    # the background is not modified by drawing
    np.testing.assert_array_equal(renderer.background, before)
    assert not renderer.background.flags.writeable


def test_points_outside_the_window_are_clipped(renderer):
    img = renderer.draw([[-100.0, -100.0], [100.0, 100.0]], [50.0, 50.0], False, goal=[-9.0, 9.0])
    assert img.shape == (400, 400, 3)


def test_bad_inputs(renderer):
    with pytest.raises(ValueError, match="trail"):
        renderer.draw(np.zeros((3, 3)), [0, 0], True)
    with pytest.raises(ValueError, match="p has shape"):
        renderer.draw(np.zeros((0, 2)), [0, 0, 0], True)
    with pytest.raises(ValueError, match="non-finite"):
        renderer.draw(np.zeros((0, 2)), [np.nan, 0], True)
    with pytest.raises(ValueError, match="low < high"):
        PlaneRenderer(AdmissibleSet(*box_17()), [1, 1], [0, 2])
    with pytest.raises(TypeError, match="margin"):
        PlaneRenderer(object(), LOW, HIGH)
    with pytest.raises(ValueError, match="2-D"):
        PlaneRenderer(AdmissibleSet(np.eye(3), -np.ones(3)), [0, 0], [1, 1])
    with pytest.raises(TypeError, match="size"):
        PlaneRenderer(AdmissibleSet(*box_17()), LOW, HIGH, size=(400.0, 400))


def test_env_render_rgb_array_and_check_env_render_check():
    import warnings

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    for env_id in ("safeshare/Box-v0", "safeshare/Obstacle-v0"):
        env = gym.make(env_id, render_mode="rgb_array", safety_filter="state")
        env.reset(seed=0)
        for _ in range(5):
            env.step(env.action_space.sample())
        frame = env.render()
        assert frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.ndim == 3
        assert env.metadata["render_fps"] > 0
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(gym.make(env_id, render_mode="rgb_array").unwrapped)
