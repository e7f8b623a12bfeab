"""One RGB frame of a simulator environment, drawn with matplotlib's Agg backend (no pyplot).

The picture: the W x W region, large grid lines (dark) and small grid lines (light), the depot
(black square), IoT devices coloured by this slot's request type (grey when not requesting),
leaders (big markers) and followers (small markers) coloured by swarm with lines to their leader,
returning leaders drawn hollow at the depot with a dashed line from where they left. The title
holds the slots played and the slot's E^effi (bit/J).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from numpy.typing import NDArray

GREY = (0.78, 0.78, 0.78, 1.0)


def _one_env(record: dict[str, Any], b: int) -> dict[str, NDArray]:
    """A batched record (``ee`` of shape (B,)) -> environment ``b``'s; an unbatched one as is."""
    if np.ndim(record["ee"]) == 0:
        return {k: np.asarray(v) for k, v in record.items()}
    return {k: np.asarray(v)[b] for k, v in record.items()}


def render_frame(
    sim: Any, b: int = 0, record: dict[str, Any] | None = None, size_px: int = 640
) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 picture of environment ``b`` of ``sim`` (a ``Simulator``).

    ``record`` is a slot record, batched (leading axis B) or one environment's; by default the
    simulator's last record, or the positions after ``reset`` (no requests) when there is none.
    """
    if not 0 <= b < sim.B:
        raise ValueError(f"b={b}: must be in [0, {sim.B - 1}]")
    sc = sim.sc
    leader_xy, follower_xy, eps, requests, leader_of, ee = _frame_state(sim, b, record)
    dpi = 100
    fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.06, 0.05, 0.9, 0.87))
    pad = 0.03 * sc.W
    ax.set_xlim(-pad, sc.W + pad)
    ax.set_ylim(-pad, sc.W + pad)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    _draw_grids(ax, sim)
    n_req = _draw_devices(ax, sim.device_pos[b], requests, sc.C)
    _draw_uavs(ax, sc, leader_xy, follower_xy, eps, leader_of)
    ax.set_title(
        f"slot {sim.t}/{sc.T}   E$^{{effi}}$ = {ee:.4g} bit/J   requests {n_req}   "
        f"returning {int(eps.sum())}",
        fontsize=9,
    )
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    fig.clear()
    return img


def _frame_state(sim: Any, b: int, record: dict[str, Any] | None) -> tuple:
    """Environment ``b``'s positions (m), returns, requests, leaders and E^effi (bit/J): from
    ``record`` (or the simulator's last one), else the state after ``reset``."""
    sc = sim.sc
    if record is None and sim.slot_record:
        record = sim.slot_record
    rec = _one_env(record, b) if record else None
    if rec is None:
        eps = np.zeros(sc.M, dtype=bool)
        return (sim.leader_xy()[b], sim.follower_xy()[b], eps, np.full(sim.K, -1),
                sim.leader_of[b], 0.0)  # fmt: skip
    leader_of = rec["delta"].argmax(axis=0) if not sc.flat else sim.leader_of[b]
    return (rec["leader_pos"], rec["follower_pos"], rec["eps"].astype(bool), rec["requests"],
            leader_of, float(rec["ee"]))  # fmt: skip


def _draw_grids(ax: Any, sim: Any) -> None:
    """Small cells (light), large grids (dark), the region square."""
    sc = sim.sc
    small = np.arange(sim.Gc + 1) * sc.q
    large = np.arange(sc.G + 1) * sc.l
    for ticks, colour, width in ((small, "0.9", 0.4), (large, "0.55", 0.9)):
        hi = ticks[-1]
        segs = [((x, 0.0), (x, hi)) for x in ticks] + [((0.0, y), (hi, y)) for y in ticks]
        ax.add_collection(LineCollection(segs, colors=colour, linewidths=width, zorder=1))
    W = sc.W
    ax.plot([0, W, W, 0, 0], [0, 0, W, W, 0], color="black", linewidth=1.2, zorder=2)


def _draw_devices(ax: Any, dev: NDArray, requests: NDArray, C: int) -> int:
    """Devices coloured by their request's type (grey: none); returns the number of requests."""
    type_cmap = colormaps["tab10" if C <= 10 else "tab20"]
    req = np.asarray(requests)
    colours = np.tile(np.array(GREY), (len(dev), 1))
    on = req >= 0
    if on.any():
        colours[on] = type_cmap(req[on] % type_cmap.N)
    ax.scatter(dev[:, 0], dev[:, 1], s=4, c=colours, linewidths=0, zorder=3)
    return int(on.sum())


def _draw_uavs(
    ax: Any, sc: Any, leader_xy: NDArray, follower_xy: NDArray, eps: NDArray, leader_of: NDArray
) -> None:
    """The depot, followers linked to their leader (or to its last position when it is away),
    leaders, and returning leaders drawn at the depot."""
    depot = np.asarray(sc.depot)
    ax.scatter(*depot, s=110, marker="s", c="black", zorder=6)
    swarm_cmap = colormaps["Set1"]
    lc = np.array([swarm_cmap(i % swarm_cmap.N) for i in range(sc.M)])
    if sc.flat:
        f_col = np.tile(np.array((0.2, 0.2, 0.2, 1.0)), (sc.N, 1))
    else:
        f_col = lc[leader_of]
        links = np.stack([follower_xy, leader_xy[leader_of]], axis=1)
        ax.add_collection(LineCollection(links, colors=f_col, linewidths=0.8, alpha=0.7, zorder=4))
    ax.scatter(
        follower_xy[:, 0], follower_xy[:, 1], s=30, marker="o", c=f_col, edgecolors="black",
        linewidths=0.5, zorder=5,
    )  # fmt: skip
    here = ~eps
    ax.scatter(
        leader_xy[here, 0], leader_xy[here, 1], s=170, marker="^", c=lc[here],
        edgecolors="black", linewidths=0.8, zorder=7,
    )  # fmt: skip
    if eps.any():
        W = sc.W
        home = np.stack([leader_xy[eps], np.broadcast_to(depot, (int(eps.sum()), 2))], axis=1)
        ax.add_collection(
            LineCollection(home, colors=lc[eps], linewidths=1.0, linestyles="--", zorder=4)
        )
        ax.scatter(
            np.full(int(eps.sum()), depot[0]), np.full(int(eps.sum()), depot[1] + 0.02 * W),
            s=170, marker="^", facecolors="none", edgecolors=lc[eps], linewidths=1.8, zorder=8,
        )  # fmt: skip


def write_frames(frames: list[NDArray[np.uint8]], out: Path, fps: float = 4.0) -> list[Path]:
    """Save frames as one GIF (``out`` ending in ``.gif``, ``fps`` frames per second) or as
    ``out/frame_0000.png`` ...; returns the paths written."""
    from PIL import Image

    if out.suffix.lower() == ".gif":
        out.parent.mkdir(parents=True, exist_ok=True)
        images = [Image.fromarray(f) for f in frames]
        images[0].save(
            out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
        )
        return [out]
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for i, f in enumerate(frames):
        path = out / f"frame_{i:04d}.png"
        Image.fromarray(f).save(path)
        written.append(path)
    return written
