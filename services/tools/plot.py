"""Figures of a trajectory, in the style of the paper's Figs. 9-17 (matplotlib, Agg backend).

Used by the CLI (``twr plan --plot``) and by the demo; the planner core never imports it.

* :func:`plot_trajectory`: one figure with (a) the path with the robot footprint every 20 ms
  (the paper's 50 Hz animations, Figs. 9/13/15), (b) the wheel speeds qd_1, qd_2 with
  +-qd_max and (c) the wheel torques with +-tau_max (Figs. 12/14/16: joint 1 solid, joint 2
  dashed), (d) R_p(t) with its mean Rbar_p (Fig. 17).
* :func:`plot_rp`: several trajectories' R_p(t) on one axis (solid / dashed / dotted, Fig. 17);
  :func:`plot_rp_comparison` wraps it in a figure.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

if TYPE_CHECKING:
    from twr.planner.robot import RobotParams
    from twr.planner.trajectory import Trajectory

FOOTPRINT_DT = 0.02  # [s] one footprint every 20 ms (50 Hz, as the paper's animations)
HIGHLIGHT_DT = 1.0  # [s] a darker footprint every second, to read the timing off the path
CURVE_RATE = 500.0  # [Hz] sampling of the time plots
LINESTYLES = ("-", "--", ":", "-.")
WHEEL_STYLES = (("-", "wheel 1 (right)"), ("--", "wheel 2 (left)"))
KIND_COLORS = {"line": "#1f5fa8", "bezier5": "#d9641c", "rotation": "#2a9d4b"}
KIND_LABELS = {"line": "line", "bezier5": "Bezier curve", "rotation": "rotation in place"}
LIMIT_STYLE: dict[str, Any] = {"color": "#b22222", "lw": 0.9, "ls": (0, (6, 3)), "zorder": 1.5}
SEGMENT_STYLE: dict[str, Any] = {"color": "0.75", "lw": 0.6, "ls": ":", "zorder": 0}


# ---------------------------------------------------------------------- footprint
def footprint_polygons(
    robot: RobotParams, x: np.ndarray, y: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Chassis (N, 4, 2) and wheel (2N, 4, 2) rectangles at poses of the axle centre.

    The chassis is a chassis_length x chassis_width rectangle centred on the axle centre
    (as the simulator's URDF); each wheel a 2R x wheel_width rectangle centred at +-L.
    """
    g = robot.geometry
    hl, hw = 0.5 * g.chassis_length, 0.5 * g.chassis_width
    chassis = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    R, L, ww = robot.wheel_radius, robot.half_track, 0.5 * g.wheel_width
    wheel = np.array([[-R, -ww], [R, -ww], [R, ww], [-R, ww]])
    wheels = np.stack((wheel + [0.0, -L], wheel + [0.0, L]))  # right (y < 0), left

    x, y, yaw = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (x, y, yaw))
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)  # (N, 2, 2)
    centre = np.stack((x, y), -1)[:, None, :]
    body = np.einsum("nij,kj->nki", rot, chassis) + centre
    wh = np.einsum("nij,wkj->nwki", rot, wheels) + centre[:, None]
    return body, wh.reshape(-1, 4, 2)


def draw_footprints(
    ax: Axes, robot: RobotParams, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, *,
    edge: str = "0.45", alpha: float = 0.25, lw: float = 0.35, wheel_color: str = "0.2",
    wheel_alpha: float | None = None, zorder: float = 1.0,
) -> None:
    """Robot outlines (chassis and wheels) at each pose, as two PolyCollections."""
    body, wheels = footprint_polygons(robot, x, y, yaw)
    ax.add_collection(PolyCollection(
        body, facecolors="none", edgecolors=edge, linewidths=lw, alpha=alpha, zorder=zorder,
    ))
    ax.add_collection(PolyCollection(
        wheels, facecolors=wheel_color, edgecolors="none",
        alpha=alpha if wheel_alpha is None else wheel_alpha,
        zorder=zorder,
    ))


