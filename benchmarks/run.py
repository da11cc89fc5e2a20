"""flexarm benchmarks: accuracy, speed and memory, measured side by side in one process.

Run from the project root (after `pip install -e .`):

    python benchmarks/run.py            # everything, writes benchmarks/RESULTS.md
    python benchmarks/run.py --quick    # fewer cases and repetitions; no DOP853, batch, ILC or test suite
    python benchmarks/run.py --sections ilc   # measure one section, keep the others as they are
    python benchmarks/run.py --only controllers   # one section, printed (RESULTS.md is not written)

The README quotes a few of these figures: the run rewrites the README's block between
README_BEGIN and README_END from the same numbers it writes to RESULTS.md, so that the two
always come from one run (tests/test_docs.py checks that every number in the block is in
RESULTS.md).

Timings are ratios of timings taken in the same process on the same machine (minimum of
interleaved repetitions), so that a shared, noisy machine moves them less than absolute times.
One function per section; each returns its Markdown lines and adds its README lines to
``readme``. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

import flexarm
from flexarm import _kernel, accelerometer, dataset, dynamics, effects, kinematics, paths, simulation
from flexarm._jet import Jet
from flexarm.dataset import to_dataset
from flexarm.controllers import Pid
from flexarm.feedforward import feedforward, ode_substeps
from flexarm.scenarios import TCP_ACCURACY

sys.path.insert(0, str(Path(__file__).resolve().parent))
import minimal_loop  # noqa: E402  (benchmarks/minimal_loop.py, the yardstick)

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "RESULTS.md"
README = ROOT.parent / "README.md"
#: The lines of README.md that enclose the figures this script writes there.
README_BEGIN = "<!-- benchmarks: written by benchmarks/run.py with benchmarks/RESULTS.md; do not edit -->"
README_END = "<!-- /benchmarks -->"
#: Sub-steps per 1 ms of the runs taken as converged (with the kernel's refinement).
CONVERGED = 64


def best_of(fns: dict, repeat: int, *, clock=time.perf_counter) -> dict[str, float]:
    """Minimum time [s] of each callable over ``repeat`` interleaved rounds (wall time unless ``clock``)."""
    best = {k: math.inf for k in fns}
    for f in fns.values():
        f()
    for _ in range(repeat):
        for k, f in fns.items():
            t0 = clock()
            f()
            best[k] = min(best[k], clock() - t0)
    return best


def kernel_run(prep: simulation.Prepared, n_sub: int):  # noqa: ANN201
    """The compiled closed loop on a prepared scenario with n_sub sub-steps: (out, refined samples)."""
    sc = prep.scenario
    p = _kernel.pack_robot(prep.robot, sc.controller)
    e = _kernel.pack_effects(sc.torque_ripple, sc.resolver_ripple, sc.motor_chirp, sc.tcp_force, sc.path.duration)

    def run():  # noqa: ANN202
        out, status, k, _, refined = _kernel.closed_loop(p, e, prep.ff.qm_ref, prep.ff.tau_ffw, prep.qm_noise,
                                                          prep.x0, sc.ts, n_sub)
        if status != _kernel.OK:
            raise RuntimeError(f"{sc.name} on {sc.path.name} with {n_sub} sub-steps diverged at sample {k}")
        return out, refined

    return run


def tcp(prep: simulation.Prepared, out: np.ndarray) -> np.ndarray:
    return kinematics.forward(out[_kernel.QA], prep.robot)


def solve_ivp_loop(sc: flexarm.Scenario, *, method: str = "RK45", rtol: float = 1e-8, atol: float = 1e-10,
                   t_max: float | None = None) -> tuple[float, np.ndarray]:
    """What a Python user would write: NumPy right-hand side, solve_ivp between samples.

    Same model, controller and effects (ripple inside the right-hand side; no chirp or tcp
    force). Returns the time [s] (the thread's CPU time, as the closed-loop section's) and the tcp at every sample.
    """
    prep = simulation.prepare(sc)
    robot, ts = prep.robot, sc.ts
    eta = np.asarray(robot.eta)
    n = prep.sample.t.size if t_max is None else int(t_max / ts) + 1
    pid = Pid(sc.controller)

    def f(t, x, tau):  # noqa: ANN001, ANN202
        u = tau + sc.torque_ripple.torque(eta * x[2:4], tau) if sc.torque_ripple is not None else tau
        return np.concatenate((x[4:], dynamics.forward_dynamics(x[:4], x[4:], u, robot)))

    t0 = time.thread_time()
    x = prep.x0.copy()
    P = np.empty((n, 2))
    for k in range(n):
        qm = eta * x[2:4]
        meas = qm + prep.qm_noise[k]
        if sc.resolver_ripple is not None:
            meas = meas + sc.resolver_ripple.error(qm)
        tau = pid.update(prep.ff.qm_ref[k], meas, prep.ff.tau_ffw[k])
        P[k] = kinematics.forward(x[:2], robot)
        if k + 1 < n:
            x = solve_ivp(f, (k * ts, (k + 1) * ts), x, method=method, rtol=rtol, atol=atol, args=(tau,)).y[:, -1]
    return time.thread_time() - t0, P


# -- accuracy --------------------------------------------------------------------------------------------


def wave_csv(directory: Path) -> Path:
    """A CSV tcp path with reversals in both axes (121 points over 3 s)."""
    t = np.linspace(0.3, 3.3, 121)
    u = (t - 0.3) / 3.0
    x = 1.35 + 0.12 * np.sin(4 * np.pi * u) * np.sin(np.pi * u)
    z = 0.85 + 0.12 * np.sin(6 * np.pi * u) * np.sin(np.pi * u)
    f = directory / "wave.csv"
    f.write_text("t,x,z\n" + "".join(f"{a:.4f},{b:.5f},{c:.5f}\n" for a, b, c in zip(t, x, z)))
    return f


def accuracy_cases(quick: bool, csv: Path) -> dict[str, flexarm.Scenario]:
    """Scenarios the accuracy rule is measured on (the first twelve in --quick)."""
    sc = flexarm.scenario
    cases = {f"{s}/{p}": sc(s, p) for s in ("ideal", "sim1", "sim2") for p in "ABCD"}
    if quick:
        return cases
    r = flexarm.RobotParameters.nominal()
    stiff = r.replace(k_low=tuple(4 * v for v in r.k_low), k_high=tuple(4 * v for v in r.k_high))
    soft = r.replace(k_low=tuple(v / 4 for v in r.k_low), k_high=tuple(v / 4 for v in r.k_high))
    for p in "AD":
        cases[f"sim1/{p} + chirp"] = sc("sim1", p, motor_chirp=effects.MotorChirp())
        cases[f"sim1/{p} + tcp force (off-grid)"] = sc("sim1", p, tcp_force=effects.TcpForce(t_on=1.00031, t_off=1.5))
        cases[f"sim1/{p}, Ts 0.5 ms"] = sc("sim1", p, ts=5e-4)
        cases[f"sim1/{p}, Ts 2 ms"] = sc("sim1", p, ts=2e-3)
        cases[f"sim1/{p}, springs x4"] = sc("sim1", p, robot=stiff)
        cases[f"sim1/{p}, springs /4"] = sc("sim1", p, robot=soft)
    for s in ("sim1", "sim2"):
        for p in "BD":
            for seed in (1, 2, 3):
                cases[f"{s}/{p}, seed {seed}"] = sc(s, p, seed=seed)
    cases["sim1/CSV"] = sc("sim1", str(csv))
    cases["sim2/CSV + tcp force"] = sc("sim2", str(csv), tcp_force=effects.TcpForce(t_on=1.2, t_off=2.0))
    cases["sim1/D, ripple x10"] = sc("sim1", "D", torque_ripple=effects.TorqueRipple(A_c=0.05, A_t=(0.2, 0.1, 0.05)))
    cases["sim2/B + chirp + tcp force"] = sc("sim2", "B", motor_chirp=effects.MotorChirp(),
                                            tcp_force=effects.TcpForce(t_on=0.9003, t_off=1.7))
    return cases


def converged_tcp(prep: simulation.Prepared) -> np.ndarray:
    """The tcp [m] of the kernel's run at CONVERGED sub-steps per 1 ms (scaled with Ts), shape (n, 2)."""
    return tcp(prep, kernel_run(prep, round(CONVERGED * prep.scenario.ts / 1e-3))()[0])


def tcp_error(P: np.ndarray, ref: np.ndarray) -> float:
    """The worst distance [m] between two tcp records (inf where one is not finite: a diverged run)."""
    err = float(np.hypot(*(P - ref).T).max())
    return err if math.isfinite(err) else math.inf


#: A converged run of the yardstick's model: (case, its preparation, its converged tcp).
Converged = tuple[str, simulation.Prepared, np.ndarray]


