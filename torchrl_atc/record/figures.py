"""A recorded day on its map: the tracks of the whole day as a PNG (``logs plot``), or the
day step by step as a GIF (``logs animate``), titled with the policy, preset, scenario and
time of day (UTC, the scenario's clock). Rendered with Agg, no screen needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from torchrl_atc.maps import AIRCRAFT, CONFLICT, clock, draw_basemap, draw_traffic, fit
from torchrl_atc.record.traffic import DayTraffic

TRAIL_STEPS = 5
"""Steps of recent track behind each aircraft in an animation (5 × 4 min = 20 min)."""


def day_title(day: DayTraffic) -> str:
    """The policy, preset and scenario of a recorded day (the policy as the run's metadata names it)."""
    policy = day.metadata.get("policy", "unknown policy")
    return f"{policy} · {day.preset} preset · scenario {day.scenario}"


def _figure(extent, width_in: float, height_in: float, dpi: int):
    """A figure of one map axes filling it, for ``extent`` widened to the axes' shape."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    box = (0.08, 0.06, 0.9, 0.86)
    ax = fig.add_axes(box)
    draw_basemap(ax, fit(extent, box[2] * width_in, box[3] * height_in))
    return fig, ax


def plot_day(day: DayTraffic, out: str | Path, dpi: int = 120) -> None:
    """The day's tracks on its map, each aircraft in a loss of separation marked where it was, as a PNG."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    if not len(day.time_s):
        raise ValueError(f"{day.preset}/{day.scenario}: no recorded steps to plot")
    fig, ax = _figure(day.extent(), 9.0, 8.0, dpi)
    tracks = [np.column_stack((lon, lat)) for lat, lon in day.tracks().values()]
    ax.add_collection(LineCollection(tracks, colors=AIRCRAFT, linewidths=0.4, alpha=0.35, zorder=2))
    lost = np.concatenate(day.conflict)
    ax.scatter(np.concatenate(day.lon_deg)[lost], np.concatenate(day.lat_deg)[lost], s=9, color=CONFLICT,
               linewidths=0, zorder=3)
    ax.legend(handles=[Line2D([], [], color=AIRCRAFT, alpha=0.6, label=f"tracks ({len(tracks):,} flights)"),
                       Line2D([], [], ls="", marker="o", color=CONFLICT,
                              label=f"in a loss of separation ({int(lost.sum()):,} aircraft-steps)")],
              loc="upper right", fontsize=8, framealpha=0.85)
    start, end = clock(day.time_s[0]), clock(day.time_s[-1])
    span = f"{start}–{end[11:] if end[:10] == start[:10] else end} UTC"
    ax.set_title(f"{day_title(day)}\n{span}", fontsize=10)
    fig.savefig(out, dpi=dpi)


def animate_day(day: DayTraffic, out: str | Path, fps: float = 8.0, every: int = 1, trail: int = TRAIL_STEPS,
                dpi: int = 80, progress: bool = True) -> int:
    """The day as a GIF: a frame per ``every``-th recorded step, the aircraft as arrows along
    their headings with ``trail`` steps of track behind them, those in a loss of separation
    in red, the time of day in the title. ``progress``: a progress bar (:mod:`torchrl_atc.progress`:
    a line a minute when stderr is not a terminal). Returns the number of frames written."""
    from PIL import Image

    from torchrl_atc.progress import progress_bar

    if every < 1 or fps <= 0:
        raise ValueError(f"every must be at least 1 and fps positive, got every={every}, fps={fps}")
    if not len(day.time_s):
        raise ValueError(f"{day.preset}/{day.scenario}: no recorded steps to animate")
    fig, ax = _figure(day.extent(), 9.0, 7.5, dpi)
    frames, drawn = [], []
    steps = range(0, len(day.time_s), every)
    for t in progress_bar(steps, desc=Path(out).name, unit="frame", disable=not progress):
        for artist in drawn:
            artist.remove()
        tracks = day.tracks(until=t, steps=trail)
        drawn = draw_traffic(ax, day.lat_deg[t], day.lon_deg[t], day.conflict[t], day.heading_deg[t],
                             tracks=list(tracks.values()))
        ax.set_title(f"{day_title(day)}\n{clock(day.time_s[t])} UTC", fontsize=10)
        fig.canvas.draw()
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        frames.append(Image.fromarray(rgb).convert("P", palette=Image.Palette.ADAPTIVE))  # a quarter of RGBA's memory
    frames[0].save(out, format="GIF", save_all=True, append_images=frames[1:], duration=round(1000 / fps), loop=0)
    return len(frames)
