"""Figures, animation, the ds.flexarm accessor and the plot/paths/animate commands.

The figures are checked for what they contain (panels, labels with units, lines, markers,
legend entries, aspect), not for their pixels.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # before anything imports pyplot; flexarm.plotting itself never does

import subprocess  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from PIL import Image  # noqa: E402

import flexarm  # noqa: E402
from flexarm import kinematics, paths, plotting  # noqa: E402
from flexarm.cli import main  # noqa: E402
from flexarm.errors import InputFileError, ParameterError  # noqa: E402
from flexarm.io import write_dataset  # noqa: E402
from flexarm.metrics import summary, tcp_error  # noqa: E402


@pytest.fixture(scope="module")
def run():
    return flexarm.simulate(flexarm.scenario("ideal", "A", seed=3))


@pytest.fixture(scope="module")
def run_file(run, tmp_path_factory):
    return write_dataset(run, tmp_path_factory.mktemp("run") / "ideal_A.nc")


@pytest.fixture(scope="module", params=[".nc", ".mat", ".csv"])
def any_run_file(run, tmp_path_factory, request):
    return write_dataset(run, tmp_path_factory.mktemp("run") / f"ideal_A{request.param}")


def _labels(ax):
    return [line.get_label() for line in ax.get_lines()]


def _legend(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def _markers(ax, marker):
    return [line for line in ax.get_lines() if line.get_marker() == marker]


def _no_leftovers(directory):
    return not list(directory.glob("*.part"))


# -- the core stays free of matplotlib ----------------------------------------------------------


def test_importing_flexarm_does_not_import_matplotlib():
    code = ("import sys, flexarm, flexarm.cli, flexarm.io, flexarm.metrics; "
            "assert hasattr(__import__('xarray').Dataset, 'flexarm'); "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- run_plot ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def busy():
    """A run whose measurements and torques differ from the truth (ripple, noise, drift, errors)."""
    return flexarm.simulate(flexarm.scenario("sim2", "D", seed=1))


def test_run_plot_has_six_labelled_panels(run):
    fig = plotting.run_plot(run)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 6
    path, err, tau, du, acc, dacc = fig.axes
    assert (path.get_xlabel(), path.get_ylabel()) == ("x [m]", "z [m]")
    assert err.get_ylabel() == "tcp error [mm]" and err.get_xlabel() == "t [s]"
    for ax in (tau, du):
        assert "[N m]" in ax.get_ylabel() and ax.get_xlabel() == "t [s]"
    for ax in (acc, dacc):
        assert "[m/s^2]" in ax.get_ylabel() and ax.get_xlabel() == "t [s]"
    title = fig.get_suptitle()
    assert "scenario ideal" in title and "path A" in title and "seed 3" in title


def test_error_magnification():
    P_ref = np.column_stack((np.linspace(1.2, 1.5, 50), np.full(50, 0.8)))  # 0.3 m long
    for err, factor in ((7e-5, 200.0), (1.76e-3, 10.0), (2.9e-3, 10.0), (5.5e-3, 5.0), (1e-6, 20000.0)):
        P = P_ref + [0.0, err]
        assert plotting.error_magnification(P_ref, P) == factor
        # the largest error shows as at most, and more than a fifth of, the display fraction
        shown = factor * err / 0.3
        assert plotting.ERROR_DISPLAY_FRACTION / 5 < shown <= plotting.ERROR_DISPLAY_FRACTION
    assert plotting.error_magnification(P_ref, P_ref) == 1.0
    assert plotting.error_magnification(P_ref, P_ref + [0.0, 0.1]) == 1.0  # large errors at true scale


def test_run_plot_path_panel_magnifies_the_error(busy):
    path = plotting.run_plot(busy).axes[0]
    assert path.get_aspect() == 1.0  # equal axes
    P_ref, P = busy["P_ref"].values, busy["P"].values
    k = plotting.error_magnification(P_ref, P)
    assert k == 20.0  # 1.9 mm on a path 0.44 m high
    assert _legend(path)[:3] == ["reference", f"true, error x{k:g}", "start"]
    assert _legend(path)[3].startswith("largest error (t = ")
    assert f"x{k:g}" in path.get_title()
    ref, true, start, worst = path.get_lines()
    np.testing.assert_allclose(ref.get_xydata(), P_ref)
    np.testing.assert_allclose(true.get_xydata(), P_ref + k * (P - P_ref))
    assert start.get_marker() == "*"
    np.testing.assert_allclose(start.get_xydata()[0], P_ref[0])
    i = int(np.argmax(tcp_error(busy).values))
    np.testing.assert_allclose(worst.get_xydata()[0], P_ref[i] + k * (P[i] - P_ref[i]))
    # the legend's room is beside the path, not on it
    x_right = max(P_ref[:, 0].max(), true.get_xydata()[:, 0].max())
    assert path.get_xlim()[1] > x_right + 0.5 * np.ptp(P_ref, axis=0).max()


def test_run_plot_signals_and_what_separates_them(busy):
    _, err, tau, du, acc, dacc = plotting.run_plot(busy).axes
    (line,) = err.get_lines()
    np.testing.assert_allclose(line.get_ydata(), tcp_error(busy).values * 1e3)
    assert f"{summary(busy)['tcp_err_max_mm']:.3g} mm" in err.get_title()
    assert sorted(_legend(tau)) == sorted(
        f"{name} joint {j} ({kind})" for name, kind in (("tau_m", "commanded"), ("tau_ffw", "feed-forward")) for j in "12"
    )
    tau_1 = next(ln for ln in tau.get_lines() if ln.get_label().startswith("tau_m joint 1"))
    np.testing.assert_allclose(tau_1.get_ydata(), busy["tau_m"].sel(joint="1").values)
    assert sorted(_legend(du)) == ["u_m - tau_m joint 1", "u_m - tau_m joint 2"]
    for j, ln in zip("12", du.get_lines()):
        expected = (busy["u_m"] - busy["tau_m"]).sel(joint=j).values
        np.testing.assert_allclose(ln.get_ydata(), expected)
        assert np.abs(expected).max() > 0.01  # ripple of hundredths of a N m, now visible
    assert sorted(_legend(acc)) == sorted(
        f"{name} {a} ({kind})" for name, kind in (("acc", "true"), ("acc_meas", "measured")) for a in ("xs", "zs")
    )
    assert sorted(_legend(dacc)) == ["acc_meas - acc xs", "acc_meas - acc zs"]
    for a, ln in zip(("xs", "zs"), dacc.get_lines()):
        np.testing.assert_allclose(ln.get_ydata(), (busy["acc_meas"] - busy["acc"]).sel(sensor_axis=a).values)
    # the legends sit in head room above the curves
    for ax in (tau, du, acc, dacc):
        assert ax.get_ylim()[1] > max(np.max(ln.get_ydata()) for ln in ax.get_lines())


def test_run_plot_saves_atomically(run, tmp_path):
    out = tmp_path / "run.png"
    plotting.run_plot(run, out=out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _no_leftovers(tmp_path)
    svg = tmp_path / "run.svg"
    plotting.run_plot(run, out=svg)
    assert svg.read_text()[:200].lstrip().startswith("<?xml")


@pytest.mark.parametrize("name", ["run.xyz", "run", "run.gif.part"])
def test_run_plot_refuses_unknown_extension(run, tmp_path, name):
    with pytest.raises(InputFileError, match="extension"):
        plotting.run_plot(run, out=tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_run_plot_refuses_a_dataset_that_is_not_a_run(run):
    with pytest.raises(InputFileError, match="lacks acc_meas"):
        plotting.run_plot(run.drop_vars("acc_meas"))


def test_a_run_with_non_finite_signals_is_refused_in_one_line(run, tmp_path, capsys):
    """``flexarm plot`` of a run whose P holds NaN: one line naming the signal and the sample, no figure (a
    matplotlib ValueError before); the same for the animation's signals."""
    bad = run.copy(deep=True)
    bad["P"][25, 0] = np.nan
    with pytest.raises(InputFileError, match=r"^run_plot: the run's P is not finite at sample 25 \(t = 0.0250 s\)"):
        plotting.run_plot(bad)
    f = write_dataset(bad, tmp_path / "nan.nc")
    out = tmp_path / "nan.png"
    capsys.readouterr()
    assert main(["plot", str(f), "--out", str(out)]) == 2
    assert capsys.readouterr().err == ("flexarm plot: error: run_plot: the run's P is not finite at sample 25 "
                                       "(t = 0.0250 s); nothing drawn\n")
    assert not out.exists() and _no_leftovers(tmp_path)
    bad = run.copy(deep=True)
    bad["qm"][3, 1] = np.inf
    with pytest.raises(InputFileError, match="arm_animation: the run's qm is not finite at sample 3"):
        plotting.arm_animation(bad, out=tmp_path / "nan.gif")


