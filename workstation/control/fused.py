"""The compiled path of ``Controller.step``: one controller's constants and buffers for ``control.kernel``.

``FusedStep`` packs what the kernel needs (the entry, the limits, the tool and snake model, the
weights) into flat arrays once, keeps the QP's arrays as views of one buffer the kernel fills in
place (piqp takes them without a copy: contiguous, Fortran order), and runs one period: the
kernel's ``build``, piqp, the kernel's ``accept``. Nothing is allocated per period but the
result's one array (``q_next``, ``dq`` and ``tip_m`` are views of it).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from workstation.control.constraints import rcm, shaft_range, tip_speed

# Imported by ``Controller.__init__`` (never before controller.py has loaded).
from workstation.control.controller import Controller, StepResult
from workstation.control.qp import SCALE, QpStatus
from workstation.core import FloatArray
from workstation.kinematics import ur5

#: What ``kernel.build`` implements, in this order: a controller with other rows, boxes or tasks
#: (say a new constraint in ``Controller.__init__``) is not fused (``supports``).
ROWS = ("RcmPolygon", "ShaftRange", "EntryCone", "TipSpeed")
BOXES = ("PositionLimits", "VelocityLimits", "SingularityMargins")
TASKS = ("TipTracking", "RcmCentering", "Posture")


class FusedStep:
    """The kernel's view of ``ctrl`` (its settings, tool, snake and standard tasks and constraints)."""

    @staticmethod
    def supports(ctrl: Controller) -> bool:
        """Whether the kernel computes exactly ``ctrl``'s QP: its rows, boxes and tasks by type and order."""

        def names(objs: list[Any]) -> tuple[str, ...]:
            return tuple(type(o).__name__ for o in objs)

        return (
            names(ctrl.row_constraints) == ROWS
            and names(ctrl.box_constraints) == BOXES
            and names(ctrl.tasks) == TASKS
            and type(ctrl.regularization).__name__ == "Regularization"
            and ctrl.settings.rcm_on_snake_m == 0.0
        )

    def __init__(self, ctrl: Controller, kernel: Any) -> None:
        self.kernel = k = kernel
        s = ctrl.settings
        robot = ctrl.model
        poly = ctrl.row_constraints[0]
        assert isinstance(poly, rcm.RcmPolygon)
        self.k = ctrl.n_rows
        par = np.zeros(k.N_PAR)
        pos, vel, sing = ctrl.box_constraints
        par[k.P_W : k.P_W + 7] = ctrl.regularization.weights(None)  # type: ignore[arg-type]
        par[k.P_QMIN : k.P_QMIN + 7] = pos.q_min  # type: ignore[attr-defined]
        par[k.P_QMAX : k.P_QMAX + 7] = pos.q_max  # type: ignore[attr-defined]
        par[k.P_QDMAX : k.P_QDMAX + 7] = vel.qd_max  # type: ignore[attr-defined]
        tool = robot.tool
        par[k.S_LA] = tool.actuation_len_m
        par[k.S_LB] = tool.flange_to_snakebase_m
        if tool.offset is not None:
            par[k.S_OFF : k.S_OFF + 3] = tool.offset
            par[k.S_HAS_OFF] = 1.0
        par[k.S_QMAX_SNAKE] = robot.snake.q_max_m
        par[k.S_APOTHEM] = poly.apothem_m
        par[k.S_RECOVER] = rcm.RECOVERY_PER_STEP * poly.eps_m
        par[k.S_PAIRED] = 1.0 if poly.sides % 2 == 0 else 0.0
        shaft = ctrl.row_constraints[1]
        par[k.S_SLO] = shaft.s_lo  # type: ignore[attr-defined]
        par[k.S_SHI] = shaft.s_hi  # type: ignore[attr-defined]
        par[k.S_BACK] = shaft_range.CREEP_BACK_M
        par[k.S_COS_CONE] = math.cos(ctrl.row_constraints[2].max_tilt_rad)  # type: ignore[attr-defined]
        par[k.S_VTIP] = s.tip_speed_max_m_s
        par[k.S_VFRAC] = 1.0 - tip_speed.LINEARIZATION_MARGIN
        par[k.S_SIDE] = tip_speed.SIDEWAYS
        par[k.S_SING] = sing.margin_rad  # type: ignore[attr-defined]
        par[k.S_WC] = s.rcm_centering_weight
        par[k.S_WP] = s.posture_weight
        par[k.S_QPREF] = s.cable_preferred_m
        par[k.S_SMID] = 0.5 * tool.shaft_len_m
        par[k.S_KPOST] = s.posture_gain_per_s
        par[k.S_VPOST] = s.posture_speed_max_m_s
        par[k.S_GUARD] = ctrl.rcm_guard_m
        par[k.S_SCALE] = SCALE
        snake = robot.snake
        self.cst = k.pack(
            par,
            np.asarray(poly.normals_basis, dtype=float),
            np.array((*ur5.D_M, *ur5.A_M)),
            np.array(snake.weights),
            np.array(snake.derivative_weights),
            np.array(snake.sines, dtype=float).reshape(-1, 3),
        )
        self.set_entry(ctrl.rcm_m, ctrl.entry_axis, ctrl.m_ref)
        self.scratch = np.zeros(k.SCRATCH)
        lay = k.layout(self.k)
        self.out = np.zeros(lay["end"].start)
        out = self.out
        # piqp's arrays: views of ``out`` (matrices in Fortran order, as piqp takes them without a copy).
        self.P = out[lay["P"]].reshape((7, 7), order="F")
        self.c = out[lay["c"]]
        self.G = out[lay["G"]].reshape((self.k, 7), order="F")
        self.h_l, self.h_u = out[lay["h_l"]], out[lay["h_u"]]
        self.x_l, self.x_u = out[lay["x_l"]], out[lay["x_u"]]
        self.info = out[lay["info"]]
        self.arrays = (self.P, self.c, self.G, self.h_l, self.h_u, self.x_l, self.x_u)
        self.qk = np.zeros(7)
        self.q0 = np.zeros(7)
        self.target = np.zeros(3)
        self.tip_start = np.zeros(3)
        self.relinearizations = s.relinearizations

    def set_entry(self, rcm_m: FloatArray, entry_axis: FloatArray, m_ref: FloatArray) -> None:
        k = self.kernel
        self.cst[k.P_R : k.P_R + 3] = rcm_m
        self.cst[k.P_N : k.P_N + 3] = entry_axis
        self.cst[k.P_M : k.P_M + 3] = m_ref

    def step(self, ctrl: Controller, q0: FloatArray, target: FloatArray, dt_s: float, t0: float) -> Any:
        """One period (``Controller.step``'s contract); ``t0`` the period's start (``perf_counter``)."""
        k = self.kernel
        build, accept, cst, scratch, out = k.build, k.accept, self.cst, self.scratch, self.out
        qk, tip_start = self.qk, self.tip_start
        dt_s = float(dt_s)
        solver = ctrl.solver
        tol = float(solver.feasibility_tol_m)
        q_in, t_in = q0, target
        result = np.empty(17)  # the step's q_next, dq and model tip (views of it are returned)
        solve_us = 0.0
        iters = 0
        last = self.relinearizations - 1
        for i in range(self.relinearizations):
            try:
                code = build(qk, q_in, tip_start, i == 0, t_in, dt_s, cst, scratch, out)
            except TypeError:  # not a contiguous, writeable float64 vector: through our own buffers
                q_in, t_in = self.q0, self.target
                q_in[:] = q0
                t_in[:] = target
                code = build(qk, q_in, tip_start, i == 0, t_in, dt_s, cst, scratch, out)
            if code != k.OK:
                if code == k.BAD_INPUT:
                    return ctrl.hold(q0, QpStatus.INVALID, "q must be 7 and the target 3 finite numbers", t0)
                msg = "non-finite Jacobian, target or row in the QP"
                return ctrl.hold(q0, QpStatus.INVALID, msg, t0, solve_us, iters)
            ts = time.perf_counter()
            status, x, n_it = solver.run(*self.arrays, out[-2] != 0.0)  # out[-2]: the box changed
            iters += n_it
            if status is not QpStatus.SOLVED:
                solve_us += (time.perf_counter() - ts) * 1e6
                return ctrl.hold(q0, status, f"piqp: {status.value}", t0, solve_us, iters)
            try:
                code = accept(x, qk, q_in, tip_start, i == last, dt_s, tol, cst, scratch, out, result)
            except TypeError:  # piqp handed back another array type than a float64 vector
                x = np.array(x, dtype=float)
                code = accept(x, qk, q_in, tip_start, i == last, dt_s, tol, cst, scratch, out, result)
            solve_us += (time.perf_counter() - ts) * 1e6
            if code != k.OK:
                if code == k.VIOLATED:
                    solver.reset()
                    msg = f"solution violates a row by {out[-1]:.3g}"
                    return ctrl.hold(q0, QpStatus.NUMERICS, msg, t0, solve_us, iters)
                msg = f"no step keeps the RCM within ε and the tip speed (RCM distance {out[-1] * 1e3:.4f} mm)"
                return ctrl.hold(q0, QpStatus.NUMERICS, msg, t0, solve_us, iters)
        return StepResult(
            q_next=result[:7],
            dq=result[7:14],
            status=QpStatus.SOLVED,
            message="",
            solve_us=solve_us,
            step_us=(time.perf_counter() - t0) * 1e6,
            iterations=iters,
            tip_m=result[14:],
        )
