"""Figures of a run and of the paths, and an animation of the arm (matplotlib).

Naming follows python-control: the ``*_plot`` functions draw and return a
:class:`matplotlib.figure.Figure`; what they show is computed by plain functions without
matplotlib (:func:`arm_pose`, :func:`direction_arrows`, :func:`frame_indices`), which can be
tested and reused on their own.

- :func:`run_plot`: overview of one run (tcp path and error, motor torques, accelerometer).
- :func:`paths_plot`: the predefined paths A-D (like figure 4.1 of the report).
- :func:`arm_animation`: an animated GIF of the arm, the motor-side pose and the tcp trace.
- :func:`score_plot`: the tcp error of estimators (:func:`flexarm.estimators.score`).
- :func:`study_plot`: the distribution of a batch study's tcp errors per path (:mod:`flexarm.batch`).
- :func:`ilc_plot`: the errors of iterative learning control (:func:`flexarm.ilc`).

Figures are :class:`~matplotlib.figure.Figure` objects, not pyplot state, so this works headless
and never opens a window. The core of flexarm never imports matplotlib: this module is imported
only when a figure is asked for (``flexarm.cli``, the ``ds.flexarm.plot()`` accessor), so
``import flexarm`` stays light. Every file is written atomically (:func:`flexarm.io.atomic_path`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from . import kinematics, paths
from .errors import InputFileError, ParameterError, describe, shown
from .io import atomic_path
from .metrics import MM_PER_M, summary, tcp_error
from .parameters import RobotParameters

if TYPE_CHECKING:
    from .learning import IlcResult

__all__ = [
    "run_plot",
    "error_magnification",
    "paths_plot",
    "arm_animation",
    "score_plot",
    "study_plot",
    "ilc_plot",
    "arm_pose",
    "ArmPose",
    "ArmCanvas",
    "arm_elbow",
    "direction_arrows",
    "frame_indices",
    "robot_parameters",
    "figure_format",
    "animation_format",
    "FIGURE_FORMATS",
    "MAX_FRAMES",
]

#: Extensions :func:`run_plot` and :func:`paths_plot` can write (matplotlib's Agg formats).
FIGURE_FORMATS: dict[str, str] = {
    f".{ext}": ext for ext in ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff", "webp")
}
#: Default cap on the number of frames of :func:`arm_animation` (keeps GIFs small and quick).
MAX_FRAMES = 150

_JOINT_COLORS = {"1": "tab:blue", "2": "tab:orange"}
_AXIS_COLORS = {"xs": "tab:blue", "zs": "tab:orange", "x": "tab:blue", "z": "tab:orange"}
_RUN_SIGNALS = ("P_ref", "P", "tau_ffw", "tau_m", "u_m", "acc", "acc_meas")
_ARM_SIGNALS = ("P_ref", "qa", "qm")


# -- computing (no matplotlib) ---------------------------------------------------------------


def figure_format(out: str | os.PathLike) -> str:
    """The image format of a figure file from its extension (``"png"``, ``"pdf"``, ``"svg"`` ...).

    Raises
    ------
    InputFileError
        An extension matplotlib cannot write (the message lists the accepted ones).
    """
    ext = Path(out).suffix.lower()
    if ext not in FIGURE_FORMATS:
        raise InputFileError(
            f"{out}: unknown figure extension {shown(ext or '(none)')}; accepted: "
            f"{', '.join(sorted(FIGURE_FORMATS))}"
        )
    return FIGURE_FORMATS[ext]


def animation_format(out: str | os.PathLike) -> str:
    """The format of an animation file: ``"gif"``, the only one written.

    Raises
    ------
    InputFileError
        The extension is not ``.gif``.
    """
    ext = Path(out).suffix.lower()
    if ext != ".gif":
        raise InputFileError(
            f"{out}: an animation is written as GIF; the extension must be .gif, got {shown(ext or '(none)')}"
        )
    return "gif"


def _require(ds: xr.Dataset, names: tuple[str, ...], what: str) -> None:
    """The run signals ``names`` present and finite (a run that diverged has no file: a damaged one)."""
    missing = [n for n in names if n not in ds.data_vars]
    if missing:
        raise InputFileError(
            f"{what} needs the run signals {', '.join(names)}; this dataset lacks {', '.join(missing)} "
            "(is it a flexarm run?)"
        )
    for name in names:
        values = np.asarray(ds[name].transpose("t", ...).values)
        bad = ~np.isfinite(values).reshape(values.shape[0], -1).all(axis=1) if values.ndim else ~np.isfinite(values)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise InputFileError(f"{what}: the run's {name} is not finite at sample {k} "
                                 f"(t = {float(ds['t'].values[k]):.4f} s); nothing drawn")


def robot_parameters(ds: xr.Dataset) -> RobotParameters:
    """The robot parameters a run was made with (its ``settings`` attribute), else the nominal ones."""
    text = ds.attrs.get("settings")
    if text is None:
        return RobotParameters.nominal()
    try:
        d = json.loads(text)["robot"]
        return RobotParameters(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
    except (ValueError, KeyError, TypeError, RecursionError) as exc:  # RecursionError: JSON nested thousands deep
        raise InputFileError(f"run attribute 'settings': no usable robot parameters ({describe(exc)})") from None


@dataclass(frozen=True)
class ArmPose:
    """Joint positions of the drawn arm over time, each of shape ``(n, 2)`` as ``(x, z)`` [m].

    ``elbow``/``tcp``: the arm, its joint deflection ``qa - qm/eta`` multiplied by the
    exaggeration; ``elbow_motor``/``tcp_motor``: the pose the motor angles alone give
    (``qa = qm/eta``, a rigid gear). The base is at the origin.
    """

    t: np.ndarray
    elbow: np.ndarray
    tcp: np.ndarray
    elbow_motor: np.ndarray
    tcp_motor: np.ndarray


def arm_elbow(qa: np.ndarray, params: RobotParameters) -> np.ndarray:
    """Position of the elbow (end of link 1) in {b} [m], shape (..., 2), for arm angles qa [rad]."""
    l1 = params.l[0]
    return np.stack((l1 * np.sin(qa[..., 0]), l1 * np.cos(qa[..., 0])), axis=-1)


def arm_pose(ds: xr.Dataset, *, exaggerate: float = 1.0, params: RobotParameters | None = None) -> ArmPose:
    """Elbow and tcp positions of the arm and of its motor side at every sample of a run.

    Parameters
    ----------
    ds : xarray.Dataset
        A run (uses ``qa``, ``qm`` and the link lengths and gear ratios of its settings).
    exaggerate : float
        Factor on the joint deflection ``qa - qm/eta`` in the drawn arm (1: the true arm).
    params : RobotParameters, optional
        Link lengths and gear ratios; default those recorded in the run.
    """
    _require(ds, ("qa", "qm"), "arm_pose")
    params = robot_parameters(ds) if params is None else params
    qa = ds["qa"].transpose("t", "joint").values
    q_motor = ds["qm"].transpose("t", "joint").values / np.asarray(params.eta)
    drawn = q_motor + exaggerate * (qa - q_motor)
    return ArmPose(
        t=ds["t"].values,
        elbow=arm_elbow(drawn, params),
        tcp=kinematics.forward(drawn, params),
        elbow_motor=arm_elbow(q_motor, params),
        tcp_motor=kinematics.forward(q_motor, params),
    )


def direction_arrows(P: np.ndarray, P_dot: np.ndarray, n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Where to draw arrows showing the direction of travel along a sampled path.

    The path is split into its moving stretches (between stops, where the speed falls below
    0.1 % of its peak: the corners of a rest-to-rest path); every stretch gets at least one
    arrow and ``n`` in all are spread over the stretches by length, each at the middle of its
    share of the stretch's arc length.

    Parameters
    ----------
    P, P_dot : ndarray, shape (m, 2)
        Tcp positions [m] and velocities [m/s] at the samples.
    n : int
        Number of arrows wanted (more if there are more stretches).

    Returns
    -------
    positions, directions : ndarray, shape (k, 2)
        Arrow positions [m] and unit directions of travel.
    """
    speed = np.hypot(P_dot[:, 0], P_dot[:, 1])
    if speed.size == 0 or speed.max() <= 0:
        return np.empty((0, 2)), np.empty((0, 2))
    moving = speed > 1e-3 * speed.max()
    edges = np.flatnonzero(np.diff(np.concatenate(([0], moving.astype(int), [0]))))
    stretches = list(zip(edges[::2], edges[1::2]))
    step = np.concatenate(([0.0], np.hypot(*np.diff(P, axis=0).T)))
    lengths = [step[a + 1 : b].sum() for a, b in stretches]
    total = sum(lengths)
    counts = [max(1, round(n * length / total)) for length in lengths]
    idx = []
    for (a, b), k in zip(stretches, counts):
        s = np.cumsum(step[a:b]) - step[a]
        targets = (np.arange(k) + 0.5) / k * s[-1]
        idx += list(a + np.searchsorted(s, targets).clip(0, b - a - 1))
    idx = np.asarray(idx, dtype=int)
    return P[idx], P_dot[idx] / speed[idx, None]