def test_settings_nested_too_deep_are_one_line(run):
    bad = run.copy()
    bad.attrs["settings"] = '{"robot": ' + "[" * 100_000 + "]" * 100_000 + "}"
    with pytest.raises(InputFileError, match=r"^run attribute 'settings': no usable robot parameters \(RecursionError"):
        plotting.robot_parameters(bad)


# -- paths_plot ----------------------------------------------------------------------------------


def test_paths_plot_like_report_figure(tmp_path):
    out = tmp_path / "paths.png"
    fig = plotting.paths_plot(out=out)
    assert out.is_file() and _no_leftovers(tmp_path)
    assert len(fig.axes) == 4
    assert [ax.get_title() for ax in fig.axes] == ["Path A", "Path B", "Path C", "Path D"]
    home = kinematics.forward([0.0, 0.0], flexarm.RobotParameters.nominal())
    np.testing.assert_allclose(home, [1.4, 0.9])
    limits = {(ax.get_xlim(), ax.get_ylim()) for ax in fig.axes}
    assert len(limits) == 1  # same scale in every panel
    for ax, name in zip(fig.axes, "ABCD"):
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x direction [m]", "z direction [m]")
        assert ax.get_aspect() == 1.0
        P = paths.predefined(name).sample(flexarm.RobotParameters.nominal(), 1e-3).P[0]
        (star,) = _markers(ax, "*")
        (circle,) = _markers(ax, "o")
        np.testing.assert_allclose(star.get_xydata()[0], P[0])
        np.testing.assert_allclose(circle.get_xydata()[0], home)
        assert any(np.allclose(ln.get_xydata(), P) for ln in ax.get_lines())
        arrows = [t for t in ax.texts if getattr(t, "arrow_patch", None) is not None]
        assert 3 <= len(arrows) <= 6
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "tcp path (arrows: direction of travel)", "start", "tcp at qa = 0"]


