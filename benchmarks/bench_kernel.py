#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Cost of the Taylor-mode residual coefficients and Jacobians, as ratios to ``pin.rnea``.

    python benchmarks/bench_kernel.py [--quick]

Writes benchmarks/results/kernel.md. For ur5, solo12, go2 and talos and polynomial degree
N = 4 and 8 (orders K = N), measures from Python, each call including its Python glue:

* residual: ``TaylorKernel.residual`` (coefficients E[0..K]);
* exact Jacobian: ``TaylorKernel.residual_and_partials`` (E and the exact series Dq, Dv, Ma,
  which give every dE[k]/dX[j], dE[k]/dV[j] by the Toeplitz rule);
* exact dense: the same plus ``dense_sensitivities`` (the explicit (K+1, nv, N+1, nv) arrays);
* frozen Jacobian: ``TaylorKernel.frozen_partials`` (one ``pin.computeRNEADerivatives``);
* for context ``pin.computeRNEADerivatives`` alone;
* with foot-ground contact (solo12, go2): the same residual, exact and frozen calls
  on a model with four feet in contact (``model.contact``, every foot below the ground), plus
  for context the plain-Pinocchio ``contact_generalized_force`` alone.

Baseline: ``pin.rnea`` from Python on the same robot, measured in the same run, interleaved with
the other measurements. Times are process CPU times (``time.process_time``), the best of several
repeats, so other load on the machine inflates them as little as possible.
Targets: solo12 residual at N = 8 <= 20x pin.rnea, exact Jacobian <= 200x.
"""

import argparse
import datetime
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np
import pinocchio as pin

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.model import RobotModel, TaylorKernel, dense_sensitivities  # noqa: E402
from dynamic_predictor.model.contact import (  # noqa: E402
    ContactModel,
    ContactParameters,
    ContactPoint,
    contact_generalized_force,
    contact_point_states,
)

ROBOTS = ["ur5", "solo12", "go2", "talos"]
DEGREES = [4, 8]
TARGETS = {"residual": 20.0, "exact": 200.0}  # solo12, N = 8
CONTACT_FEET = {"solo12": ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"),
                "go2": ("FL_foot", "FR_foot", "RL_foot", "RR_foot")}
CONTACT_DEPTH = 1e-3  # m: the ground plane this far above the highest foot (all in contact)


def contact_model(name, q, v):
    """``name`` with its four feet in contact at state (q, v) (the law's default parameters)."""
    model = RobotModel.from_config(name)
    points = tuple(ContactPoint(f) for f in CONTACT_FEET[name])
    model.set_contact(ContactModel(points=points))
    p, _ = contact_point_states(model, q, v)
    model.set_contact(ContactModel(points=points, params=ContactParameters(),
                                   height=float(np.max(p[:, 2]) + CONTACT_DEPTH)))
    return model


def per_call(fn, number, timer=time.process_time):
    """CPU seconds per call of ``fn`` averaged over ``number`` calls."""
    t0 = timer()
    for _ in range(number):
        fn()
    return (timer() - t0) / number


def measure(name, repeats, budget):
    """Best-of-``repeats`` per-call times (microseconds) for one robot."""
    model = RobotModel.from_config(name)
    kern = TaylorKernel(model)
    pm = model.pin_model
    data = pm.createData()
    rng = np.random.default_rng(0)
    q, v, a = model.random_state(rng)
    cases = {"rnea": lambda: pin.rnea(pm, data, q, v, a),
             "rnea_derivatives": lambda: pin.computeRNEADerivatives(pm, data, q, v, a)}
    for N in DEGREES:
        X = np.zeros((N + 1, model.nv))
        X[1:] = 0.3 * rng.normal(size=(N, model.nv))
        V = 0.3 * rng.normal(size=(N + 1, model.nv))
        B = rng.normal(size=(N + 1, model.nv))

        def exact_dense(X=X, V=V, B=B, N=N):
            _, P = kern.residual_and_partials(q, X, V, B, order=N)
            return dense_sensitivities(P, N + 1, N + 1)

        cases[f"residual_N{N}"] = lambda X=X, V=V, B=B, N=N: kern.residual(q, X, V, B, order=N)
        cases[f"exact_N{N}"] = (lambda X=X, V=V, B=B, N=N:
                                kern.residual_and_partials(q, X, V, B, order=N))
        cases[f"exactdense_N{N}"] = exact_dense
    cases["frozen"] = lambda: kern.frozen_partials(q, V[0], V[1])
    if name in CONTACT_FEET:
        cmodel = contact_model(name, q, v)
        ckern = TaylorKernel(cmodel)
        for N in DEGREES:
            X = np.zeros((N + 1, model.nv))
            X[1:] = 0.3 * rng.normal(size=(N, model.nv))
            V = 0.3 * rng.normal(size=(N + 1, model.nv))
            V[0] = v
            cases[f"c_residual_N{N}"] = (lambda X=X, V=V, N=N:
                                         ckern.residual(q, X, V, order=N))
            cases[f"c_exact_N{N}"] = (lambda X=X, V=V, N=N:
                                      ckern.residual_and_partials(q, X, V, order=N))
        cases["c_frozen"] = lambda: ckern.frozen_partials(q, v, a, pinocchio_state=True)
        cases["c_pinocchio"] = lambda: contact_generalized_force(cmodel, q, v)
    # calls per measurement so that one measurement takes about `budget` seconds
    number = {}
    for key, fn in cases.items():
        fn()
        t = per_call(fn, 5)
        number[key] = max(5, int(budget / max(t, 1e-7)))
    best = {key: np.inf for key in cases}
    for _ in range(repeats):
        for key, fn in cases.items():  # interleaved: the baseline sees the same conditions
            best[key] = min(best[key], per_call(fn, number[key]))
    return model, {key: 1e6 * t for key, t in best.items()}


def git_commit():
    """Short commit of the measured code (or 'unknown')."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (noisier)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "kernel.md"))
    args = ap.parse_args()
    repeats, budget = (3, 0.02) if args.quick else (9, 0.05)
    rows = []
    results = {}
    for name in ROBOTS:
        model, t = measure(name, repeats, budget)
        results[name] = t
        base = t["rnea"]
        for N in DEGREES:
            rows.append((name, model.nv, N, base, t[f"residual_N{N}"] / base,
                         t[f"exact_N{N}"] / base, t[f"exactdense_N{N}"] / base,
                         t["frozen"] / base, t["rnea_derivatives"] / base,
                         t[f"residual_N{N}"], t[f"exact_N{N}"]))
        print(f"{name}: " + ", ".join(f"{k} {v:.1f} us" for k, v in t.items()), flush=True)

    crows = []
    for name in ROBOTS:
        t = results[name]
        if "c_frozen" not in t:
            continue
        base = t["rnea"]
        for N in DEGREES:
            crows.append((name, N, base, t[f"c_residual_N{N}"] / base, t[f"c_exact_N{N}"] / base,
                          t["c_frozen"] / base, t["c_pinocchio"] / base,
                          t[f"c_residual_N{N}"] / t[f"residual_N{N}"],
                          t[f"c_exact_N{N}"] / t[f"exact_N{N}"], t[f"c_residual_N{N}"],
                          t[f"c_exact_N{N}"]))

    solo = results["solo12"]
    r_res = solo["residual_N8"] / solo["rnea"]
    r_jac = solo["exact_N8"] / solo["rnea"]
    lines = [
        "# Taylor-mode dynamics kernel: cost relative to `pin.rnea`",
        "",
        f"Generated by `python benchmarks/bench_kernel.py` on {datetime.date.today()} "
        f"(commit {git_commit()}), {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}, Pinocchio {pin.__version__}.",
        "",
        "Every entry is a ratio to `pin.rnea` called from Python on the same robot in the same "
        "run (interleaved measurements, best of repeats, process CPU time). All calls are "
        "from Python and include their glue. Orders K = N.",
        "",
        "| robot | nv | N | pin.rnea [us] | residual | exact Jacobian | exact, dense | "
        "frozen Jacobian | computeRNEADerivatives | residual [us] | exact [us] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.2f} | {r[4]:.1f}x | {r[5]:.1f}x | "
                     f"{r[6]:.1f}x | {r[7]:.1f}x | {r[8]:.1f}x | {r[9]:.1f} | {r[10]:.1f} |")
    lines += [
        "",
        "Columns: *residual* = `TaylorKernel.residual` (E[0..K]); *exact Jacobian* = "
        "`residual_and_partials` (E plus the exact Taylor series of dE/dx, dE/dv, dE/da, from "
        "which dE[k]/dX[j] = Dq[k-j] and dE[k]/dV[j] = Dv[k-j] + j Ma[k-j+1]); *exact, dense* "
        "additionally assembles those blocks with `dense_sensitivities`; *frozen Jacobian* = "
        "`frozen_partials` (one `pin.computeRNEADerivatives` plus chart terms, leading blocks "
        "only).",
        "",
        f"Targets, solo12 at N = 8: residual {r_res:.1f}x "
        f"(target <= {TARGETS['residual']:.0f}x: "
        f"{'met' if r_res <= TARGETS['residual'] else 'NOT met'}), exact Jacobian "
        f"{r_jac:.1f}x (target <= {TARGETS['exact']:.0f}x: "
        f"{'met' if r_jac <= TARGETS['exact'] else 'NOT met'}).",
        "",
        "## With foot-ground contact (four feet in contact)",
        "",
        "The same calls on a model with `model.contact` set (four feet, the law's default "
        "parameters, the ground 1 mm above the highest foot so every foot is in contact). "
        "Ratios to `pin.rnea` (same run); *vs no contact* = time with contact / time of the "
        "same call without contact; *contact_generalized_force* = the plain-Pinocchio "
        "reference of the contact term alone (Python).",
        "",
        "| robot | N | pin.rnea [us] | residual | exact Jacobian | frozen Jacobian | "
        "contact_generalized_force | residual vs no contact | exact vs no contact | "
        "residual [us] | exact [us] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in crows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]:.2f} | {r[3]:.1f}x | {r[4]:.1f}x | "
                     f"{r[5]:.1f}x | {r[6]:.1f}x | {r[7]:.2f} | {r[8]:.2f} | {r[9]:.1f} | "
                     f"{r[10]:.1f} |")
    lines.append("")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