def frame_indices(n_samples: int, ts: float, *, fps: int = 25, stride: int | None = None,
                  max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Sample indices shown as animation frames, always including the first and the last.

    With ``stride=None`` every ``1/(fps ts)``-th sample (real time at ``fps``), thinned further
    if that gives more than ``max_frames`` frames.
    """
    if stride is None:
        stride = max(1, round(1.0 / (fps * ts)))
        stride = max(stride, math.ceil(n_samples / max_frames))
    idx = np.arange(0, n_samples, stride)
    if idx[-1] != n_samples - 1:
        idx = np.append(idx, n_samples - 1)
    return idx


# -- drawing ----------------------------------------------------------------------------------


def _figure(**kw: object) -> Figure:
    fig = Figure(layout="constrained", **kw)
    FigureCanvasAgg(fig)  # a canvas of its own: savefig and animation work without pyplot
    return fig


def _save(fig: Figure, out: str | os.PathLike | None, dpi: float = 120) -> None:
    if out is None:
        return
    fmt = figure_format(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi)


def _headroom(ax: object, fraction: float = 0.3) -> None:
    """Extend the y range upwards so a legend at the top does not cover the curves."""
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + fraction * (hi - lo))


def _title(ds: xr.Dataset) -> str:
    a = ds.attrs
    return f"flexarm run: scenario {a.get('scenario', '?')}, path {a.get('path', '?')}, seed {a.get('seed', '?')}"


#: The error vectors in the tcp path panel are magnified so that the largest one spans this
#: fraction of the path's extent (the error is micrometres to millimetres on a path of decimetres).
ERROR_DISPLAY_FRACTION = 0.1


#: Width to the right of the path in its panel, for the legend, in units of the path's extent.
_LEGEND_ROOM = 0.8


def error_magnification(P_ref: np.ndarray, P: np.ndarray) -> float:
    """The factor (1, 2 or 5 times a power of ten, at least 1) by which the tcp path panel of
    :func:`run_plot` magnifies the error ``P - P_ref``, so that its largest value shows as about
    :data:`ERROR_DISPLAY_FRACTION` of the path's extent.

    Parameters
    ----------
    P_ref, P : ndarray, shape (n, 2)
        Reference and true tcp positions [m].
    """
    err = float(np.hypot(*(P - P_ref).T).max())
    extent = float(np.ptp(P_ref, axis=0).max())
    if err <= 0.0 or extent <= 0.0 or err >= ERROR_DISPLAY_FRACTION * extent:
        return 1.0
    want = ERROR_DISPLAY_FRACTION * extent / err
    decade = 10.0 ** math.floor(math.log10(want))
    return max(m * decade for m in (1.0, 2.0, 5.0) if m * decade <= want)


def run_plot(ds: xr.Dataset, *, out: str | os.PathLike | None = None) -> Figure:
    """Overview figure of one run: tcp path and error, motor torques, accelerometer.

    Six panels, the left column the signals, the right one what separates them:

    - the reference tcp path and the true one with its error ``P - P_ref`` magnified
      (:func:`error_magnification`; the factor is in the title and the legend), in the x-z plane
      (equal axes, start and largest error marked); the tcp error over time [mm];
    - the commanded motor torque ``tau_m`` and the feed-forward ``tau_ffw`` per joint [N m];
      ``u_m - tau_m``, what the motor adds to the command (ripple, disturbance) [N m];
    - the true ``acc`` and measured ``acc_meas`` specific force per sensor axis [m/s^2];
      ``acc_meas - acc``, the measurement's error (calibration, drift, noise) [m/s^2].

    The figure title gives scenario, path and seed.

    Parameters
    ----------
    ds : xarray.Dataset
        A run from :func:`flexarm.simulate` or :func:`flexarm.io.read_dataset`.
    out : path, optional
        Also save the figure there (format from the extension: png, pdf, svg, ...).

    Raises
    ------
    InputFileError
        ``out`` has an extension matplotlib cannot write, or its directory does not exist, or
        ``ds`` is not a run.
    """
    if out is not None:
        figure_format(out)  # refuse a bad destination before drawing
    _require(ds, _RUN_SIGNALS, "run_plot")
    t = ds["t"].values
    fig = _figure(figsize=(12, 11))
    (ax_path, ax_err), (ax_tau, ax_du), (ax_acc, ax_dacc) = fig.subplots(3, 2)
    fig.suptitle(_title(ds), fontsize="x-large")

    # tcp path, the error magnified
    P_ref = ds["P_ref"].transpose("t", "axis").values
    P = ds["P"].transpose("t", "axis").values
    k = error_magnification(P_ref, P)
    shown = P_ref + k * (P - P_ref)
    worst = int(np.argmax(np.hypot(*(P - P_ref).T)))
    times = "" if k == 1 else f" x{k:g}"
    ax_path.plot(P_ref[:, 0], P_ref[:, 1], color="0.6", lw=3, label="reference")
    ax_path.plot(shown[:, 0], shown[:, 1], color="tab:red", lw=1, label=f"true, error{times}")
    ax_path.plot(P_ref[0, 0], P_ref[0, 1], ls="none", marker="*", ms=12, color="k", label="start")
    ax_path.annotate("", xy=shown[worst], xytext=P_ref[worst],
                     arrowprops=dict(arrowstyle="-|>", color="tab:red", lw=1.2))
    ax_path.plot(*shown[worst], ls="none", marker="o", ms=6, mfc="none", color="tab:red",
                 label=f"largest error (t = {t[worst]:.2f} s)")
    # room on the right for the legend, so that it never covers the path
    lo, hi = np.minimum(P_ref.min(axis=0), shown.min(axis=0)), np.maximum(P_ref.max(axis=0), shown.max(axis=0))
    width = max(hi[0] - lo[0], hi[1] - lo[1])
    ax_path.update_datalim([(hi[0] + _LEGEND_ROOM * width, hi[1])])
    ax_path.autoscale_view()
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.set(xlabel="x [m]", ylabel="z [m]", title=f"tcp path (error P - P_ref{times})")
    ax_path.legend(loc="upper right", fontsize="small")
    ax_path.grid(alpha=0.3)

    # tcp error
    s = summary(ds)
    ax_err.plot(t, tcp_error(ds).values * MM_PER_M, color="tab:red", label="|P - P_ref|")
    ax_err.set(xlabel="t [s]", ylabel="tcp error [mm]",
               title=f"tcp error: max {s['tcp_err_max_mm']:.3g} mm, rms {s['tcp_err_rms_mm']:.3g} mm")
    ax_err.set_ylim(bottom=0)
    ax_err.legend(loc="upper right", fontsize="small")
    ax_err.grid(alpha=0.3)

    def per_label(ax, dim, colors, lines, ylabel, title):  # noqa: ANN001, ANN202
        for label in ds[dim].values:
            for name, values, style, kind in lines:
                ax.plot(t, values.sel({dim: label}).values, color=colors.get(str(label)), **style,
                        label=f"{name} {'joint ' if dim == 'joint' else ''}{label}{kind}")
        ax.set(xlabel="t [s]", ylabel=ylabel, title=title)
        _headroom(ax)
        ax.legend(loc="upper center", fontsize="small", ncols=2)
        ax.grid(alpha=0.3)

    thin, bold = dict(lw=0.6, alpha=0.6), dict(lw=1.5)
    per_label(ax_tau, "joint", _JOINT_COLORS,
              [("tau_m", ds["tau_m"], bold, " (commanded)"), ("tau_ffw", ds["tau_ffw"], dict(lw=1, ls="--"), " (feed-forward)")],
              "motor torque [N m]", "commanded motor torques (motor side)")
    per_label(ax_du, "joint", _JOINT_COLORS, [("u_m - tau_m", ds["u_m"] - ds["tau_m"], thin, "")],
              "torque [N m]", "applied minus commanded torque: ripple and disturbance")
    per_label(ax_acc, "sensor_axis", _AXIS_COLORS,
              [("acc", ds["acc"], bold, " (true)"), ("acc_meas", ds["acc_meas"], thin, " (measured)")],
              "specific force [m/s^2]", "accelerometer (sensor frame)")
    per_label(ax_dacc, "sensor_axis", _AXIS_COLORS, [("acc_meas - acc", ds["acc_meas"] - ds["acc"], thin, "")],
              "specific force [m/s^2]", "measured minus true: calibration, drift, noise")

    _save(fig, out)
    return fig


def paths_plot(params: RobotParameters | None = None, *, out: str | os.PathLike | None = None) -> Figure:
    """The predefined paths A-D in a 2x2 figure, like figure 4.1 of the report.

    Each panel: the tcp path, its start (star), arrows in the direction of travel (clockwise)
    and the tcp position at ``qa = 0`` (circle), on equal axes with the same limits in all
    panels.

    Parameters
    ----------
    params : RobotParameters, optional
        Link lengths for the inverse kinematics and the ``qa = 0`` point; default nominal.
    out : path, optional
        Also save the figure there (format from the extension).

    Raises
    ------
    InputFileError
        ``out`` has an extension matplotlib cannot write or its directory does not exist.
    PathError
        A path leaves the workspace of these parameters.
    """
    if out is not None:
        figure_format(out)
    params = RobotParameters.nominal() if params is None else params
    samples = {name: paths.predefined(name).sample(params, 1e-3) for name in paths.PREDEFINED}
    home = kinematics.forward([0.0, 0.0], params)
    pts = np.concatenate([s.P[0] for s in samples.values()] + [home[None]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.08 * (hi - lo).max()
    fig = _figure(figsize=(7.5, 9.5))
    axes = fig.subplots(2, 2).ravel()
    fig.suptitle("Suggested paths: start at the star, clockwise; circle: tcp at qa = 0", fontsize="large")
    for ax, (name, s) in zip(axes, samples.items()):
        P, P_dot = s.P[0], s.P[1]
        ax.plot(P[:, 0], P[:, 1], color="tab:blue", lw=1.5, label="tcp path")
        pos, direction = direction_arrows(P, P_dot)
        for p, d in zip(pos, direction):
            ax.annotate("", xy=p + 0.012 * d, xytext=p - 0.012 * d,
                        arrowprops=dict(arrowstyle="-|>", color="tab:blue", lw=1.5, mutation_scale=18))
        ax.plot(P[0, 0], P[0, 1], ls="none", marker="*", ms=14, color="tab:red", label="start")
        ax.plot(home[0], home[1], ls="none", marker="o", ms=9, mfc="none", mew=1.5, color="k",
                label="tcp at qa = 0")
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal", adjustable="box")
        ax.set(xlabel="x direction [m]", ylabel="z direction [m]", title=f"Path {name}")
        ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], color="tab:blue", lw=1.5, label="tcp path (arrows: direction of travel)"),
        Line2D([], [], ls="none", marker="*", ms=12, color="tab:red", label="start"),
        Line2D([], [], ls="none", marker="o", ms=8, mfc="none", mew=1.5, color="k", label="tcp at qa = 0"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=3)
    _save(fig, out)
    return fig


class _GifWriter(PillowWriter):
    """PillowWriter that writes GIF whatever the file name (the atomic temp file ends in .part)."""

    def finish(self) -> None:
        self._frames[0].save(self.outfile, format="GIF", save_all=True, append_images=self._frames[1:],
                             duration=int(1000 / self.fps), loop=0)


def arm_animation(ds: xr.Dataset, *, out: str | os.PathLike, exaggerate: float = 1.0, fps: int = 25,
                  stride: int | None = None, dpi: float = 80) -> Figure:
    """Write an animated GIF of the arm moving through a run.

    Drawn: the links base -> elbow -> tcp (solid), the motor side, i.e. the pose the motor
    angles alone would give (``qa = qm/eta``, dashed), the trace of the drawn tcp so far and the
    reference path (grey). See :func:`arm_pose` and :func:`frame_indices`.

    Parameters
    ----------
    ds : xarray.Dataset
        A run (uses ``qa``, ``qm``, ``P_ref`` and the link lengths and gear ratios of its settings).
    out : path
        The ``.gif`` file, written atomically.
    exaggerate : float
        Factor on the joint deflection ``qa - qm/eta`` in the drawn arm, so that the
        flexibility is visible (the deflections are of the order of a milliradian).
    fps : int
        Frames per second of the GIF.
    stride : int, optional
        Samples per frame; default real time at ``fps``, at most :data:`MAX_FRAMES` frames.
    dpi : float
        Resolution of the frames.

    Returns
    -------
    Figure
        The animation's figure, showing the last frame.

    Raises
    ------
    InputFileError
        ``out`` is not a ``.gif`` or its directory does not exist; ``ds`` is not a run.
    ParameterError
        ``exaggerate`` is negative or not finite, ``fps`` or ``stride`` not a positive integer.
    """
    animation_format(out)
    if not (isinstance(exaggerate, (int, float)) and math.isfinite(exaggerate) and exaggerate >= 0):
        raise ParameterError(f"exaggerate = {shown(exaggerate)}: must be a finite number >= 0")
    for name, v in (("fps", fps), ("stride", stride)):
        if v is not None and not (isinstance(v, (int, np.integer)) and v > 0):
            raise ParameterError(f"{name} = {shown(v)}: must be an integer > 0")
    _require(ds, _ARM_SIGNALS, "arm_animation")
    pose = arm_pose(ds, exaggerate=exaggerate)
    ts = float(ds.attrs.get("ts", pose.t[1] - pose.t[0] if pose.t.size > 1 else 1e-3))
    frames = frame_indices(pose.t.size, ts, fps=fps, stride=stride)
    P_ref = ds["P_ref"].transpose("t", "axis").values
    extra = "" if exaggerate == 1 else f", joint deflection x{exaggerate:g}"
    canvas = ArmCanvas(P_ref, np.concatenate((pose.elbow, pose.tcp, pose.tcp_motor)), title=f"{_title(ds)}{extra}",
                       dpi=dpi)

    def draw(k: int) -> tuple:
        return canvas.draw(pose.elbow[k], pose.tcp[k], pose.elbow_motor[k], pose.tcp_motor[k],
                           pose.tcp[: k + 1], pose.t[k])

    anim = FuncAnimation(canvas.fig, draw, frames=[int(k) for k in frames], init_func=lambda: draw(int(frames[0])),
                         interval=1000 / fps, blit=False, repeat=False, cache_frame_data=False)
    with atomic_path(out) as tmp:
        anim.save(tmp, writer=_GifWriter(fps=fps), dpi=dpi)
    return canvas.fig


class ArmCanvas:
    """The arm drawn frame by frame: :func:`arm_animation`'s picture, and the Gymnasium env's render.

    The static layer (axes, ticks, labels, legend, the reference path) is rendered once; each
    frame draws the links base -> elbow -> tcp (solid), the motor side (the pose of the motor
    angles alone, ``qa = qm/eta``, dashed), the tcp trace and the time over it.

    Parameters
    ----------
    P_ref : ndarray, shape (n, 2)
        The reference tcp path [m] (grey).
    extent : ndarray, shape (m, 2)
        Points [m] the axes must show (besides the base and the reference).
    title : str
    dpi : float
        Resolution of a frame.
    """

    STYLES = {
        "tcp trace": dict(color="tab:red", lw=1),
        "motor side (qm/eta)": dict(color="tab:green", lw=2, ls="--"),
        "arm": dict(color="tab:blue", lw=4, marker="o", ms=7, solid_capstyle="round"),
    }

    def __init__(self, P_ref: np.ndarray, extent: np.ndarray, *, title: str, dpi: float = 80) -> None:
        pts = np.concatenate(([[0.0, 0.0]], np.asarray(extent).reshape(-1, 2), P_ref))
        pad = 0.1
        xlim = (pts[:, 0].min() - pad, pts[:, 0].max() + pad)
        zlim = (min(pts[:, 1].min(), 0.0) - pad, pts[:, 1].max() + pad)
        # the axes' box follows the data's aspect ratio (equal axes), plus room for title and labels
        aspect = (zlim[1] - zlim[0]) / (xlim[1] - xlim[0])
        size = (6.4, float(np.clip(5.5 * aspect + 1.0, 3.0, 9.0)))

        # Static layer, rendered once: drawing the text of a whole figure for every frame would
        # take most of the time.
        static = _figure(figsize=size, dpi=dpi)
        ax = static.subplots()
        ax.set_title(title, fontsize="medium")
        ax.set_xlim(*xlim)
        ax.set_ylim(*zlim)
        ax.set_aspect("equal", adjustable="box")
        ax.set(xlabel="x [m]", ylabel="z [m]")
        ax.grid(alpha=0.3)
        ax.plot([0.0], [0.0], ls="none", marker="^", ms=14, color="0.3", label="base")
        ax.plot(P_ref[:, 0], P_ref[:, 1], color="0.75", lw=2, label="reference path")
        for label, style in self.STYLES.items():
            ax.plot([], [], label=label, **style)
        ax.legend(loc="lower right", fontsize="small")
        static.canvas.draw()
        background = np.asarray(static.canvas.buffer_rgba()).copy()
        box = ax.get_position()  # after the equal aspect was applied

        # Moving layer: the background image and a bare axes on top of the static one.
        self.fig = fig = Figure(figsize=size, dpi=dpi)
        FigureCanvasAgg(fig)
        fig.figimage(background, 0, 0, origin="upper", zorder=-1)  # under the axes
        over = fig.add_axes(box)
        over.set_xlim(*xlim)
        over.set_ylim(*zlim)
        over.set_axis_off()
        (self._trace,) = over.plot([], [], label="tcp trace", **self.STYLES["tcp trace"])
        (self._motor,) = over.plot([], [], label="motor side (qm/eta)", **self.STYLES["motor side (qm/eta)"])
        (self._arm,) = over.plot([], [], label="arm", **self.STYLES["arm"])
        self._clock = over.text(0.02, 0.97, "", transform=over.transAxes, va="top", family="monospace")

    def draw(self, elbow: np.ndarray, tcp: np.ndarray, elbow_motor: np.ndarray, tcp_motor: np.ndarray,
             trace: np.ndarray, t: float) -> tuple:
        """Set one frame: elbow and tcp of the arm and of its motor side (x, z) [m], the trace (m, 2), the time [s]."""
        self._arm.set_data([0.0, elbow[0], tcp[0]], [0.0, elbow[1], tcp[1]])
        self._motor.set_data([0.0, elbow_motor[0], tcp_motor[0]], [0.0, elbow_motor[1], tcp_motor[1]])
        self._trace.set_data(trace[:, 0], trace[:, 1])
        self._clock.set_text(f"t = {t:5.2f} s")
        return self._arm, self._motor, self._trace, self._clock

    def rgb(self) -> np.ndarray:
        """The current frame as an RGB image, shape (height, width, 3), uint8."""
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()


def score_plot(table: Sequence[dict[str, object]], *, out: str | os.PathLike | None = None) -> Figure:
    """Bar chart of the tcp RMSE: one panel per scenario, paths grouped, one bar per estimator.

    Parameters
    ----------
    table : sequence of dict
        Rows with keys ``estimator``, ``scenario``, ``path``, ``rmse_mm`` (and ``max_mm``,
        drawn as a tick above each bar), as returned by :func:`flexarm.estimators.score`.
    out : path, optional
        Also save the figure there (format from the extension), atomically.

    Returns
    -------
    matplotlib.figure.Figure
    """
    rows = list(table)
    if not rows:
        raise ParameterError("score_plot: the table is empty")
    names = list(dict.fromkeys(str(r["estimator"]) for r in rows))
    scenarios = list(dict.fromkeys(str(r["scenario"]) for r in rows))
    paths = list(dict.fromkeys(str(r["path"]) for r in rows))
    cell = {(str(r["scenario"]), str(r["path"]), str(r["estimator"])): r for r in rows}

    fig = _figure(figsize=(2.2 + 2.4 * len(scenarios), 4.2))
    axes = fig.subplots(1, len(scenarios), sharey=True, squeeze=False)[0]
    width = 0.8 / len(names)
    colours = [f"C{i}" for i in range(len(names))]
    for ax, sc in zip(axes, scenarios):
        for i, (name, colour) in enumerate(zip(names, colours)):
            xs, rmse, peak = [], [], []
            for j, p in enumerate(paths):
                r = cell.get((sc, p, name))
                if r is None:
                    continue
                xs.append(j - 0.4 + (i + 0.5) * width)
                rmse.append(float(r["rmse_mm"]))
                peak.append(float(r.get("max_mm", float("nan"))))
            ax.bar(xs, rmse, width=width * 0.9, color=colour, label=name if ax is axes[0] else None)
            ax.plot(xs, peak, linestyle="none", marker="_", markersize=8, color=colour)
        ax.set_title(sc)
        ax.set_xticks(range(len(paths)), [f"path {p}" for p in paths])
        ax.set_yscale("log")
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[0].set_ylabel("tcp error [mm]: RMSE (bars), max (ticks)")
    fig.legend(loc="outside upper center", ncols=len(names), frameon=False)
    _save(fig, out)
    return fig


def study_plot(rows: Sequence[dict[str, str]], *, out: str | os.PathLike | None = None) -> Figure:
    """Distribution of a batch study's tcp errors: the empirical CDF of the runs per path [mm].

    Two panels, the runs' maximum and RMS tcp error; one step curve per path (every run is a
    step of 1/n), its median marked, the failed runs counted in the legend. The numbers come
    from :func:`flexarm.batch.error_distribution`.

    Parameters
    ----------
    rows : sequence of dict
        The rows of a study's summary.csv (:func:`flexarm.batch.read_summary`).
    out : path, optional
        Also save the figure there (format from the extension), atomically.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ParameterError
        No run of the study succeeded (nothing to draw).
    """
    from .batch import error_distribution

    dist = error_distribution(rows)
    if not any(d["max_mm"].size for d in dist.values()):
        raise ParameterError("study_plot: no run of the study succeeded, there is no tcp error to draw")
    scenario = next(iter(rows))["scenario"]
    fig = _figure(figsize=(10, 4.2))
    axes = fig.subplots(1, 2, sharey=True)
    for i, (path, d) in enumerate(dist.items()):
        n = d["max_mm"].size
        if not n:
            continue
        label = f"path {path} ({n} runs" + (f", {d['failed']} failed)" if d["failed"] else ")")
        for ax, values in zip(axes, (d["max_mm"], d["rms_mm"])):
            ax.ecdf(values, color=f"C{i}", label=label if ax is axes[0] else None)
            ax.plot(np.median(values), 0.5, marker="o", color=f"C{i}")
    for ax, what in zip(axes, ("maximum", "RMS")):
        ax.set_xlabel(f"tcp error of a run, {what} over the run [mm]")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("fraction of runs (empirical CDF; o: median)")
    axes[0].set_ylim(0, 1.02)
    fig.suptitle(f"flexarm batch study: scenario {scenario}, {len(rows)} runs")
    fig.legend(loc="outside lower center", ncols=min(4, len(dist)), frameon=False)
    _save(fig, out)
    return fig


def ilc_plot(result: IlcResult, *, out: str | os.PathLike | None = None) -> Figure:
    """The errors of an ILC run (:func:`flexarm.ilc`): per iteration, and over time before and after.

    Left: the RMS tcp error of every iteration, true (solid) and as the estimator saw it
    (dashed), with the true maximum (dotted); right: the true tcp error over time of the first
    run and of the last. The title says what was learnt from (the ``truth`` option labelled).

    Parameters
    ----------
    result : IlcResult
        From :func:`flexarm.ilc`.
    out : path, optional
        Also save the figure there (format from the extension), atomically.
    """
    rows = result.rows()
    it = [r["iteration"] for r in rows]
    fig = _figure(figsize=(10.0, 4.2))
    left, right = fig.subplots(1, 2)
    left.plot(it, [r["true_rms_mm"] * 1e3 for r in rows], "o-", color="tab:blue", label="true, RMS")
    left.plot(it, [r["true_max_mm"] * 1e3 for r in rows], "o:", color="tab:blue", alpha=0.6, label="true, max")
    est = "estimated" if not result.is_truth else "estimated (= true: truth option)"
    left.plot(it, [r["est_rms_mm"] * 1e3 for r in rows], "s--", color="tab:orange", label=f"{est}, RMS")
    left.set_yscale("log")
    left.set(xlabel="iteration (0: no correction)", ylabel="tcp error [um]")
    left.xaxis.get_major_locator().set_params(integer=True)
    left.grid(True, which="both", alpha=0.3)
    left.legend(fontsize="small")
    for j, style in ((0, dict(color="0.5", lw=1)), (len(rows) - 1, dict(color="tab:blue", lw=1.2))):
        right.plot(result.t, result.true_error[j] * 1e6, label=f"iteration {j}", **style)
    right.set(xlabel="t [s]", ylabel="true tcp error [um]")
    right.grid(alpha=0.3)
    right.legend(fontsize="small")
    fig.suptitle(f"ILC: scenario {result.scenario}, path {result.path}; learnt from {result.label}",
                 fontsize="medium")
    _save(fig, out)
    return fig