def test_paths_plot_uses_the_given_link_lengths():
    params = flexarm.RobotParameters.nominal().replace(l=(1.0, 1.3))
    fig = plotting.paths_plot(params)
    (circle,) = _markers(fig.axes[0], "o")
    np.testing.assert_allclose(circle.get_xydata()[0], [1.3, 1.0])


@pytest.mark.parametrize("name", paths.PREDEFINED)
def test_direction_arrows_follow_the_path_clockwise(name):
    s = paths.predefined(name).sample(flexarm.RobotParameters.nominal(), 1e-3)
    pos, direction = plotting.direction_arrows(s.P[0], s.P[1])
    assert len(pos) >= 4 if name in "BD" else len(pos) >= 3
    np.testing.assert_allclose(np.hypot(*direction.T), 1.0)
    # each arrow lies on the path and points along its velocity
    for p, d in zip(pos, direction):
        i = np.argmin(np.hypot(*(s.P[0] - p).T))
        v = s.P[1][i]
        assert np.dot(v, d) > 0.99 * np.hypot(*v)
    # clockwise about the centre: (p - c) x d < 0
    c = s.P[0].mean(axis=0)
    cross = (pos[:, 0] - c[0]) * direction[:, 1] - (pos[:, 1] - c[1]) * direction[:, 0]
    assert np.all(cross < 0)


