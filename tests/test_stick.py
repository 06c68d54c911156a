"""The person's input devices as a stick (agents.stick): no pygame needed."""

from __future__ import annotations

import numpy as np
import pytest

from agents.stick import GamepadStick, KeyboardStick

DT = 0.05


def test_keyboard_stick_is_rate_limited_toward_a_held_key():
    s = KeyboardStick(rise=4.0, fall=6.0)
    values = [s.update({"right"}, DT)[0] for _ in range(7)]
    np.testing.assert_allclose(values[:5], [0.2, 0.4, 0.6, 0.8, 1.0])
    assert values[5:] == [1.0, 1.0]  # never past the target
    assert s.value[1] == 0.0


def test_keyboard_stick_returns_to_centre_when_released():
    s = KeyboardStick(rise=4.0, fall=6.0)
    for _ in range(5):
        s.update({"up"}, DT)
    assert s.value[1] == pytest.approx(1.0)
    back = [s.update(set(), DT)[1] for _ in range(5)]
    np.testing.assert_allclose(back, [0.7, 0.4, 0.1, 0.0, 0.0], atol=1e-12)


def test_keyboard_stick_opposite_keys_cancel_and_reversal_brakes_fast():
    s = KeyboardStick(rise=4.0, fall=6.0)
    for _ in range(5):
        s.update({"left"}, DT)
    assert s.value[0] == pytest.approx(-1.0)
    assert s.update({"left", "right"}, DT)[0] == pytest.approx(-0.7)  # both held: back to centre
    assert s.update({"right"}, DT)[0] == pytest.approx(-0.4)  # reversal at max(rise, fall)
    s.reset()
    np.testing.assert_array_equal(s.value, [0.0, 0.0])


def test_keyboard_stick_refuses_bad_input():
    with pytest.raises(ValueError, match="rise must be finite and > 0"):
        KeyboardStick(rise=0.0)
    with pytest.raises(TypeError, match="fall must be a real number"):
        KeyboardStick(fall="fast")
    s = KeyboardStick()
    with pytest.raises(ValueError, match=r"unknown direction\(s\) \['jump'\]"):
        s.update({"jump"}, DT)
    with pytest.raises(ValueError, match="dt must be finite and > 0"):
        s.update(set(), 0.0)


def test_gamepad_stick_dead_zone_rescale_and_flipped_y():
    g = GamepadStick(dead_zone=0.1)
    g.move(0, 0.05)
    g.move(1, -1.0)  # pygame's y points down: full up
    np.testing.assert_allclose(g.stick(), [0.0, 1.0])
    g.move(0, 0.55)
    g.move(3, 0.9)  # another axis: ignored
    np.testing.assert_allclose(g.stick(), [0.5, 1.0])
    g.move(0, -7.0)  # clipped
    assert g.stick()[0] == -1.0
    g.reset()
    np.testing.assert_array_equal(g.stick(), [0.0, 0.0])
    with pytest.raises(ValueError, match="dead_zone must be in"):
        GamepadStick(dead_zone=1.0)
    with pytest.raises(ValueError, match="axes must be two different"):
        GamepadStick(axes=(1, 1))