def ideal_runs() -> list[Converged]:
    """ideal x A-D, the cases where the minimal loop is the simulated model exactly, with their converged tcp."""
    runs = []
    for p in "ABCD":
        prep = simulation.prepare(flexarm.scenario("ideal", p))
        runs.append((f"ideal/{p}", prep, converged_tcp(prep)))
    return runs


def plain_error(runs: list[Converged], n: int) -> tuple[float, str]:
    """The minimal loop's worst tcp error [m] over the runs at n uniform sub-steps per sample, and its case."""
    errors = [(tcp_error(kinematics.forward(minimal_loop.run(prep.scenario, n, prep)(), prep.robot), ref), name)
              for name, prep, ref in runs]
    return max(errors)


def fewest_plain_substeps(runs: list[Converged], budget: float) -> tuple[int, float]:
    """The fewest uniform sub-steps per sample at which the minimal loop's worst tcp error over the runs is
    at most ``budget`` [m] (up to CONVERGED), and that error."""
    for n in range(1, CONVERGED + 1):
        err, _ = plain_error(runs, n)
        if err <= budget:
            return n, err
    raise RuntimeError(f"the minimal loop does not reach {budget * 1e6:.3f} um within {CONVERGED} sub-steps")


def section_accuracy(quick: bool) -> list[str]:
    """Worst tcp error against converged runs: the default rule and fixed sub-step counts."""
    counts = (2, 3, 4, 6, 8)
    with tempfile.TemporaryDirectory() as tmp:
        cases = accuracy_cases(quick, wave_csv(Path(tmp)))
        worst = {key: (0.0, "") for key in ("default", *counts)}
        ideal: list[Converged] = []
        refined_share = []
        for name, sc in cases.items():
            prep = simulation.prepare(sc)
            per_ms = sc.ts / 1e-3
            ref = converged_tcp(prep)
            for key in ("default", *counts):
                n = prep.n_sub if key == "default" else max(1, round(key * per_ms))
                try:
                    out, refined = kernel_run(prep, n)()
                    err = tcp_error(tcp(prep, out), ref)
                except RuntimeError:
                    err = math.inf
                if key == "default":
                    refined_share.append(refined / prep.sample.t.size)
                if err > worst[key][0]:
                    worst[key] = (err, name)
            if sc.name == "ideal":  # the minimal loop is this model exactly: the error without refinement
                ideal.append((name, prep, ref))
    fewest, _ = fewest_plain_substeps(ideal, TCP_ACCURACY)
    plain = {n: plain_error(ideal, n) for n in sorted({2, 3, 4, 8, 16, fewest})}
    lines = [
        "## Accuracy of the integration: sub-steps against the worst tcp error",
        "",
        f"Against runs with {CONVERGED} RK4 sub-steps per 1 ms (refined too) on {len(cases)} cases"
        + (" (ideal, sim1, sim2 x A-D)" if quick else " (ideal, sim1, sim2 x A-D; sim1 with the chirp, an off-grid "
           "tcp force, Ts 0.5 and 2 ms, springs 4x stiffer and softer, on A and D; seeds 1-3 of sim1 and sim2 on "
           "B and D; a CSV path; 10x ripple; sim2 with chirp and force)")
        + ". Sub-steps are per 1 ms (scaled with Ts); every count refines 8x the samples where a friction switches.",
        "",
        "| sub-steps per sample | worst tcp error | case |",
        "|---|---|---|",
    ]
    for key, (err, name) in worst.items():
        label = "default (the rule: 3 at Ts = 1 ms)" if key == "default" else f"{key}"
        lines.append(f"| {label} | {err * 1e6:.3f} um | {name} |")
    lines += [
        "",
        f"Samples refined by the default: {100 * max(refined_share):.1f} % at most "
        f"(median {100 * statistics.median(refined_share):.2f} %).",
        "",
        "Without the refinement (the minimal loop of benchmarks/minimal_loop.py, which is the ideal model "
        "exactly), on ideal x A-D:",
        "",
        "| uniform sub-steps per 1 ms | worst tcp error | case |",
        "|---|---|---|",
    ]
    lines += [f"| {n} | {err * 1e6:.3f} um | {name} |" for n, (err, name) in plain.items()]
    lines += ["", f"The fewest uniform sub-steps at which the minimal loop meets {TCP_ACCURACY * 1e6:g} um on ideal x "
              f"A-D: **{fewest}** (the yardstick of the closed-loop section)."]
    lines += [
        "",
        "What sets the error: the motors' fastest time constant, ``jm / (f_c alpha)`` ~ 0.13 ms where the "
        "smoothed Coulomb friction is steepest (zero motor speed; RK4 is stable up to h = 2.785 times it), and the "
        "speed reversals, where the friction switches by 2 f_c within tens of microseconds: a uniform step across "
        "them leaves tenths of a micrometre at any step longer than ~30 us, the refinement removes it. The ripple "
        "(up to ~900 Hz), the chirp and the tcp force (steps split at its switches) do not bind; nor does Ts "
        "except through the step. The rule (flexarm.simulation.substeps) sets the step from the friction's rate "
        "(and the springs' frequency), so a robot with faster motors gets more sub-steps.",
        "",
    ]
    if not quick:
        lines += section_accuracy_dop853()
    return lines


def section_accuracy_dop853() -> list[str]:
    """The converged runs against scipy's DOP853 at rtol 1e-12 (minutes)."""
    lines = ["The converged runs against a closed loop integrated by DOP853 (rtol 1e-12, atol 1e-14):", "",
             "| case | 64 sub-steps vs DOP853 | default vs DOP853 |", "|---|---|---|"]
    for name in ("ideal/D", "sim2/B"):
        sc = flexarm.scenario(*name.split("/"))
        prep = simulation.prepare(sc)
        _, P_dop = solve_ivp_loop(sc, method="DOP853", rtol=1e-12, atol=1e-14)
        e64 = np.hypot(*(tcp(prep, kernel_run(prep, CONVERGED)()[0]) - P_dop).T).max()
        e_def = np.hypot(*(tcp(prep, kernel_run(prep, prep.n_sub)()[0]) - P_dop).T).max()
        lines.append(f"| {name} | {e64 * 1e6:.4f} um | {e_def * 1e6:.3f} um |")
    return lines + [""]


# -- speed ------------------------------------------------------------------------------------------------


def minimal_loop_accuracy() -> tuple[float, tuple[int, float], tuple[int, float], list[int]]:
    """On ideal x A-D against converged runs: the default's worst tcp error, the fewest uniform
    sub-steps of the minimal loop (and its error) meeting the budget and matching the default,
    and the counts above that which exceed the default's error again."""
    ideal = ideal_runs()
    default_error = max(tcp_error(tcp(prep, kernel_run(prep, prep.n_sub)()[0]), ref) for _, prep, ref in ideal)
    n_match, err_match = fewest_plain_substeps(ideal, default_error)
    # the plain loop's error is not monotone in the count (the speed reversals fall differently in its steps)
    exceed = [m for m in range(n_match + 1, 2 * n_match + 1) if plain_error(ideal, m)[0] > default_error]
    return default_error, fewest_plain_substeps(ideal, TCP_ACCURACY), (n_match, err_match), exceed