def test_direction_arrows_one_per_side_of_the_square():
    s = paths.predefined("A").sample(flexarm.RobotParameters.nominal(), 1e-3)
    _, direction = plotting.direction_arrows(s.P[0], s.P[1])
    np.testing.assert_allclose(direction, [[0, 1], [1, 0], [0, -1], [-1, 0]], atol=1e-9)


# -- animation -----------------------------------------------------------------------------------


def test_frame_indices():
    idx = plotting.frame_indices(3301, 1e-3, fps=25)
    assert idx[0] == 0 and idx[-1] == 3300
    assert np.all(np.diff(idx[:-1]) == 40)  # real time: 1/(25 * 1 ms) samples per frame
    assert len(plotting.frame_indices(100_001, 1e-3)) <= plotting.MAX_FRAMES + 1
    assert list(plotting.frame_indices(10, 1e-3, stride=4)) == [0, 4, 8, 9]


def test_arm_pose_exaggerates_the_deflection(run):
    params = plotting.robot_parameters(run)
    assert params == flexarm.RobotParameters.nominal()
    true = plotting.arm_pose(run)
    np.testing.assert_allclose(true.tcp, run["P"].values, atol=1e-12)  # exaggerate=1: the arm
    rigid = plotting.arm_pose(run, exaggerate=0.0)
    np.testing.assert_allclose(rigid.tcp, rigid.tcp_motor)  # exaggerate=0: the motor side
    big = plotting.arm_pose(run, exaggerate=50.0)
    np.testing.assert_allclose(big.tcp_motor, true.tcp_motor)
    shift_1 = np.hypot(*(true.tcp - true.tcp_motor).T)
    shift_50 = np.hypot(*(big.tcp - big.tcp_motor).T)
    assert shift_1.max() > 1e-4  # gravity deflects the gear by about a milliradian
    np.testing.assert_allclose(shift_50, 50 * shift_1, rtol=0.02)


def _arm_line(fig, label):
    return next(ln for ax in fig.axes for ln in ax.get_lines() if ln.get_label() == label)


def test_arm_animation_writes_a_gif(run, tmp_path):
    out = tmp_path / "arm.gif"
    fig = plotting.arm_animation(run, out=out, exaggerate=40.0, stride=500)
    assert _no_leftovers(tmp_path)
    frames = plotting.frame_indices(run.sizes["t"], 1e-3, stride=500)
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == len(frames) > 1
    # the figure shows the last frame: arm, motor side (dashed) and the whole tcp trace
    pose = plotting.arm_pose(run, exaggerate=40.0)
    arm = _arm_line(fig, "arm")
    np.testing.assert_allclose(arm.get_xydata(), [[0, 0], pose.elbow[-1], pose.tcp[-1]])
    motor = _arm_line(fig, "motor side (qm/eta)")
    assert motor.get_linestyle() == "--"
    np.testing.assert_allclose(motor.get_xydata(), [[0, 0], pose.elbow_motor[-1], pose.tcp_motor[-1]])
    assert len(_arm_line(fig, "tcp trace").get_xdata()) == run.sizes["t"]


