"""Top-down sketch of the merge: both roads, the conflict point, both vehicles and their speeds."""

from __future__ import annotations

import math
import warnings

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from merge_env.config import MergeRampConfig
from merge_env.metrics import conflict_distance

RAMP_ANGLE = math.radians(20.0)
VEHICLE_LENGTH, VEHICLE_WIDTH = 4.5, 2.0
CAV_COLOR, HDV_COLOR = "tab:blue", "tab:orange"


def ramp_xy(z: float, config: MergeRampConfig) -> tuple[float, float]:
    """Drawing coordinates (m) of ramp position ``z``; past the conflict point it is the main lane."""
    back = config.conflict_point - z
    if back <= 0.0:
        return z, 0.0
    return config.conflict_point - back * math.cos(RAMP_ANGLE), -back * math.sin(RAMP_ANGLE)


class Renderer:
    """Draws frames with matplotlib's Agg canvas, so it needs no display.

    With ``human=True`` each frame is also shown in a pyplot window when an interactive
    backend is available; headless, frames are still drawn and a warning says why none shows.
    """

    def __init__(self, config: MergeRampConfig, human: bool = False, size_px: tuple[int, int] = (720, 300)):
        self.config = config
        self.human = human
        dpi = 100
        self.figure = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes((0.02, 0.02, 0.96, 0.86))
        self._window = None
        self._warned = False

    def draw(self, state: tuple, time_s: float) -> np.ndarray:
        """The frame for ``state = (z1, v1, u1, z2, v2, u2)`` at ``time_s`` as an (H, W, 3) uint8 array."""
        c = self.config
        z1, v1, _, z2, v2, _ = (float(x) for x in state)
        self._roads()
        self._vehicle(z1, 0.0, 0.0, CAV_COLOR, f"CAV {v1:4.1f} m/s")
        self._vehicle(*self._place(z2, ramp=True), HDV_COLOR, f"HDV {v2:4.1f} m/s")
        d = conflict_distance(z1, z2, c.conflict_point, np)
        return self._frame(f"t = {time_s:5.1f} s    conflict distance d = {float(d):5.1f} m")

    def draw_traffic(self, z, ramp, cav, ego: int | None, time_s: float) -> np.ndarray:
        """The frame of vehicles at positions ``z`` (m), on the ramp where ``ramp``, CAVs where
        ``cav`` (the ``ego``-th, if any, labelled), at ``time_s``, as an (H, W, 3) uint8 array."""
        self._roads()
        for i, (zi, on_ramp, is_cav) in enumerate(zip(z, ramp, cav)):
            if -VEHICLE_LENGTH <= zi <= self.config.z_end + 10.0:
                label = "ego" if i == ego else ""
                self._vehicle(*self._place(float(zi), bool(on_ramp)), CAV_COLOR if is_cav else HDV_COLOR, label)
        return self._frame(f"t = {time_s:5.1f} s    {len(z)} vehicles")

    def _roads(self) -> None:
        c, ax = self.config, self.ax
        ax.clear()
        ax.set_xlim(-5.0, c.z_end + 10.0)
        ax.set_ylim(-c.conflict_point * math.sin(RAMP_ANGLE) - 5.0, 10.0)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.plot([0.0, c.z_end + 10.0], [0.0, 0.0], color="0.6", lw=8, solid_capstyle="butt", zorder=0)
        ramp_start = ramp_xy(0.0, c)
        ax.plot([ramp_start[0], c.conflict_point], [ramp_start[1], 0.0], color="0.6", lw=8, zorder=0)
        ax.add_patch(Circle((c.conflict_point, 0.0), 1.2, color="red", zorder=1))
        ax.axvline(c.z_end, color="0.3", ls="--", lw=1)

    def _place(self, z: float, ramp: bool) -> tuple[float, float, float]:
        """Drawing ``(x, y, angle)`` of position ``z`` on the main road or the ramp."""
        if not ramp:
            return z, 0.0, 0.0
        x, y = ramp_xy(z, self.config)
        return x, y, RAMP_ANGLE if z < self.config.conflict_point else 0.0

    def _frame(self, title: str) -> np.ndarray:
        self.ax.set_title(title, fontsize=10)
        self.canvas.draw()
        frame = np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            self._show(frame)
        return frame

    def _vehicle(self, x: float, y: float, angle: float, color: str, label: str) -> None:
        dx, dy = math.cos(angle), math.sin(angle)
        corner = (x - VEHICLE_LENGTH * dx + VEHICLE_WIDTH / 2 * dy, y - VEHICLE_LENGTH * dy - VEHICLE_WIDTH / 2 * dx)
        self.ax.add_patch(
            Rectangle(corner, VEHICLE_LENGTH, VEHICLE_WIDTH, angle=math.degrees(angle), color=color, zorder=2)
        )
        if not label:
            return
        self.ax.annotate(
            label,
            (x, y),
            xytext=(0, 12 if color == CAV_COLOR else -16),
            textcoords="offset points",
            ha="center",
            fontsize=8,
            color=color,
        )

    def _show(self, frame: np.ndarray) -> None:
        import matplotlib
        import matplotlib.pyplot as plt

        if not matplotlib.get_backend().lower().endswith("agg") or "inline" in matplotlib.get_backend():
            if self._window is None:
                fig = plt.figure("MergeRamp-v0")
                self._window = fig.add_axes((0, 0, 1, 1)).imshow(frame)
                fig.axes[0].axis("off")
            self._window.set_data(frame)
            plt.pause(1.0 / 30.0)
        elif not self._warned:
            warnings.warn(
                f"render_mode='human' needs an interactive matplotlib backend (now {matplotlib.get_backend()!r}); "
                "frames are drawn but not shown",
                stacklevel=3,
            )
            self._warned = True

    def close(self) -> None:
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window.figure)
            self._window = None