def section_closed_loop(rep: int, quick: bool, readme: list[str]) -> list[str]:
    """The kernel against the minimal loop (per sub-step, and end to end at the same accuracy) and against solve_ivp.

    The minimal loop's sub-steps are measured, not assumed: the fewest uniform sub-steps at which it
    meets the 1 um budget on ideal x A-D against converged runs (the target's yardstick), and the fewest
    at which it matches the default's own worst error there (what the kernel's refinement buys).
    """
    default_error, (n_budget, err_budget), (n_match, err_match), exceed = minimal_loop_accuracy()
    sc = flexarm.scenario("sim1", "A")
    prep = simulation.prepare(sc)
    n, samples = prep.n_sub, prep.sample.t.size
    _, refined = kernel_run(prep, n)()
    no_effects = simulation.prepare(sc.replace(torque_ripple=None, resolver_ripple=None))
    ripple_only = simulation.prepare(sc.replace(resolver_ripple=None))
    resolver_only = simulation.prepare(sc.replace(torque_ripple=None))
    fns = {
        "simulate": lambda: flexarm.simulate(sc),
        "kernel": kernel_run(prep, n),
        "kernel, no effects": kernel_run(no_effects, n),
        "kernel, ripple only": kernel_run(ripple_only, n),
        "kernel, resolver only": kernel_run(resolver_only, n),
        **{f"minimal {m}": minimal_loop.run(sc, m, prep) for m in sorted({n, n_budget, n_match})},
    }
    # the calling thread's CPU time: every callable runs in this one thread, and on a shared machine
    # its time waiting for a core would otherwise count (equal to wall time on an idle machine)
    t = best_of(fns, rep, clock=time.thread_time)
    # the 2x target's ratio from its two callables alone, interleaved; within the rounds of all
    # seven it read a few per cent higher (1.83x against 1.79x, 2026-12-22; both are reported)
    pair = best_of({"simulate": fns["simulate"], "minimal": fns[f"minimal {n_budget}"]}, 2 * rep,
                   clock=time.thread_time)
    steps = {name: samples * n + kernel_run(run_prep, n)()[1] * n * _kernel.REFINE
             for name, run_prep in (("kernel", prep), ("kernel, no effects", no_effects),
                                    ("kernel, ripple only", ripple_only), ("kernel, resolver only", resolver_only))}
    per_step = {name: t[name] / count for name, count in steps.items()}
    per_step["minimal"] = t[f"minimal {n}"] / (samples * n)
    ivp_t, _ = solve_ivp_loop(sc, t_max=0.5 if quick else None)
    ivp_full = ivp_t * sc.path.duration / 0.5 if quick else ivp_t
    motion = sc.path.duration
    ms = {k: v * 1e3 for k, v in t.items()}
    budget = f"{TCP_ACCURACY * 1e6:g} um"
    to_budget, to_match = pair["simulate"] / pair["minimal"], t["simulate"] / t[f"minimal {n_match}"]
    among_all = t["simulate"] / t[f"minimal {n_budget}"]
    readme.append(f"- a warm `simulate(sim1, A)` ({motion:g} s of motion) takes {pair['simulate'] * 1e3:.2f} ms of CPU time "
                  f"(minimum of {2 * rep}), {to_budget:.2f} times a minimal compiled RK4 loop of the same robot and PID (no effects) "
                  f"at the {n_budget} sub-steps at which it meets {budget}, {ivp_full / pair['simulate']:.0f}x less than "
                  "a NumPy right-hand side integrated by `solve_ivp` between samples")
    return [
        f"## Closed loop, sim1 on path A ({motion:g} s of motion, {samples} samples, {n} RK4 sub-steps per "
        f"sample, {refined} samples refined {_kernel.REFINE}x)",
        "",
        f"The minimal loop's sub-steps are measured on ideal x A-D (the model it integrates exactly) against runs "
        f"with {CONVERGED} sub-steps: it first meets {budget} at **{n_budget}** uniform sub-steps per sample "
        f"(worst {err_budget * 1e6:.3f} um); the default (the rule's {n} sub-steps with the refinement) leaves "
        f"{default_error * 1e6:.3f} um there, which the minimal loop first matches at {n_match} sub-steps (worst "
        f"{err_match * 1e6:.3f} um)"
        + (f"; its error is not monotone in the count: {', '.join(map(str, exceed))} sub-steps exceed it again."
           if exceed else "."),
        "",
        f"| what | thread CPU time (min of {rep}, interleaved) | per RK4 sub-step |",
        "|---|---|---|",
        f"| `simulate(sim1, A)` warm, end to end | {ms['simulate']:.1f} ms | |",
        f"| compiled closed-loop kernel, all sim1 effects | {ms['kernel']:.1f} ms | {per_step['kernel'] * 1e9:.0f} ns |",
        f"| compiled kernel, no ripple or resolver | {ms['kernel, no effects']:.1f} ms | "
        f"{per_step['kernel, no effects'] * 1e9:.0f} ns |",
        f"| compiled kernel, torque ripple only | {ms['kernel, ripple only']:.1f} ms | "
        f"{per_step['kernel, ripple only'] * 1e9:.0f} ns |",
        f"| compiled kernel, resolver ripple only | {ms['kernel, resolver only']:.1f} ms | "
        f"{per_step['kernel, resolver only'] * 1e9:.0f} ns |",
        f"| minimal RK4 loop (benchmarks/minimal_loop.py, no effects), {n} sub-steps (the kernel's) | "
        f"{ms[f'minimal {n}']:.1f} ms | {per_step['minimal'] * 1e9:.0f} ns |",
        f"| minimal RK4 loop, {n_budget} sub-steps (the fewest meeting {budget} on ideal x A-D) | "
        f"{ms[f'minimal {n_budget}']:.1f} ms | |",
        f"| minimal RK4 loop, {n_match} sub-steps (the fewest matching the default's {default_error * 1e6:.3f} um "
        f"on ideal x A-D) | {ms[f'minimal {n_match}']:.1f} ms | |",
        f"| NumPy RHS + `solve_ivp` (RK45, rtol 1e-8){' (0.5 s, scaled)' if quick else ''} | {ivp_full:.2f} s | |",
        "",
        f"- kernel per sub-step, all sim1 effects / minimal loop: **{per_step['kernel'] / per_step['minimal']:.2f}x** "
        "(target <= 1.3x); without ripple and resolver: "
        f"{per_step['kernel, no effects'] / per_step['minimal']:.2f}x; the torque ripple alone "
        f"{per_step['kernel, ripple only'] / per_step['minimal']:.2f}x (its four harmonics of the motor angle at "
        f"every RK4 stage), the resolver ripple alone {per_step['kernel, resolver only'] / per_step['minimal']:.2f}x",
        f"- warm simulate / minimal loop at the same accuracy, {n_budget} sub-steps (the fewest at which it meets "
        f"{budget}): **{to_budget:.2f}x** (target <= 2x; {pair['simulate'] * 1e3:.2f} against "
        f"{pair['minimal'] * 1e3:.2f} ms, the two alone interleaved, min of {2 * rep}; {among_all:.2f}x within the "
        "rounds of the table); the whole of simulate (preparation, closed loop with the effects, dataset) "
        "against the bare loop",
        f"- warm simulate / minimal loop at the default's accuracy, {n_match} sub-steps: {to_match:.2f}x (the "
        "refinement where a friction switches buys accuracy the plain loop needs more sub-steps for)",
        f"- solve_ivp / simulate: {ivp_full / pair['simulate']:.0f}x",
        "",
    ]


def section_preparation(rep: int) -> list[str]:
    """Where the preparation spends its time (path sampling and the feed-forward), against simulate."""
    sc = flexarm.scenario("sim1", "A")
    robot, ts, path = sc.complexity.apply(sc.ffw_robot), sc.ts, sc.path
    t = np.arange(path.sample(robot, ts).t.size) * ts
    P = path._jet(t)
    qa = Jet(_kernel.inverse_kinematics_taylor(np.ascontiguousarray(P.c), *robot.l, 1.0, paths._MIN_MANIPULABILITY)[0])
    sample = path.sample(robot, ts, limits=sc.limits)
    p = _kernel.pack_robot(robot)
    tau = _kernel.arm_torque_derivatives(np.ascontiguousarray(sample.qa), p)
    ff = feedforward(sample, robot, ts)
    n_ode = ode_substeps(ts, robot)

    def streams_and_state():  # noqa: ANN202  (as prepare does them)
        return (simulation._stream(sc.seed, "qm_noise").standard_normal((t.size, 2)) * sc.noise.sigma_qm,
                simulation._stream(sc.seed, "acc_noise").standard_normal((t.size, 2)) * sc.noise.sigma_acc,
                dynamics.static_equilibrium(sample.qa[0, 0], robot), simulation.substeps(ts, robot))

    parts = {
        "simulate": lambda: flexarm.simulate(sc),
        "prepare": lambda: simulation.prepare(sc),
        "path sampling": lambda: path.sample(robot, ts, limits=sc.limits),
        "  segments and time laws (Taylor coefficients of the tcp path; lines compiled)": lambda: path._jet(t),
        "  inverse kinematics and its Taylor orders, with the reach and singularity checks (compiled, one pass)":
            lambda: _kernel.inverse_kinematics_taylor(np.ascontiguousarray(P.c), *robot.l, 1.0,
                                                      paths._MIN_MANIPULABILITY),
        "  derivatives from the Taylor coefficients, tcp and arm angles (compiled)":
            lambda: (qa.derivatives(), P.derivatives()),
        "feed-forward": lambda: feedforward(sample, robot, ts),
        "  arm torque and its derivatives (compiled)": lambda: _kernel.arm_torque_derivatives(sample.qa, p),
        f"  deflection ODE from the static deflection, with dq' and dq'' at the samples (compiled, {n_ode} RK4 steps per sample)":
            lambda: _kernel.deflection_ode(tau[0], tau[1], p, ts, n_ode),
        "  motor reference and torque, with the motor friction (compiled)":
            lambda: _kernel.motor_reference(sample.qa, ff.dq, tau[0], p),
        "noise streams, initial state, sub-step rule": streams_and_state,
        "reference preparation (Taylor jets throughout)": lambda: simulation.prepare(sc, engine="reference"),
    }
    best = best_of(parts, rep)
    sim = best.pop("simulate")
    share = (best["path sampling"] + best["feed-forward"]) / sim
    rest = {  # the parts not timed alone, by difference
        "path sampling": "  the rest, by difference: the speed and acceleration limits, the calls",
        "feed-forward": "  the rest, by difference: packed parameters, the calls",
    }
    lines = ["## Preparation: path sampling and feed-forward of sim1 on path A", "",
             f"| part | time (min of {rep}) | share of a warm simulate ({sim * 1e3:.1f} ms) |", "|---|---|---|"]
    stage = None
    for k, v in best.items():
        if not k.startswith("  ") and stage in rest:
            inner = sum(best[j] for j in list(best)[list(best).index(stage) + 1:list(best).index(k)])
            lines.append(f"| {rest[stage]} | {(best[stage] - inner) * 1e3:.2f} ms | "
                         f"{100 * (best[stage] - inner) / sim:.1f} % |")
        if not k.startswith("  "):
            stage = k
        lines.append(f"| {k} | {v * 1e3:.2f} ms | {100 * v / sim:.1f} % |")
    lines += ["", f"- path sampling + feed-forward: **{100 * share:.1f} %** of a warm simulate (target <= 25 %); "
              f"the whole preparation {100 * best['prepare'] / sim:.1f} %", ""]
    return lines