def test_arm_animation_exaggerate_moves_the_drawn_arm(run, tmp_path):
    drawn = {}
    for x in (1.0, 80.0):
        fig = plotting.arm_animation(run, out=tmp_path / f"arm{x:g}.gif", exaggerate=x, stride=1650)
        drawn[x] = _arm_line(fig, "arm").get_xydata()
        motor = _arm_line(fig, "motor side (qm/eta)").get_xydata()
    elbow_moved = np.hypot(*(drawn[80.0][1] - drawn[1.0][1]))
    tcp_moved = np.hypot(*(drawn[80.0][2] - drawn[1.0][2]))
    assert elbow_moved > 0.01 and tcp_moved > 0.05  # metres: visible in the picture
    # at true scale the arm and its motor side are within a few millimetres
    assert np.hypot(*(drawn[1.0][2] - motor[2])) < 5e-3


def test_arm_animation_refuses_bad_arguments(run, tmp_path):
    with pytest.raises(InputFileError, match=".gif"):
        plotting.arm_animation(run, out=tmp_path / "arm.png")
    with pytest.raises(ParameterError, match="exaggerate"):
        plotting.arm_animation(run, out=tmp_path / "arm.gif", exaggerate=-1.0)
    with pytest.raises(ParameterError, match="fps"):
        plotting.arm_animation(run, out=tmp_path / "arm.gif", fps=0)
    assert list(tmp_path.iterdir()) == []


# -- accessor ------------------------------------------------------------------------------------


def test_accessor(run):
    assert run.flexarm.summary() == summary(run)
    np.testing.assert_array_equal(run.flexarm.tcp_error().values, tcp_error(run).values)
    fig = run.flexarm.plot()
    assert isinstance(fig, Figure) and len(fig.axes) == 6


# -- command line --------------------------------------------------------------------------------


def test_cli_plot(any_run_file, tmp_path, capsys):
    out = tmp_path / "run.png"
    assert main(["plot", str(any_run_file), "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert str(out) in capsys.readouterr().out


def test_cli_paths(tmp_path, capsys):
    out = tmp_path / "paths.pdf"
    assert main(["paths", "--plot", str(out)]) == 0
    assert out.read_bytes()[:5] == b"%PDF-"
    printed = capsys.readouterr().out
    assert all(f"  {name}  " in printed for name in "ABCD")
    assert main(["paths"]) == 0  # without --plot: the list only
    assert list(tmp_path.iterdir()) == [out]


def test_cli_paths_with_params(tmp_path):
    params = tmp_path / "robot.toml"
    params.write_text("[robot]\nl = [1.0, 1.3]\n")
    assert main(["paths", "--plot", str(tmp_path / "p.png"), "--params", str(params)]) == 0
    assert (tmp_path / "p.png").is_file()


def test_cli_animate(any_run_file, tmp_path):
    out = tmp_path / "arm.gif"
    assert main(["animate", str(any_run_file), "--out", str(out), "--exaggerate", "30", "--fps", "10",
                 "--stride", "400"]) == 0
    with Image.open(out) as im:
        assert im.n_frames > 1
        assert im.info["duration"] == 100  # ms per frame at 10 fps


@pytest.mark.parametrize("argv", [
    ["plot", "{run}", "--out", "{dir}/run.xyz"],
    ["paths", "--plot", "{dir}/paths.gif.txt"],
    ["animate", "{run}", "--out", "{dir}/arm.png"],
    ["plot", "{dir}/missing.nc", "--out", "{dir}/run.png"],
    ["run", "--scenario", "ideal", "--path", "A", "--out", "{dir}/r.nc", "--plot", "{dir}/r.bmp"],
], ids=["plot-extension", "paths-extension", "animate-extension", "plot-missing-run", "run-plot-extension"])
def test_cli_bad_output_exits_2_without_a_file(run_file, tmp_path, capsys, argv):
    argv = [a.format(run=run_file, dir=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("option", [["--exaggerate", "-2"], ["--fps", "0"], ["--stride", "x"]])
def test_cli_animate_rejects_bad_options(run_file, tmp_path, option, capsys):
    assert main(["animate", str(run_file), "--out", str(tmp_path / "a.gif"), *option]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []
