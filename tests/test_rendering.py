"""Rendering: the numpy rasterizer and the pygame window."""

from __future__ import annotations

import math
import os
import sys

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import DependencyNotInstalled

import pendulum_env  # noqa: F401  (registers the ids)
from pendulum_env import CartPendulumEnv, CartPendulumParams
from pendulum_env.rendering import BOB, CART, LIMIT, render_frame


def mask(frame, color):
    return np.all(frame == np.array(color, dtype=np.uint8), axis=-1)


def test_frame_shape_and_dtype():
    frame = render_frame([0.0, 0.0, math.pi, 0.0])
    assert frame.shape == (400, 600, 3) and frame.dtype == np.uint8
    small = render_frame([0.1, 0.0, 1.0, 0.0], CartPendulumParams(), 0.5, width=120, height=80)
    assert small.shape == (80, 120, 3)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        render_frame([0.0, 0.0])


def test_frame_shows_cart_rod_bob_and_limits():
    up = render_frame([0.0, 0.0, 0.0, 0.0])
    down = render_frame([0.0, 0.0, math.pi, 0.0])
    for frame in (up, down):
        assert mask(frame, CART).any() and mask(frame, BOB).any() and mask(frame, LIMIT).any()
    rows_up = np.nonzero(mask(up, BOB).any(axis=1))[0]
    rows_down = np.nonzero(mask(down, BOB).any(axis=1))[0]
    rows_cart = np.nonzero(mask(up, CART).any(axis=1))[0]
    assert rows_up.max() < rows_cart.min() < rows_cart.max() < rows_down.min()  # bob above/below
    # the bob is at x + l sin θ: θ > 0 puts it to the right of the cart
    right = render_frame([0.0, 0.0, 0.5, 0.0])
    cols_cart = np.nonzero(mask(right, CART).any(axis=0))[0]
    assert np.nonzero(mask(right, BOB).any(axis=0))[0].min() > cols_cart.mean()


def test_frame_changes_with_state():
    base = render_frame([0.0, 0.0, 0.0, 0.0])
    assert not np.array_equal(base, render_frame([0.2, 0.0, 0.0, 0.0]))
    assert not np.array_equal(base, render_frame([0.0, 0.0, 0.3, 0.0]))
    # velocities are not drawn
    np.testing.assert_array_equal(base, render_frame([0.0, 1.0, 0.0, 2.0]))
    # the cart moves right with x
    c0 = np.nonzero(mask(base, CART).any(axis=0))[0].mean()
    c1 = np.nonzero(mask(render_frame([0.2, 0.0, 0.0, 0.0]), CART).any(axis=0))[0].mean()
    assert c1 > c0 + 10


def test_frames_outside_the_window_and_nonfinite_do_not_fail():
    for state in ([5.0, 0.0, 0.0, 0.0], [-5.0, 0.0, 2.0, 0.0], [np.nan, 0.0, np.inf, 0.0]):
        assert render_frame(state).shape == (400, 600, 3)


def test_env_rgb_array():
    env = gym.make("pendulum_env/CartPendulumSwingUp-v0", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    env.step(np.array([1.0], dtype=np.float32))
    for _ in range(20):
        env.step(np.array([1.0], dtype=np.float32))
    second = env.render()
    assert first.shape == (400, 600, 3) and first.dtype == np.uint8
    assert not np.array_equal(first, second)


def test_render_without_mode_warns_and_returns_none():
    env = CartPendulumEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_human_mode_with_pygame():
    pytest.importorskip("pygame")
    env = CartPendulumEnv(render_mode="human")
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([0.5], dtype=np.float32))
    assert env.render() is None
    env.close()
    env.close()  # idempotent


def test_human_mode_without_pygame_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)  # makes `import pygame` fail
    env = CartPendulumEnv(render_mode="human")
    with pytest.raises(DependencyNotInstalled, match=r"koopman-pendulum\[human\]"):
        env.reset(seed=0)
    # rgb_array needs no pygame
    env = CartPendulumEnv(render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == (400, 600, 3)