def section_simulate(rep: int) -> list[str]:
    """Where a warm simulate spends its time: preparation, closed loop, and the dataset's parts."""
    sc = flexarm.scenario("sim1", "A")
    prep = simulation.prepare(sc)
    out = simulation._closed_loop_compiled(prep)
    qa, qa_dot, qa_ddot = out[_kernel.QA], out[_kernel.QA_DOT], out[_kernel.QA_DDOT]
    robot, t = prep.robot, prep.sample.t
    parts = {
        "simulate": lambda: flexarm.simulate(sc),
        "preparation (`prepare`: path, feed-forward, noise, initial state)": lambda: simulation.prepare(sc),
        "closed loop (parameters packed, compiled kernel)": lambda: simulation._closed_loop_compiled(prep),
        "signals and dataset (`_signals`, `to_dataset`)": lambda: to_dataset(simulation._signals(prep, *out)),
        "  tcp position and accelerometer, nominal and true mounting (compiled, one pass)":
            lambda: _kernel.sensor_record(qa, qa_dot, qa_ddot, _kernel.pack_robot(robot),
                                          _kernel.pack_sensor(sc.mounting, robot.g)),
        "  offset and measurement of the accelerometer, ground truth of the tcp force (off: zeros)":
            lambda: (np.zeros((t.size, 2)), np.full((t.size, 2), sc.drift) + prep.acc_drift + prep.acc_noise),
        "  dimension coordinates (time index, labels)": lambda: dataset._coordinates(t),
        "  settings as JSON (computed once per scenario: the attribute)": lambda: sc.settings_json,
    }
    best = best_of(parts, rep)
    sim = best.pop("simulate")
    total = best["signals and dataset (`_signals`, `to_dataset`)"]
    best["  variables, attributes and the Dataset (by difference)"] = total - sum(
        v for k, v in best.items() if k.startswith("  "))
    main_parts = sum(v for k, v in best.items() if not k.startswith("  "))
    numpy_sensors = best_of({"numpy": lambda: (kinematics.forward(qa, robot),
                                               accelerometer.specific_force(qa, qa_dot, qa_ddot, robot))}, rep)["numpy"]
    lines = ["## Where a warm `simulate(sim1, A)` spends its time", "",
             f"| part | time (min of {rep}) | share of a warm simulate ({sim * 1e3:.1f} ms) |", "|---|---|---|"]
    lines += [f"| {k} | {v * 1e3:.2f} ms | {100 * v / sim:.1f} % |" for k, v in best.items()]
    outside = sim - best["closed loop (parameters packed, compiled kernel)"]
    lines += ["", f"- the three stages add up to {main_parts * 1e3:.1f} ms of the {sim * 1e3:.1f} ms; everything "
              f"outside the compiled closed loop: **{outside * 1e3:.2f} ms**; the preparation's parts are in the next "
              "section; the ripples' and the chirp's ground truth come from the kernel, which records what it adds "
              "into qm_meas and u_m",
              f"- the same tcp position and accelerometer by the readable NumPy functions (kinematics.forward, "
              f"accelerometer.specific_force; equal to the bit): {numpy_sensors * 1e3:.2f} ms", ""]
    return lines


def long_path(seconds: float) -> paths.Path:
    """A back-and-forth tcp path of the given length: 0.6 s sides of square A, 0.2 s holds."""
    n_sides = max(1, round((seconds - 0.4) / 0.6))
    corners = [(1.25, 0.70), (1.25, 1.00), (1.45, 1.00), (1.45, 0.70)]
    pts = [corners[i % 4] for i in range(n_sides + 1)]
    return paths.cartesian_path(pts, [0.6] * n_sides, hold=(0.2, 0.2), name=f"{seconds:g}s")


def section_length(readme: list[str]) -> list[str]:
    """Cost against the length of the motion, and the memory of a 100 s run."""
    lines = ["## Cost against length of motion (sim1, back-and-forth tcp path)", "",
             "| motion | samples | simulate (min) | per second of motion |", "|---|---|---|---|"]
    per_s = []
    for seconds in (1.0, 10.0, 100.0):
        sc = flexarm.scenario("sim1", long_path(seconds))
        t_min = best_of({"run": lambda: flexarm.simulate(sc)}, 3 if seconds < 100 else 2)["run"]
        per_s.append(t_min / sc.path.duration)
        lines.append(f"| {sc.path.duration:g} s | {int(sc.path.duration / sc.ts) + 1} | {t_min * 1e3:.1f} ms | "
                     f"{per_s[-1] * 1e3:.2f} ms |")
    readme.append(f"- the cost per second of motion of a 100 s run is {per_s[2] / per_s[1]:.2f} times that of a 10 s run")
    sc100 = flexarm.scenario("sim1", long_path(100.0))
    tracemalloc.start()
    flexarm.simulate(sc100)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return lines + ["", f"- cost per second of motion, 100 s vs 10 s: {per_s[2] / per_s[1]:.2f} (1.0 = linear)",
                    f"- peak memory allocated during a 100 s run (tracemalloc): **{peak / 2**20:.0f} MB** "
                    "(target < 300 MB)", ""]


#: Packages a `flexarm run` to a .nc file should not need to import.
HEAVY_IMPORTS = ("dask", "dask.array", "dask.dataframe", "distributed", "matplotlib", "scipy.io", "scipy.integrate",
                 "scipy.optimize", "scipy.signal", "flexarm.estimators", "flexarm.learning", "flexarm.batch", "pandas")

#: The steps of a `flexarm run` to .nc, timed one by one in a fresh process (argv: the output
#: file): the imports in dependency order (each line the modules the earlier ones did not bring),
#: the run (its kernels compiled at install time, csrc/), the write and the printed figures; a warm simulate for comparison; then the heavy packages imported.
_RUN_STEPS = """
import sys, time
laps = []
t0 = time.perf_counter()
def lap(name):
    global t0
    t = time.perf_counter()
    laps.append((name, t - t0))
    t0 = t
import numpy
lap("import numpy")
import flexarm.cli
lap("import flexarm and its command line")
from flexarm import scenario
from flexarm.simulation import record
sc = scenario("sim1", "A")
rec = record(sc)
lap("simulation: first run (the compiled kernels)")
import flexarm.dataset
lap("output: import xarray (pandas)")
from flexarm import io, metrics
ds = flexarm.dataset.to_dataset(rec)
io.write_dataset(ds, sys.argv[1])
lap("output: dataset and NetCDF write (netCDF4)")
metrics.summary(ds)
lap("output: summary figures")
flexarm.simulate(sc)
lap("(a warm simulate, for comparison)")
heavy = [m for m in {heavy!r} if m in sys.modules]
for name, seconds in laps:
    print(f"{{seconds:.4f}} {{name}}")
print(",".join(heavy))
"""


def first_run_env() -> dict[str, str]:
    """The environment of a command's first run, which fills the cache a second run finds:
    Python's bytecode (written even where PYTHONDONTWRITEBYTECODE is set, as a
    user's first run would)."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def run_steps(out: str, repeat: int) -> tuple[dict[str, float], str]:
    """Median wall time [s] of each step of :data:`_RUN_STEPS` over ``repeat`` fresh processes; the heavy packages."""
    steps: dict[str, list[float]] = {}
    code = _RUN_STEPS.format(heavy=HEAVY_IMPORTS)
    for _ in range(repeat):
        lines = subprocess.run([sys.executable, "-c", code, out], check=True, capture_output=True,
                               text=True).stdout.strip().splitlines()
        for line in lines[:-1]:
            seconds, name = line.split(" ", 1)
            steps.setdefault(name, []).append(float(seconds))
        heavy = lines[-1]
    return {name: statistics.median(v) for name, v in steps.items()}, heavy


#: Runs the command of its arguments and prints its wall time [s] and peak memory [kB]: a small
#: process between the benchmark and the command, since a child's peak memory counts the pages
#: of the process it was forked from (this benchmark's, hundreds of MB) until it execs.
_MEASURED = """
import resource, subprocess, sys, time
t0 = time.perf_counter()
done = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
wall = time.perf_counter() - t0
if done.returncode != 0:
    sys.exit(f"exit {done.returncode}: {done.stderr[-500:]}")
