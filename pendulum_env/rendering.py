"""Rendering: a numpy-only rasterizer for ``"rgb_array"`` and a pygame window for ``"human"``.

The frame shows the rail, the track limits (red marks at ``±track_limit``), the cart, the rod and
the bob, in a fixed world window sized from the track and the rod length, so frames of one env are
comparable. No display or pygame is needed for ``"rgb_array"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled
from numpy.typing import ArrayLike, NDArray

from pendulum_env.dynamics import CartPendulumParams

__all__ = ["HumanRenderer", "render_frame"]

BACKGROUND = (255, 255, 255)
RAIL = (90, 90, 90)
LIMIT = (200, 40, 40)
CART = (40, 40, 40)
ROD = (202, 152, 101)
BOB = (70, 90, 200)
PIVOT = (129, 132, 203)


def _disc(img: NDArray[np.uint8], cx: float, cy: float, r: float, color: tuple[int, ...]) -> None:
    """Fill the pixels whose centres lie within ``r`` of (cx, cy) (pixel units)."""
    h, w, _ = img.shape
    r0, r1 = max(int(cy - r), 0), min(int(cy + r) + 2, h)
    c0, c1 = max(int(cx - r), 0), min(int(cx + r) + 2, w)
    if r0 >= r1 or c0 >= c1:
        return
    yy, xx = np.ogrid[r0:r1, c0:c1]
    mask = (xx + 0.5 - cx) ** 2 + (yy + 0.5 - cy) ** 2 <= r * r
    img[r0:r1, c0:c1][mask] = color


def _segment(
    img: NDArray[np.uint8],
    p: tuple[float, float],
    q: tuple[float, float],
    half_width: float,
    color: tuple[int, ...],
) -> None:
    """Fill a thick segment from p to q (pixel units, (col, row)) with round ends."""
    h, w, _ = img.shape
    (px, py), (qx, qy) = p, q
    r0 = max(int(min(py, qy) - half_width), 0)
    r1 = min(int(max(py, qy) + half_width) + 2, h)
    c0 = max(int(min(px, qx) - half_width), 0)
    c1 = min(int(max(px, qx) + half_width) + 2, w)
    if r0 >= r1 or c0 >= c1:
        return
    yy, xx = np.ogrid[r0:r1, c0:c1]
    dx, dy = qx - px, qy - py
    length2 = dx * dx + dy * dy
    # Parameter of the closest point on the segment, clamped to [0, 1].
    t = ((xx + 0.5 - px) * dx + (yy + 0.5 - py) * dy) / length2 if length2 > 0 else 0.0 * xx
    t = np.clip(t, 0.0, 1.0)
    d2 = (xx + 0.5 - px - t * dx) ** 2 + (yy + 0.5 - py - t * dy) ** 2
    img[r0:r1, c0:c1][d2 <= half_width * half_width] = color


def render_frame(
    state: ArrayLike,
    params: CartPendulumParams | None = None,
    track_limit: float = 0.5,
    width: int = 600,
    height: int = 400,
) -> NDArray[np.uint8]:
    """Draw the cart-pendulum in state ``[x, v, θ, ω]`` as an RGB image.

    Parameters
    ----------
    state : array_like, shape (4,)
        Only ``x`` [m] and ``θ`` [rad] are drawn.
    params : CartPendulumParams, optional
        For the rod length (Table 1 defaults when omitted).
    track_limit : float
        Half travel of the track [m], drawn as red limit marks.
    width, height : int
        Frame size [pixels].

    Returns
    -------
    ndarray, shape (height, width, 3), dtype uint8
    """
    params = CartPendulumParams() if params is None else params
    s = np.asarray(state, dtype=np.float64)
    if s.shape != (4,):
        raise ValueError(f"state must have shape (4,), got {s.shape}")
    if width < 16 or height < 16:
        raise ValueError(f"frame must be at least 16x16 pixels, got {width}x{height}")
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[...] = BACKGROUND
    x, th = float(s[0]), float(s[2])
    length = params.pole_length

    # World window: the track plus one rod length each side, horizontally; the rod's full swing
    # vertically. Pixels per metre is the same on both axes.
    half_w = track_limit + 1.15 * length
    scale = min(width / (2.0 * half_w), height / (2.6 * length))
    cx0 = width / 2.0
    rail_y = height / 2.0 + 0.1 * length * scale

    def to_px(wx: float, wy: float) -> tuple[float, float]:
        return cx0 + wx * scale, rail_y - wy * scale

    # Rail and track-limit marks.
    thick = max(1, round(height / 200))
    img[int(rail_y) - thick : int(rail_y) + thick + 1, :] = RAIL
    for sign in (-1.0, 1.0):
        col = round(cx0 + sign * track_limit * scale)
        mark = int(0.12 * length * scale) + 2
        img[
            max(int(rail_y) - mark, 0) : int(rail_y) + mark + 1,
            max(col - thick, 0) : col + thick + 1,
        ] = LIMIT

    if not (np.isfinite(x) and np.isfinite(th)):
        return img  # nothing sensible to draw

    # Cart: a rectangle centred on the pivot (clipped to the frame when it leaves the window).
    cart_w, cart_h = 0.5 * length * scale, 0.25 * length * scale
    px, py = to_px(x, 0.0)
    r0, r1 = int(py - cart_h / 2), int(py + cart_h / 2) + 1
    c0, c1 = int(px - cart_w / 2), int(px + cart_w / 2) + 1
    r0, r1 = max(r0, 0), min(r1, height)
    c0, c1 = max(c0, 0), min(c1, width)
    if r0 < r1 and c0 < c1:
        img[r0:r1, c0:c1] = CART

    # Rod and bob: the bob is at (x + l sin θ, l cos θ).
    bx, by = to_px(x + length * np.sin(th), length * np.cos(th))
    _segment(img, (px, py), (bx, by), max(1.5, 0.02 * length * scale), ROD)
    _disc(img, bx, by, max(3.0, 0.07 * length * scale), BOB)
    _disc(img, px, py, max(2.0, 0.03 * length * scale), PIVOT)
    return img


class HumanRenderer:
    """A pygame window that shows frames at a given rate.

    Raises
    ------
    gymnasium.error.DependencyNotInstalled
        If pygame is not installed.
    """

    def __init__(self, fps: float = 100.0) -> None:
        try:
            import pygame
        except ImportError as exc:
            raise DependencyNotInstalled(
                'render_mode="human" needs pygame, which is not installed: run '
                '`pip install "koopman-pendulum[human]"` (or `pip install pygame`)'
            ) from exc
        self._pygame: Any = pygame
        self._fps = fps
        self._screen: Any = None
        self._clock: Any = None

    def show(self, frame: NDArray[np.uint8]) -> None:
        """Blit an (H, W, 3) frame to the window, opening it on first use."""
        pygame = self._pygame
        h, w, _ = frame.shape
        if self._screen is None:
            pygame.display.init()  # not pygame.init(): no audio device needed
            pygame.display.set_caption("CartPendulum")
            self._screen = pygame.display.set_mode((w, h))
            self._clock = pygame.time.Clock()
        surface = pygame.surfarray.make_surface(np.ascontiguousarray(frame.transpose(1, 0, 2)))
        self._screen.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self._fps)

    def close(self) -> None:
        """Close the window."""
        if self._screen is not None:
            self._pygame.display.quit()
            self._screen = None