# ---------------------------------------------------------------------- panels
def plot_path(
    ax: Axes, traj: Trajectory, *, footprint_dt: float | None = FOOTPRINT_DT,
    control_points: bool = True, legend: bool = True,
) -> None:
    """(a) the x-y path, coloured by segment kind, with footprints and way-points."""
    robot = traj.robot
    if footprint_dt:
        fp = traj.sample_uniform(1.0 / footprint_dt)
        draw_footprints(ax, robot, fp.x, fp.y, fp.yaw, alpha=0.10, lw=0.3, wheel_alpha=0.025)
        step = max(1, round(HIGHLIGHT_DT / footprint_dt))
        draw_footprints(
            ax, robot, fp.x[::step], fp.y[::step], fp.yaw[::step], edge="0.2", alpha=0.75,
            lw=0.7, wheel_color="0.25", wheel_alpha=0.75, zorder=2.0,
        )
    handles: dict[str, Any] = {}
    for seg in traj.segments:
        geo = seg.geometry
        kind = geo.kind
        color = KIND_COLORS.get(kind, "k")
        if kind == "rotation":
            p = np.asarray(geo.position(np.array([0.0])))[0]
            h = ax.plot(p[0], p[1], "o", ms=9, mfc="none", mec=color, mew=1.6, zorder=4)[0]
        else:
            s0, s1 = _s_range(seg)
            s = np.linspace(s0, s1, 200 if kind == "bezier5" else 2)
            pts = np.asarray(geo.position(s))
            h = ax.plot(pts[:, 0], pts[:, 1], color=color, lw=1.8, zorder=3)[0]
        handles.setdefault(KIND_LABELS.get(kind, kind), h)
        if control_points and kind == "bezier5":
            cp = np.asarray(geo.control_points)
            h = ax.plot(cp[:, 0], cp[:, 1], ls=":", lw=0.8, color="0.35", marker="s", ms=3.5,
                        mfc="white", mec="0.35", zorder=3.5)[0]
            handles.setdefault("Bezier control points", h)
    start = traj.sample(0.0)
    ax.plot(start.x[0], start.y[0], marker=(3, 0, np.degrees(start.yaw[0]) - 90.0), ms=11,
            color="#2a9d4b", ls="none", zorder=5)
    wp = np.asarray(traj.waypoints)
    if len(wp):
        handles["way-points"] = ax.plot(wp[:, 0], wp[:, 1], "o", color="k", ms=5, zorder=6)[0]
    handles[f"footprint every {footprint_dt * 1e3:.0f} ms (dark: {HIGHLIGHT_DT:g} s)"] = Line2D(
        [], [], color="0.4", lw=0.8
    ) if footprint_dt else None
    handles = {k: v for k, v in handles.items() if v is not None}
    _pad_limits(ax, traj)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.4, color="0.88")
    if legend:
        ax.legend(handles.values(), handles.keys(), loc=_emptiest_corner(ax, traj),
                  fontsize=8, framealpha=0.9)


def _s_range(seg: Any) -> tuple[float, float]:
    """Path parameters at the start and the end of a segment's motion (a truncated or
    replanned segment may cover only part of its geometry)."""
    prof = seg.profile
    s = prof.evaluate(np.array([0.0, prof.duration]))[0]
    return float(s[0]), float(s[1])


def _pad_limits(ax: Axes, traj: Trajectory) -> None:
    smp = traj.sample_uniform(50.0)
    pts = np.concatenate((np.stack((smp.x, smp.y), -1), np.asarray(traj.waypoints)))
    g = traj.robot.geometry
    pad = 0.75 * max(g.chassis_length, g.chassis_width)
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    # Equal aspect by growing the data limits to the panel's shape (the panel stays full);
    # set_xlim/set_ylim would fight the aspect, so the padded box goes in as data limits.
    ax.set_xmargin(0.0)
    ax.set_ymargin(0.0)
    ax.dataLim.set_points(np.array([lo, hi]))
    ax.ignore_existing_data_limits = False
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()


def _emptiest_corner(ax: Axes, traj: Trajectory) -> str:
    """The legend corner with the fewest path points (legend loc="best" is slow)."""
    smp = traj.sample_uniform(50.0)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    u = (smp.x - x0) / max(x1 - x0, 1e-12)
    v = (smp.y - y0) / max(y1 - y0, 1e-12)
    corners = {
        "upper left": (u < 0.45) & (v > 0.6), "upper right": (u > 0.55) & (v > 0.6),
        "lower left": (u < 0.45) & (v < 0.4), "lower right": (u > 0.55) & (v < 0.4),
    }
    return min(corners, key=lambda k: int(np.count_nonzero(corners[k])))


def _segment_lines(ax: Axes, traj: Trajectory) -> None:
    for t in traj.segment_start_times[1:]:
        ax.axvline(float(t), **SEGMENT_STYLE)


def _legend_above(ax: Axes, above: bool = True) -> None:
    """A one-row legend above the axes, right-aligned (the panel title sits on the left);
    or, for narrow panels, inside at the bottom with room made for it."""
    handles, labels = ax.get_legend_handles_labels()
    if above:
        ax.legend(handles, labels, loc="lower right", bbox_to_anchor=(1.0, 1.0),
                  ncol=len(labels), fontsize=8, frameon=False, borderaxespad=0.1,
                  handlelength=2.4, columnspacing=1.2)
        return
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo - 0.22 * (hi - lo), hi)
    ax.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=7.5,
              framealpha=0.9, handlelength=2.0, columnspacing=0.8, borderaxespad=0.3)