print(wall, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""


def cold_command(cmd: list[str]) -> tuple[float, float]:
    """Wall time [s] and peak memory [MB] of ``cmd`` as its first run after an install: in a fresh
    process, with flexarm's own modules compiled from source (a copy of the package without its
    bytecode, first on the path, as after ``pip install -e .``; pip compiles the dependencies'
    bytecode when it installs them). The kernels need nothing at run time: they were compiled
    at install."""
    with tempfile.TemporaryDirectory() as site, tempfile.TemporaryDirectory() as cwd:
        shutil.copytree(Path(flexarm.__file__).parent, Path(site) / "flexarm",
                        ignore=shutil.ignore_patterns("__pycache__"))
        env = dict(first_run_env(), PYTHONPATH=site)
        out = subprocess.run([sys.executable, "-c", _MEASURED, *cmd], env=env, cwd=cwd, check=True,
                             capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1]) / 1024.0  # ru_maxrss in kB on Linux


def section_command_line(repeat: int, readme: list[str]) -> list[str]:
    """`flexarm run` of sim1 on A: its first run (cold) and a second one, where the time goes step
    by step, the heavy packages; the first scoring of the learner rts-fit on one record."""
    exe = shutil.which("flexarm") or str(Path(sys.executable).with_name("flexarm"))
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "r.nc")
        args = ["run", "--scenario", "sim1", "--path", "A", "--out", out]
        cold_run, cold_run_mb = cold_command([exe, *args])
        cold_score, cold_score_mb = cold_command([exe, "score", "--estimators", "rts-fit", "--scenarios", "sim2",
                                                  "--paths", "A"])
        # the first run fills the caches a second run finds
        subprocess.run([exe, *args], check=True, capture_output=True, env=first_run_env())
        commands = {"run": [exe, *args], "start": [sys.executable, "-c", "pass"]}
        times: dict[str, list[float]] = {name: [] for name in commands}
        for _ in range(repeat):  # interleaved
            for name, cmd in commands.items():
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, capture_output=True)
                times[name].append(time.perf_counter() - t0)
        steps, heavy = run_steps(out, repeat)
    wall = statistics.median(times["run"])
    readme.append(f"- a first `flexarm run --scenario sim1 --path A` after the install takes {cold_run:.2f} s of wall "
                  f"time and {cold_run_mb:.0f} MB at most; a second one {wall:.2f} s, interpreter start included")
    rows = {"interpreter start and exit (`python -c pass`)": statistics.median(times["start"]), **steps}
    return ["## Command line", "",
            f"- first `flexarm run --scenario sim1 --path A --out r.nc` after the install (a fresh process, "
            f"flexarm's modules compiled from source): **{cold_run:.2f} s** wall, peak memory "
            f"**{cold_run_mb:.0f} MB** (targets <= 10 s and <= 500 MB; the kernels are compiled at install, "
            "nothing at run time)",
            f"- first `flexarm score --estimators rts-fit --scenarios sim2 --paths A` (one record: simulate, fit, "
            f"smoother, the fit's uncertainty) likewise: **{cold_score:.2f} s** wall, {cold_score_mb:.0f} MB "
            "(target: at most 15 s more than the first run)",
            f"- second `flexarm run --scenario sim1 --path A --out r.nc`, wall time including interpreter start "
            f"(median of {repeat}): **{wall:.2f} s** (target < 1.5 s)",
            f"- heavy packages in the process afterwards: {heavy.replace(',', ', ') or 'none'}", "",
            f"Where the time goes: the same steps timed one by one in a fresh process (medians of {repeat}):", "",
            "| step | wall time |", "|---|---|",
            *[f"| {name} | {seconds * 1e3:.0f} ms |" for name, seconds in rows.items()], ""]


def batch_speedup(runs: int, repeat: int) -> dict[str, object]:
    """`flexarm batch` of `runs` runs of sim2 on A, serial against local, as a user runs it.

    Wall times of the command (interpreter start and, for local, the worker pool included),
    serial and local interleaved `repeat` times, each into a new directory, after a first small
    batch (the caches a user's second batch finds), each pair followed by the same command with
    one run (the part no scheduler can spread over the cores); the load average
    before and after, the machine being shared; and, separately, the local pool's start-up:
    `map_runs` of two trivial items with two processes (the pool forked, one item sent to the
    worker and back, the pool shut down).
    """
    from flexarm.schedulers import map_runs

    exe = shutil.which("flexarm") or str(Path(sys.executable).with_name("flexarm"))
    times: dict[str, list[float]] = {"serial": [], "local": []}
    load = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory() as tmp:
        # a first, small batch fills the cache a second finds (Python's bytecode of the modules
        # only a batch imports), as in section_command_line
        subprocess.run([exe, "batch", "--scenario", "sim2", "--path", "A", "--runs", "2", "--out",
                        os.path.join(tmp, "first"), "--scheduler", "serial"], check=True, capture_output=True,
                       env=first_run_env())
        start = []  # the command with one run: what no scheduler can share among cores
        for i in range(repeat):
            for sched in times:
                cmd = [exe, "batch", "--scenario", "sim2", "--path", "A", "--runs", str(runs), "--seed", "1",
                       "--out", os.path.join(tmp, f"{sched}{i}"), "--scheduler", sched]
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, capture_output=True)
                times[sched].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            subprocess.run([exe, "batch", "--scenario", "sim2", "--path", "A", "--runs", "1", "--seed", "1", "--out",
                            os.path.join(tmp, f"one{i}"), "--scheduler", "serial"], check=True, capture_output=True)
            start.append(time.perf_counter() - t0)
        digests = {open(os.path.join(tmp, f"{s}{i}", "summary.csv"), "rb").read()
                   for s in times for i in range(repeat)}
        dask_time, dask_startup, dask_summary = _batch_on_dask(exe, runs, tmp)
        digests.add(dask_summary)
    load.append(os.getloadavg()[0])
    startup = []
    for _ in range(5):
        t0 = time.perf_counter()
        list(map_runs(abs, [0, 1], scheduler="local", workers=2))
        startup.append(time.perf_counter() - t0)
    return {"times": times, "load": load, "identical": len(digests) == 1, "startup": min(startup), "start": min(start),
            "ratios": [a / b for a, b in zip(times["serial"], times["local"])],
            "dask": dask_time, "dask_startup": dask_startup}


def _batch_on_dask(exe: str, runs: int, tmp: str) -> tuple[float, float, bytes]:
    """The same batch on a Dask ``LocalCluster`` (one worker process per core, one thread each)
    given by its address, as a user with a cluster runs it: the command's wall time, the
    cluster's start-up (not in the command's time) and the summary's bytes.

    This is what the default ``local`` scheduler would cost if it were a Dask cluster: the
    comparison behind the choice of a forked process pool for it.
    """
    from distributed import LocalCluster

    t0 = time.perf_counter()
    with LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1, processes=True,
                      dashboard_address=None, host="127.0.0.1") as cluster:
        startup = time.perf_counter() - t0
        out = os.path.join(tmp, "dask")
        cmd = [exe, "batch", "--scenario", "sim2", "--path", "A", "--runs", str(runs), "--seed", "1",
               "--out", out, "--scheduler", cluster.scheduler_address]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        seconds = time.perf_counter() - t0
    return seconds, startup, open(os.path.join(out, "summary.csv"), "rb").read()


def test_suite() -> tuple[float, str]:
    """Wall time [s] and pytest's closing line of the README's test command, ``python -m pytest``."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
                          cwd=ROOT.parent, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    closing = lines[-1].strip("= ") if lines else f"exit status {proc.returncode}"
    return seconds, closing


def update_readme(lines: list[str]) -> None:
    """Replace the README's benchmark block with ``lines``."""
    text = README.read_text("utf-8")
    start, end = text.index(README_BEGIN), text.index(README_END)
    README.write_text(text[: start + len(README_BEGIN)] + "\n" + "\n".join(lines) + "\n" + text[end:], "utf-8")


