"""The CasADi NLP of the branch model: minimum bending energy with the tip held at the grasp point.

Energy 1/2 int (theta' - kappa_0)^2 (kappa_0: the rest shape's curvature; zero for the straight branch) as
1/2 (a - a_rest)^T Q (a - a_rest) on the basis' quadrature, tip position constraints int cos theta = x,
int sin theta = z, optionally a fixed tip angle. Built once per (plugin, fixed tip angle) and re-solved with
new parameters: the tip and the rest shape are parameters, so one NLP serves every tip and rest shape.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import casadi as ca

from branchbench.model.compiled_nlp import compiled_library, solver_from_library
from branchbench.model.shape_basis import ShapeBasis


def build_branch_nlp(
    basis: ShapeBasis, plugin: str, fixed_tip_angle: bool, cache_dir: Path | None = None
) -> ca.Function:
    """The CasADi solver of the normalised (L = 1) problem for ``plugin`` (``sqpmethod`` or ``ipopt``).

    Variables: the reduced coefficients a (m,) [rad]; parameters (3 + m,), below; equality constraints: the
    tip position (2) [and, with ``fixed_tip_angle``, the tip angle]. With ``cache_dir`` the ``sqpmethod``
    solver runs the NLP's functions compiled to C (:mod:`branchbench.model.compiled_nlp`: same results,
    ~3x faster), when a C compiler is at hand.
    """
    m = basis.n_coeffs
    a = ca.SX.sym("a", m)
    # Parameters: tip x, tip z [-], tip angle [rad] (used only when fixed), then the rest shape's reduced
    # coefficients a_rest (zero: the straight branch), so one NLP serves every rest shape.
    p = ca.SX.sym("p", 3 + m)
    theta = math.pi / 2 + ca.mtimes(ca.DM(basis.B_q), a)
    w = ca.DM(basis.wq)
    da = a - p[3:]
    f = 0.5 * ca.mtimes([da.T, ca.DM(basis.Q), da])  # 1/2 int (theta' - kappa_0)^2, kappa_0 = D a_rest
    g = [ca.dot(w, ca.cos(theta)) - p[0], ca.dot(w, ca.sin(theta)) - p[1]]
    if fixed_tip_angle:
        g.append(math.pi / 2 + ca.mtimes(ca.DM(basis.B_one), a) - p[2])
    gv = ca.vertcat(*g)
    nlp = {"x": a, "p": p, "f": f, "g": gv}
    opts: dict[str, Any]
    if plugin == "sqpmethod":
        opts = {
            "qpsol": "qrqp",
            "qpsol_options": {
                "print_iter": False,
                "print_header": False,
                "print_info": False,
                "error_on_fail": False,
            },
            # No convexification: CasADi 3.8's eigen-clip/reflect stop after one step here, and the
            # exact indefinite Hessian converges in 4-9 iterations from the starts below.
            "max_iter": 15,
            "tol_pr": 1e-10,
            "tol_du": 1e-9,
            "print_time": False,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "error_on_fail": False,
        }
    else:
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-10,
            "ipopt.max_iter": 80,  # failures here are near-singular (fully stretched) tips
            "print_time": False,
            "error_on_fail": False,
        }
    name = f"branch_{plugin}_{int(fixed_tip_angle)}"
    solver = ca.nlpsol(name, plugin, nlp, opts)
    if plugin == "sqpmethod" and cache_dir is not None:
        lib = compiled_library(solver, cache_dir)
        fast = solver_from_library(name, plugin, lib, opts) if lib is not None else None
        return fast if fast is not None else solver
    return solver