def plot_wheel_speeds(
    ax: Axes, traj: Trajectory, smp: Any | None = None, *, legend_above: bool = True
) -> None:
    """(b) qd_1 (solid), qd_2 (dashed) with +-qd_max."""
    smp = smp if smp is not None else traj.sample_uniform(CURVE_RATE)
    _wheels(ax, traj, smp.t, smp.qd, traj.robot.wheel_speed_max, r"$\dot q_{max}$",
            legend_above)
    ax.set_ylabel(r"wheel speed $\dot q$ [rad/s]")


def plot_wheel_torques(
    ax: Axes, traj: Trajectory, smp: Any | None = None, *, legend_above: bool = True
) -> None:
    """(c) tau_1 (solid), tau_2 (dashed) with +-tau_max."""
    smp = smp if smp is not None else traj.sample_uniform(CURVE_RATE)
    _wheels(ax, traj, smp.t, smp.tau, traj.robot.wheel_torque_max, r"$\tau_{max}$",
            legend_above)
    ax.set_ylabel(r"wheel torque $\tau$ [N m]")


def _wheels(
    ax: Axes, traj: Trajectory, t: np.ndarray, values: np.ndarray, limits: Sequence[float],
    limit_label: str, legend_above: bool = True,
) -> None:
    _segment_lines(ax, traj)
    for i, (ls, label) in enumerate(WHEEL_STYLES):
        ax.plot(t, values[:, i], ls=ls, color="k" if i == 0 else "#1f5fa8", lw=1.3,
                label=label)
    lim = np.asarray(limits, dtype=float)
    same = bool(np.isclose(lim[0], lim[1]))
    for i in range(1 if same else 2):
        label = rf"$\pm${limit_label}" + ("" if same else f" wheel {i + 1}")
        ax.axhline(lim[i], label=label, **LIMIT_STYLE)
        ax.axhline(-lim[i], **LIMIT_STYLE)
    top = 1.15 * float(lim.max())
    ax.set_ylim(-top, top)
    ax.set_xlim(0.0, max(traj.duration, 1e-9))
    ax.grid(True, lw=0.4, color="0.9")
    _legend_above(ax, legend_above)


def plot_rp(
    ax: Axes,
    trajectories: Mapping[str, Trajectory] | Iterable[tuple[str, Trajectory]],
    *,
    rate: float = CURVE_RATE,
    colors: Sequence[str] | None = None,
) -> list[float]:
    """R_p(t) of several trajectories on one axis (Fig. 17), each labelled with its Rbar_p.

    ``trajectories`` maps a label (e.g. "Case I") to a trajectory; line styles cycle solid,
    dashed, dotted, dash-dot.  Returns the Rbar_p values in order.
    """
    items = list(trajectories.items() if isinstance(trajectories, Mapping) else trajectories)
    rbars: list[float] = []
    t_max = 0.0
    for k, (label, traj) in enumerate(items):
        smp = traj.sample_uniform(rate)
        rbar = float(traj.metrics().rbar_p)
        rbars.append(rbar)
        color = colors[k % len(colors)] if colors else "k"
        ax.plot(smp.t, smp.R_p, ls=LINESTYLES[k % len(LINESTYLES)], color=color, lw=1.3,
                label=rf"{label}: $\bar R_p$ = {100.0 * rbar:.1f} %".lstrip(": "))
        t_max = max(t_max, traj.duration)
    ax.set_xlim(0.0, max(t_max, 1e-9))
    ax.set_ylim(0.0, 1.08)
    ax.axhline(1.0, **LIMIT_STYLE)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$R_p(t)$")
    ax.grid(True, lw=0.4, color="0.9")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    return rbars


def plot_rp_comparison(
    trajectories: Mapping[str, Trajectory] | Iterable[tuple[str, Trajectory]],
    out: str | Path | None = None,
    *,
    title: str | None = r"Performance index $R_p(t)$",
) -> Figure:
    """A figure with :func:`plot_rp` (saved to ``out`` when given)."""
    fig, ax = plt.subplots(figsize=(8.0, 3.6), layout="constrained")
    plot_rp(ax, trajectories)
    if title:
        ax.set_title(title, fontsize=11)
    if out is not None:
        save(fig, out)
    return fig