def section_batch(runs: int, readme: list[str]) -> list[str]:
    """`flexarm batch`: serial against local, as a user runs it."""
    cores = os.cpu_count() or 1
    repeat = 5  # the machine is shared: a pair of commands of 2-3 s is often slowed by 10-50 %
    b = batch_speedup(runs, repeat)
    ratio = min(b["times"]["serial"]) / min(b["times"]["local"])
    serial = min(b["times"]["serial"])
    amdahl = serial / (b["start"] + (serial - b["start"]) / cores)
    readme.append(f"- `flexarm batch` of {runs} runs of sim2 takes {min(b['times']['local']):.2f} s on the local "
                  f"scheduler, {ratio:.2f}x faster than serial, on {cores} cores")
    return [f"## Batch: `flexarm batch` of {runs} runs of sim2 on path A, serial against local", "",
            f"| scheduler | wall time of the command (min / median of {repeat}, interleaved) |", "|---|---|",
            *[f"| {name} | {min(t):.2f} / {statistics.median(t):.2f} s |" for name, t in b["times"].items()], "",
            f"- local / serial: **{ratio:.2f}x** faster (ratio of the minima; pairwise "
            f"{', '.join(f'{r:.2f}' for r in b['ratios'])}) on {cores} cores, interpreter start and worker start-up "
            "included (target >= 1.6x)",
            f"- start-up of the local pool (fork, one item to a worker and back, shut down): {b['startup'] * 1e3:.0f} ms",
            f"- what no scheduler shares among the cores: the same command with one run takes {b['start']:.2f} s "
            "(interpreter, imports, the study's checks, one run, "
            f"the summary); with the other {runs - 1} runs' {min(b['times']['serial']) - b['start']:.2f} s spread "
            f"perfectly over {cores} cores, Amdahl's bound is **{amdahl:.2f}x**",
            f"- for comparison, the same command on a Dask `LocalCluster` of {cores} worker processes given by its "
            f"address: {b['dask']:.2f} s ({min(b['times']['serial']) / b['dask']:.2f}x serial; once, after the pairs), "
            f"plus {b['dask_startup']:.2f} s to start the cluster; Dask serves clusters given by address, the "
            "default `local` scheduler is a process pool forked from the warmed command (docs/batch.md)",
            f"- summary.csv byte-identical across schedulers and repetitions: {b['identical']}",
            f"- load average (1 min) before / after: {b['load'][0]:.2f} / {b['load'][1]:.2f}", ""]


def section_test_suite(readme: list[str]) -> list[str]:
    seconds, closing = test_suite()
    readme.append(f"- the test suite, `python -m pytest`, takes {seconds:.0f} s ({closing})")
    return ["## Test suite", "", f"- `python -m pytest` (the README's test command): **{seconds:.0f} s** wall time "
            f"({closing})", ""]


#: Seeds of the estimator figures (the targets are means over seeds 0-4; settings were chosen
#: on seeds 0-9, the independent check uses others).
ESTIMATOR_SEEDS = range(5)
#: Model errors outside what the learners always fit (stiffness and friction): the issue's
#: example (damping and masses, the first stage of their score test) and the spring's and the
#: friction's shape (psi, mu_k, beta, alpha: the second stage, learners.SHAPE).
OUT_OF_FAMILY = {
    "sim1+d20m10": flexarm.effects.ModelError(d=0.2, m=0.1),
    "sim1+shape": flexarm.effects.ModelError(psi=0.2, mu_k=0.1, beta=0.2, alpha=-0.2),
}


#: The estimators of the README's table: the strongest baseline, the plain filter, the best
#: calibrating estimator and the best learning one.
README_ESTIMATORS = ("motor-deflection", "ekf", "rts-cal", "rts-fit")


def section_estimators(quick: bool, readme: list[str]) -> list[str]:
    """The estimators: every built-in on sim1-sim5 x A-D x seeds, the out-of-family model errors,
    the issue 12 targets against the strongest baseline (motor-deflection), and timings; its
    lines for the README's benchmark block go to ``readme``."""
    import dataclasses

    lines: list[str] = []

    def say(text: str = "") -> None:
        lines.append(text)

    from flexarm.estimators import ESTIMATORS, aggregate, format_table, run_filter, score, score_dataset, tcp_scores
    from flexarm.estimators.kalman import PLAIN, tcp_covariance

    seeds = range(2) if quick else ESTIMATOR_SEEDS
    seed_text = f"seeds {seeds[0]}-{seeds[-1]}"
    score(scenarios="sim1", paths="A", estimators="all")  # compile / load every filter
    t0 = time.perf_counter()
    score()  # the default estimators on the default scenarios, seed 0
    t_default = time.perf_counter() - t0
    rows = score(estimators="all", seeds=seeds)
    learners = ("ekf-fit", "rts-fit")
    oof_names = ("ekf", "ekf-cal", "rts-cal", *learners)
    oof = [row for case, err in OUT_OF_FAMILY.items() for p in "ABCD" for k in seeds
           for sc in [dataclasses.replace(flexarm.scenario("sim1", p, seed=k, model_error=err), name=case)]
           for row in score_dataset(oof_names, flexarm.simulate(sc), sc)]
    summary = aggregate(rows)
    mean = {(r["scenario"], r["path"], r["estimator"]): r for r in summary}
    paths_ = "ABCD"

    def best(scenario: str, p: str) -> tuple[str, float]:
        cands = [(r["rmse_mm"], r["estimator"]) for r in summary if r["scenario"] == scenario and r["path"] == p]
        v, name = min(cands)
        return name, v

    say(f"## Estimators: tcp error of every built-in on sim1-sim5 x A-D, {seed_text}")
    say()
    say(f"Scoring the default estimators ({', '.join(flexarm.estimators.DEFAULT_ESTIMATORS)}) on the 20 "
        f"default pairs, seed 0, took **{t_default:.1f} s**. The tables: mean +- standard deviation over "
        f"{len(seeds)} seeds of the tcp RMSE, and the largest error over them [um]; then the mean NEES "
        "(ideal 2) and the fraction of samples within the 95 % ellipse (ideal 0.95) of the estimators "
        "that report a covariance. Every ratio below is against `motor-deflection`, the strongest baseline "
        "(the motor angles plus the feed-forward's own damped deflection).")
    say()
    say("```")
    say(format_table(rows))
    say("```")
    say()
    say(f"Mean over paths A-D and {seed_text} of the tcp RMSE [um] (and of the mean NEES):")
    say()
    scen_names = list(dict.fromkeys(r["scenario"] for r in summary))

    def scenario_table(names: Sequence[str], with_nees: bool) -> list[str]:
        """The mean over paths of each estimator's tcp RMSE [um] (and mean NEES) per scenario."""
        table = ["| estimator | " + " | ".join(scen_names) + " |", "|---|" + "---|" * len(scen_names)]
        for n in names:
            cells = []
            for scen in scen_names:
                rs = [mean[(scen, p, n)] for p in paths_]
                cell = f"{np.mean([r['rmse_mm'] for r in rs]) * 1e3:.3g}"
                if with_nees and rs[0]["nees"] is not None:
                    cell += f" ({np.mean([r['nees'] for r in rs]):.3g})"
                cells.append(cell)
            table.append(f"| `{n}` | " + " | ".join(cells) + " |")
        return table

    lines.extend(scenario_table(ESTIMATORS, with_nees=True))
    say()
    say("### Targets (issue 12), means over " + seed_text)
    say()
    say("| target | path A | path B | path C | path D | reached |")
    say("|---|---|---|---|---|---|")
    ratios = {p: best("sim1", p)[1] / mean[("sim1", p, "motor-deflection")]["rmse_mm"] for p in paths_}
    say("| sim1: best / motor-deflection <= 0.15 | " + " | ".join(
        f"{ratios[p]:.3f} ({best('sim1', p)[0]})" for p in paths_) + f" | {'yes' if max(ratios.values()) <= 0.15 else 'no'} |")
    for scen in ("sim3", "sim4", "sim5"):
        r = {p: best(scen, p)[1] / best("sim1", p)[1] for p in paths_}
        what = f"{scen}: best / sim1's best <= 1.5" + (" (not an issue-12 target: the drift walk)" if scen == "sim5" else "")
        say(f"| {what} | " + " | ".join(
            f"{r[p]:.2f} ({best(scen, p)[0]})" for p in paths_) + f" | {'yes' if max(r.values()) <= 1.5 else 'no'} |")
    b2 = {p: best("sim2", p)[1] for p in paths_}
    say("| sim2: best <= 0.02 mm | " + " | ".join(f"{b2[p]:.5f} mm ({best('sim2', p)[0]})" for p in paths_)
        + f" | {'yes' if max(b2.values()) <= 0.02 else 'no'} |")
    cov_names = [n for n in ESTIMATORS if mean[("sim1", "A", n)]["nees"] is not None]
    nees_missed = []
    for n in cov_names:
        v = {p: mean[("sim1", p, n)]["nees"] for p in paths_}
        overall = float(np.mean(list(v.values())))
        outside = [p for p in paths_ if not 1.0 <= v[p] <= 4.0]
        verdict = ("no" if outside else "yes") + f" (mean over paths {overall:.2f}" + (
            f"; outside on {', '.join(outside)})" if outside else ")")
        nees_missed += [n] if outside else []
        say(f"| sim1: `{n}` mean NEES in [1, 4] on every path | " + " | ".join(f"{v[p]:.2f}" for p in paths_) + f" | {verdict} |")
    say()
    if nees_missed:
        say(f"Where the sim1 NEES of {', '.join(f'`{n}`' for n in nees_missed)} is outside [1, 4] on a path: "
            "below 1 the covariance is pessimistic, above 4 overconfident; docs/estimators.md (the filters' "
            "model, the learners' covariance) says what each covariance is made of.")
        say()
    oof_summary = {(r["scenario"], r["path"], r["estimator"]): r for r in aggregate(oof)}
    say("### Model errors outside the family the learners always fit (sim1's sensors, the controller's model wrong)")
    say()
    say("`sim1+d20m10`: +20 % gear damping and +10 % link masses (the issue's example). `sim1+shape`: +20 % psi, "
        "+10 % mu_k, +20 % beta, -20 % alpha (the spring's and the friction's shape). The learners always fit "
        "stiffness and friction; their score test, in two stages, adds damping and masses, then the shape, where "
        f"the innovations the fit leaves ask for them. tcp RMSE [um], mean over {seed_text}, and mean NEES:")
    say()
    say("| case | path | " + " | ".join(oof_names) + " |")
    say("|---|---|" + "---|" * len(oof_names))
    for case in OUT_OF_FAMILY:
        for p in paths_:
            cells = []
            for n in oof_names:
                r = oof_summary[(case, p, n)]
                cells.append(f"{r['rmse_mm'] * 1e3:.3g}" + (f" (NEES {r['nees']:.3g})" if r["nees"] is not None else ""))
            say(f"| {case} | {p} | " + " | ".join(cells) + " |")
    say()
    oof_missed = False
    for case in OUT_OF_FAMILY:
        for n in learners:
            worse = [p for p in paths_ if oof_summary[(case, p, n)]["rmse_mm"] > oof_summary[(case, p, "ekf")]["rmse_mm"]]
            nees = np.mean([oof_summary[(case, p, n)]["nees"] for p in paths_])
            oof_missed |= nees > 10
            say(f"- {case}, `{n}`: no worse than `ekf` on {4 - len(worse)} of 4 paths; mean NEES {nees:.3g} "
                f"(target <= 10: {'reached' if nees <= 10 else 'not reached'})")
    say()
    if oof_missed:
        say("Where the NEES target of a model error is not reached, the score test did not ask for the factors "
            "that explain it; a model error outside every group of `learners.GROUPS` is not learnt, and scaling "
            "the covariance by the innovations' mean square or long-run variance would not make it honest "
            "(docs/estimators.md, the learners' limits).")
        say()
    # the plain filter's own covariance, which its estimate does not report
    q = []
    for p in paths_:
        for k in seeds:
            sc = flexarm.scenario("sim1", p, seed=k)
            ds = flexarm.simulate(sc)
            inp = flexarm.estimators.estimator_input(ds, sc)
            res = run_filter(inp, PLAIN, covariance=True)
            est = flexarm.estimators.Estimate(P=kinematics.forward(res.x[:, :2], inp.model),
                                              P_cov=tcp_covariance(res.x[:, :2], res.P[:, :2, :2], inp.model))
            q.append(tcp_scores(est, ds["P"].values)["nees"])
    say(f"The plain `ekf`'s own covariance, which its estimate does not report: mean NEES on sim1 "
        f"{np.mean(q):.3g} (range {min(q):.3g}-{max(q):.3g} over paths and seeds): it takes the resolver "
        "ripple for white noise, so it is overconfident; the calibrating filters model the ripple.")
    say()
    # one record, one learner: wall time on this machine's cores
    times = {}
    for p in paths_:
        sc = flexarm.scenario("sim2", p, seed=0)
        ds = flexarm.simulate(sc)
        # a new input each time: the learners keep the last fit of the same input
        times[p] = best_of({p: lambda: ESTIMATORS["rts-fit"](flexarm.estimators.estimator_input(ds, sc))},
                           1 if quick else 2)[p]
    say(f"`rts-fit` (its input, the fit, the smoother and its sensitivities) on one sim2 record, wall time on "
        f"{os.cpu_count()} cores (min of {1 if quick else 2}): " + ", ".join(f"{p} {t:.1f} s" for p, t in times.items())
        + f" (target <= 10 s: {'reached' if max(times.values()) <= 10 else 'not reached'}).")
    say()
    readme += [f"- `flexarm score` of the default estimators on the 20 default scenario-path pairs takes {t_default:.1f} s; "
               "on sim1 the best estimator's tcp RMSE is " + ", ".join(f"{p} {ratios[p]:.3f}" for p in paths_)
               + " of motor-deflection's (path, ratio; mean over " + seed_text + ")",
               f"- the learner `rts-fit` scores one sim2 record in {min(times.values()):.1f}-{max(times.values()):.1f} s "
               "(fit, smoother and the fit's uncertainty)",
               f"- the mean tcp RMSE [um] over paths A-D and {seed_text} of the strongest baseline, the plain filter, "
               "the calibrating smoother and the learning one:",
               "", *(f"  {row}" for row in scenario_table(README_ESTIMATORS, with_nees=False)), ""]
    return lines


