"""Matplotlib frame of the circular-motion task.

The figure and its artists are built once; each frame only moves them, so a
500-step episode costs 500 redraws, not 500 figure constructions.
"""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

_EXTENT = 1.3
_FORBIDDEN = "#f4a6a6"


class CircleFrame:
    """The unit circle, the floor, their latest measurement, the mass and the goal.

    ``interactive=False`` draws off-screen on an Agg canvas (no pyplot, so the
    process-wide backend is left alone); ``interactive=True`` opens a pyplot
    window, which needs a GUI backend.
    """

    def __init__(self, radius: float, floor_offset: float, *, interactive: bool,
                 size_px: int = 400, dpi: int = 100):
        figsize = (size_px / dpi, size_px / dpi)
        if interactive:
            import matplotlib.pyplot as plt

            self._plt = plt
            self.figure = plt.figure(figsize=figsize, dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            self._plt = None
            self.figure = Figure(figsize=figsize, dpi=dpi)
            FigureCanvasAgg(self.figure)

        ax = self.figure.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_xlim(-_EXTENT, _EXTENT)
        ax.set_ylim(-_EXTENT, _EXTENT)
        ax.set_aspect("equal")
        ax.set_axis_off()

        ax.add_patch(Circle((0.0, 0.0), radius, fill=False, color="tab:blue", lw=2))
        ax.axhspan(-_EXTENT, -floor_offset, color=_FORBIDDEN, alpha=0.5, lw=0)
        ax.axhline(-floor_offset, color="tab:red", lw=2)
        self._measured_circle = ax.add_patch(
            Circle((0.0, 0.0), radius, fill=False, color="tab:blue", lw=1, ls="--"))
        self._measured_floor = ax.axhline(-floor_offset, color="tab:red", lw=1, ls="--")
        (self._goal,) = ax.plot([], [], marker="*", ms=14, color="tab:green", ls="")
        (self._mass,) = ax.plot([], [], marker="o", ms=9, color="black", ls="")

    def update(self, q: np.ndarray, goal: np.ndarray, measurement: np.ndarray) -> None:
        self._mass.set_data([q[0]], [q[1]])
        self._goal.set_data([goal[0]], [goal[1]])
        self._measured_circle.set_radius(measurement[0])
        self._measured_floor.set_ydata([-measurement[1], -measurement[1]])

    def rgb_array(self) -> np.ndarray:
        self.figure.canvas.draw()
        return np.asarray(self.figure.canvas.buffer_rgba())[..., :3].copy()

    def show(self, pause_s: float) -> None:
        self.figure.canvas.draw_idle()
        self._plt.pause(pause_s)

    def close(self) -> None:
        if self._plt is not None:
            self._plt.close(self.figure)