# ---------------------------------------------------------------------- the figure
def plot_trajectory(
    traj: Trajectory,
    out: str | Path | None = None,
    *,
    title: str | None = None,
    footprint_dt: float | None = FOOTPRINT_DT,
    control_points: bool = True,
    paper_rbar_p: float | None = None,
) -> Figure:
    """Path + wheel speeds + wheel torques + R_p(t) in one figure; saved to ``out`` if given.

    ``paper_rbar_p`` (a fraction) adds the paper's value beside ours in the R_p legend.
    """
    smp_xy = traj.sample_uniform(20.0)
    span_x = float(np.ptp(np.append(smp_xy.x, traj.waypoints[:, 0])))
    span_y = float(np.ptp(np.append(smp_xy.y, traj.waypoints[:, 1])))
    if span_x > 2.2 * max(span_y, 0.05):
        # A long, flat path: the path across the top, the time plots below it.
        pad = 1.5 * max(traj.robot.geometry.chassis_length, traj.robot.geometry.chassis_width)
        path_h = float(np.clip(13.0 * (span_y + pad) / (span_x + pad), 1.8, 5.0)) + 0.9
        fig = plt.figure(figsize=(14.0, path_h + 4.6), layout="constrained")
        gs = fig.add_gridspec(2, 3, height_ratios=(path_h, 4.2))
        ax_path = fig.add_subplot(gs[0, :])
        ax_qd = fig.add_subplot(gs[1, 0])
        ax_tau = fig.add_subplot(gs[1, 1], sharex=ax_qd)
        ax_rp = fig.add_subplot(gs[1, 2], sharex=ax_qd)
        stacked = False
    else:
        fig = plt.figure(figsize=(14.0, 8.0), layout="constrained")
        gs = fig.add_gridspec(3, 2, width_ratios=(1.05, 1.0))
        ax_path = fig.add_subplot(gs[:, 0])
        ax_qd = fig.add_subplot(gs[0, 1])
        ax_tau = fig.add_subplot(gs[1, 1], sharex=ax_qd)
        ax_rp = fig.add_subplot(gs[2, 1], sharex=ax_qd)
        stacked = True

    plot_path(ax_path, traj, footprint_dt=footprint_dt, control_points=control_points)
    ax_path.set_title("(a) path and robot footprint", fontsize=10, loc="left")

    smp = traj.sample_uniform(CURVE_RATE)
    plot_wheel_speeds(ax_qd, traj, smp, legend_above=stacked)
    ax_qd.set_title("(b) wheel speeds", fontsize=10, loc="left")
    plot_wheel_torques(ax_tau, traj, smp, legend_above=stacked)
    ax_tau.set_title("(c) wheel torques", fontsize=10, loc="left")

    _segment_lines(ax_rp, traj)
    rbar = float(traj.metrics().rbar_p)
    ax_rp.fill_between(smp.t, 0.0, smp.R_p, color="#1f5fa8", alpha=0.12, lw=0)
    ax_rp.plot(smp.t, smp.R_p, color="#1f5fa8", lw=1.3,
               label=rf"$R_p(t)$, $\bar R_p$ = {100.0 * rbar:.1f} %")
    ax_rp.axhline(rbar, color="#1f5fa8", lw=0.8, ls="--")
    if paper_rbar_p is not None:
        ax_rp.plot([], [], " ", label=rf"paper: $\bar R_p$ = {100.0 * paper_rbar_p:.1f} %")
    ax_rp.axhline(1.0, **LIMIT_STYLE)
    ax_rp.set_ylim(0.0, 1.08)
    ax_rp.set_xlim(0.0, max(traj.duration, 1e-9))
    ax_rp.set_xlabel("time [s]")
    ax_rp.set_ylabel(r"$R_p = \max(R_v, R_\tau)$")
    ax_rp.grid(True, lw=0.4, color="0.9")
    _legend_above(ax_rp)
    ax_rp.set_title("(d) performance index (eq. 25)", fontsize=10, loc="left")
    for ax in (ax_qd, ax_tau):
        if stacked:
            ax.tick_params(labelbottom=False)
        else:
            ax.set_xlabel("time [s]")

    if title is None:
        title = f"{traj.robot.name}: {len(traj.segments)} segments"
    fig.suptitle(
        f"{title}  -  T = {traj.duration:.3f} s, "
        rf"$\bar R_p$ = {100.0 * rbar:.1f} %, mode {traj.mode}",
        fontsize=12,
    )
    if out is not None:
        save(fig, out)
    return fig


def save(fig: Figure, out: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` (format from the extension) and close it."""
    path = Path(out)
    try:
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
    return path


__all__ = [
    "draw_footprints", "footprint_polygons", "plot_path", "plot_rp", "plot_rp_comparison",
    "plot_trajectory", "plot_wheel_speeds", "plot_wheel_torques", "save",
]