def section_controllers(rep: int, readme: list[str]) -> list[str]:
    """A Python controller in the loop against the compiled default (sim1, path A).

    Interleaved repetitions, minimum of each: the compiled closed loop (``simulate(sc)``), the
    built-in PID in Python through the controller interface (``controllers.Pid``), a controller
    that returns the feed-forward alone (the interface's own cost, without the PID's
    arithmetic), and ``Simulator`` stepped from a Python loop with the PID. The per-sample
    overhead is the difference to the compiled run over the number of samples.
    """

    class FeedForwardOnly:
        def reset(self, ctx):  # noqa: ANN001, ANN202
            self.tau = ctx.tau_ffw

        def step(self, k, obs):  # noqa: ANN001, ANN202
            return self.tau[k]

    def stepping() -> None:
        sim = flexarm.Simulator(sc)
        pid = Pid()
        pid.reset(sim.context)
        obs = sim.reset()
        while not sim.done:
            obs = sim.step(pid.step(sim.k, obs))

    sc = flexarm.scenario("sim1", "A")
    n = flexarm.Simulator(sc).n
    default, through = "compiled default, `simulate(sc)`", "`controllers.Pid` through the interface, `simulate(sc, controller=Pid())`"
    best = best_of({
        default: lambda: flexarm.simulate(sc),
        through: lambda: flexarm.simulate(sc, controller=Pid()),
        "feed-forward only controller (the interface alone)": lambda: flexarm.simulate(sc, controller=FeedForwardOnly()),
        "`Simulator.step` from a Python loop, fed by `Pid`": stepping,
    }, rep)
    base = best[default]
    ratio, overhead = best[through] / base, (best[through] - base) / n * 1e6
    load = os.getloadavg()[0]
    readme.append(f"- the built-in PID in Python through the controller interface, `simulate(sim1, A, controller=Pid())`, "
                  f"takes {ratio:.2f}x the compiled default ({overhead:.2f} us per sample)")
    return [f"## Controllers in the loop: sim1 on path A ({n} samples), minimum of {rep} interleaved repetitions", "",
            "The plant is compiled: one resumption of `flexarm._kernel.plant` per sample (the held torques over the "
            "sample, its RK4 interval, the next sample's motor angles and accelerometer); the controller's `step`, the "
            "check of its torques and the observation it gets are the Python per sample.", "",
            "| what | time (min) | / compiled | overhead per sample |", "|---|---|---|---|",
            *[f"| {name} | {t * 1e3:.1f} ms | {t / base:.2f}x | {(t - base) / n * 1e6:.2f} us |" for name, t in best.items()],
            "", f"- `controllers.Pid` through the interface / compiled default: **{ratio:.2f}x** (target <= 4x), "
            f"{overhead:.2f} us per sample", f"- load average (1 min) after: {load:.2f}", ""]


#: ILC benchmark: seeds (tuning was done on seeds 0-9 only), paths, iterations.
ILC_SEEDS = tuple(range(10))
ILC_PATHS = ("A", "B", "C", "D")
ILC_ITERATIONS = 10


def section_ilc(readme: list[str], seeds: tuple[int, ...] = ILC_SEEDS) -> list[str]:
    """True tcp RMS error reduction of 10 ILC iterations on sim1 and sim2, spread over seeds.

    Cases: the default law learnt from the EKF (the target: >= 3x on sim1, never diverging);
    the P-type baseline through the gear alone at its best cutoff; sim2 with the EKF (its model
    is the wrong one) and, for comparison, learnt from the true tcp.
    """
    from flexarm.learning import LearningLaw, ilc

    cases = (
        ("sim1", "ekf", LearningLaw(), "default law, learnt from the EKF"),
        ("sim1", "ekf", LearningLaw(inverse="gear", cutoff=10.0), "baseline: P-type through the gear, cutoff 10 Hz"),
        ("sim2", "ekf", LearningLaw(), "default law, learnt from the EKF (wrong model)"),
        ("sim2", "truth", LearningLaw(), "default law, learnt from the true tcp (truth: a comparison only)"),
    )
    lines: list[str] = []

    def say(text: str = "") -> None:
        lines.append(text)

    target: list[float] = []  # sim1, default law from the EKF: reductions over paths and seeds
    say(f"## Iterative learning control: {ILC_ITERATIONS} iterations, seeds {seeds[0]}-{seeds[-1]}")
    say()
    say("Per case and path, over the seeds: the true tcp RMS error of iteration 0 (no correction) and "
        f"of iteration {ILC_ITERATIONS} [um], the reduction (first / last: min, median, max), the worst "
        "iteration against iteration 0 (max over iterations >= 1 of RMS_j / RMS_0: below 1 = never worse "
        "than no learning) and the last against the best iteration (RMS_10 / min_j RMS_j: 1 = still "
        "improving at the end).")
    say()
    say("| scenario | learnt from | path | RMS_0 [um] (median) | RMS_10 [um] (median) | reduction min / median / max | worst RMS_j / RMS_0 | RMS_10 / best |")
    say("|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for name, est, law, what in cases:
        for p in ILC_PATHS:
            first, last, red, worst, late = [], [], [], [], []
            for seed in seeds:
                res = ilc(flexarm.scenario(name, p, seed=seed), iterations=ILC_ITERATIONS, estimator=est, law=law)
                rms = np.array([r["true_rms_mm"] for r in res.rows()]) * 1e3
                first.append(rms[0])
                last.append(rms[-1])
                red.append(rms[0] / rms[-1])
                worst.append(rms[1:].max() / rms[0])
                late.append(rms[-1] / rms.min())
            if (name, est, law) == cases[0][:3]:
                target += red
            say(f"| {name} | {what} | {p} | {np.median(first):.1f} | {np.median(last):.2f} | "
                f"{min(red):.2f} / {np.median(red):.2f} / {max(red):.2f} | {max(worst):.2f} | {max(late):.2f} |")
    say()
    say(f"({len(cases) * len(ILC_PATHS) * len(seeds)} ILC runs of {ILC_ITERATIONS + 1} simulations in "
        f"{time.perf_counter() - t0:.0f} s.)")
    say()
    readme.append(f"- {ILC_ITERATIONS} iterations of ILC learnt from the EKF lower the true tcp RMS error on sim1 "
                  f"{min(target):.2f} to {max(target):.2f} times (paths {ILC_PATHS[0]}-{ILC_PATHS[-1]}, seeds "
                  f"{seeds[0]}-{seeds[-1]}; target >= 3)")
    return lines


#: glibc's mallopt parameters and the values the timing sections run with: freed heap memory
#: is kept in the process instead of handed back to the kernel. With glibc's defaults, a warm
#: simulate in a process holding three other prepared runs faulted ~470 pages back in per call
#: (8.52 against 7.32 ms with nothing else alive; with these settings 7.39 ms, 13 faults;
#: 2026-12-22), so a section's timings depended on what the sections before it left alive.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_KEEP_FREED = {_M_TRIM_THRESHOLD: 256 * 2**20, _M_MMAP_THRESHOLD: 32 * 2**20}  # 32 MiB: glibc's largest


def keep_freed_memory() -> bool:
    """Turn glibc's heap trimming off in this process (:data:`_KEEP_FREED`); False where not glibc."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    return all(libc.mallopt(param, value) == 1 for param, value in _KEEP_FREED.items())


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba  # the minimal loop's (benchmarks/minimal_loop.py)

    return (f"{os.cpu_count()} cores ({cpu}), {platform.system()} {platform.machine()}, "
            f"Python {platform.python_version()}, NumPy {np.__version__}, numba {numba.__version__} (the minimal "
            f"loop), flexarm {flexarm.__version__}")


#: The sections in their order in RESULTS.md: the name of ``--sections`` and the heading's start.
SECTIONS = {
    "closed-loop": "## Closed loop",
    "simulate": "## Where a warm",
    "preparation": "## Preparation",
    "length": "## Cost against length",
    "command-line": "## Command line",
    "accuracy": "## Accuracy of the integration",
    "batch": "## Batch",
    "estimators": "## Estimators",
    "controllers": "## Controllers",
    "ilc": "## Iterative learning control",
    "tests": "## Test suite",
}
#: How a section keeps the README lines it wrote, so that a later run that does not measure it
#: can put them back (an HTML comment: invisible on the rendered page).
README_TAG = "<!-- README: "


def previous_sections() -> dict[str, list[str]]:
    """The sections of the current RESULTS.md by name (as written, README comments included)."""
    if not RESULTS.exists():
        return {}
    found: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in RESULTS.read_text("utf-8").splitlines():
        if line.startswith("## "):
            name = next((n for n, head in SECTIONS.items() if line.startswith(head)), None)
            current = found.setdefault(name, []) if name is not None else None
        if current is not None:
            current.append(line)
    return found


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="fewer cases and repetitions; no DOP853, batch, ILC or test suite")
    ap.add_argument("--batch-runs", type=int, default=200, help="runs of the batch benchmark")
    ap.add_argument("--no-tests", action="store_true", help="do not time the test suite (always skipped with --quick)")
    ap.add_argument("--sections", type=lambda v: v.split(","), default=list(SECTIONS),
                    help="comma-separated sections to measure (default all: " + ",".join(SECTIONS) + "); the "
                         "others are kept as the current RESULTS.md has them, with their own date and load")
    ap.add_argument("--only", choices=("controllers", "ilc"),
                    help="run one section and print it with its README lines (RESULTS.md is not written)")
    args = ap.parse_args()
    if unknown := set(args.sections) - set(SECTIONS):
        ap.error(f"unknown sections {sorted(unknown)}; known: {', '.join(SECTIONS)}")
    rep = 5 if args.quick else 20
    if args.only is not None:
        readme: list[str] = []
        only = {"controllers": lambda: section_controllers(rep, readme), "ilc": lambda: section_ilc(readme)}
        print("\n".join(only[args.only]() + ["README:"] + readme), flush=True)
        return
    flexarm.simulate(flexarm.scenario("sim1", "A"))  # compile / load the cache
    kept = keep_freed_memory()
    command = f"python benchmarks/run.py{' --quick' if args.quick else ''}"
    lines = ["# flexarm benchmarks", "", f"Machine: {machine()}.",
             f"Last run: {time.strftime('%Y-%m-%d %H:%M')}, `{command}`. Each section says when it was measured "
             "and the machine's load then (the machine is shared).",
             "",
             ("The timings in this process run with glibc's heap trimming off (`mallopt`, benchmarks/run.py "
              "`keep_freed_memory`): with its defaults, a warm simulate in a process holding other large arrays "
              "hands freed memory back to the kernel and faults it in again on the next call (~470 page faults, "
              "16 % slower, measured with three other prepared runs alive), so a section's figures would depend on "
              "what the sections before it keep. A long study in one process of your own can do the same with "
              "`MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=268435456` in the environment (both: "
              "either alone turns off glibc's adaptive threshold, and large arrays are mapped afresh every time)." if kept else
              "glibc's heap trimming could not be turned off here: a section's timings may depend on what the "
              "sections before it keep alive."), ""]
    readme = [f"Measured by `{command}` on {time.strftime('%Y-%m-%d')}, {machine()}; the details, with the "
              "date and load of each, are in [benchmarks/RESULTS.md](benchmarks/RESULTS.md):", ""]
    print("\n".join(lines), flush=True)
    measure = {
        "closed-loop": lambda out: section_closed_loop(rep, args.quick, out),
        "simulate": lambda out: section_simulate(rep),
        "preparation": lambda out: section_preparation(rep),
        "length": section_length,
        "command-line": lambda out: section_command_line(3 if args.quick else 5, out),
        "accuracy": lambda out: section_accuracy(args.quick),
        "batch": None if args.quick else (lambda out: section_batch(args.batch_runs, out)),
        "estimators": lambda out: section_estimators(args.quick, out),
        "controllers": lambda out: section_controllers(rep, out),
        "ilc": None if args.quick else section_ilc,
        "tests": None if args.quick or args.no_tests else section_test_suite,
    }
    previous = previous_sections()
    for name in SECTIONS:
        if name in args.sections and measure[name] is not None:
            own: list[str] = []
            load = os.getloadavg()[0]
            part = measure[name](own)
            part[1:1] = ["", f"_Measured {time.strftime('%Y-%m-%d %H:%M')} by `{command}`; 1-minute load "
                             f"average {load:.2f} at the start._"]
            part += [f"{README_TAG}{line} -->" for line in own] + ([""] if own else [])
            print("\n".join(part), flush=True)
        elif name in previous:
            part = previous[name]
            print(f"(kept from the current RESULTS.md: {part[0]})", flush=True)
        else:
            continue
        lines += part
        readme += [line[len(README_TAG):-len(" -->")] for line in part if line.startswith(README_TAG)]
    RESULTS.write_text("\n".join(lines).rstrip("\n") + "\n")
    update_readme(readme)
    print(f"-> {RESULTS}, {README}")


if __name__ == "__main__":
    main()
