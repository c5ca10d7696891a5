"""mink's and pink's differential-IK step of our UR5 + cable, for ``step_latency.py --peers``.

Both libraries get the same robot, built from ``workstation.kinematics.ur5``'s DH numbers: a
chain whose joint ``i`` turns about the z axis of DH frame ``i − 1`` (the child frame of each
link is ``Trans(a_i, 0, d_i) · Rot_x(α_i)`` in its parent's), the flange at DH frame 6, then the
cable as a prismatic joint along the tool axis at the snake base (flange + 0.39 m along z) and
the tip offset by the fitted snake's straight tip ``(p_x(0), 0, p_z(0))``: at cable 0 their tip
is our model's tip. Their step: a position task on the tip (orientation cost 0), their
configuration and velocity limits (ours: ±2π, the elbow ±π, the cable 0..9 mm; 1 rad/s and
10 mm/s), their QP through qpsolvers (daqp), then ``integrate_inplace`` (which runs their
forward kinematics for the next step, as our step's post-solve check does).
Needs the ``[bench]`` extra (mink, mujoco, pin-pink, pin).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from workstation.kinematics import RobotModel, ur5

#: Their Tikhonov damping on ``H``: our regularization ``W² = (1e-4)²`` per coordinate (their default 1e-12
#: leaves ``H`` of a position task on 7 joints numerically singular for daqp).
DAMPING = 1e-8
JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6", "cable")


def _limits(robot: RobotModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q_min, q_max, qd_max)`` of the 7 joints as our controller has them (SI)."""
    q_min = np.append(ur5.Q_MIN_RAD, 0.0)
    q_max = np.append(ur5.Q_MAX_RAD, robot.snake.q_max_m)
    qd_max = np.append(np.ones(6), 0.01)
    return q_min, q_max, qd_max


def _f(x: float) -> str:
    """A float as XML text, exactly (``repr`` of the Python float)."""
    return repr(float(x))


def tip_offset(robot: RobotModel) -> tuple[float, float, float]:
    """The fixed tip in the cable joint's frame: the fitted snake's tip at cable 0 [m]."""
    px, pz, _, _ = robot.snake.tip(0.0)
    return px, 0.0, pz


def mjcf(robot: RobotModel) -> str:
    """MJCF of the chain (module docstring). Every moving body gets a nominal inertia (MuJoCo needs one)."""
    q_min, q_max, _ = _limits(robot)
    inertial = '<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'
    open_tags: list[str] = []
    for i in range(6):
        if i == 0:
            pos, quat = "0 0 0", "1 0 0 0"
        else:
            al = ur5.ALPHA_RAD[i - 1]
            pos = f"{_f(ur5.A_M[i - 1])} 0 {_f(ur5.D_M[i - 1])}"
            quat = f"{_f(math.cos(al / 2))} {_f(math.sin(al / 2))} 0 0"
        open_tags.append(
            f'<body name="link{i + 1}" pos="{pos}" quat="{quat}">{inertial}'
            f'<joint name="{JOINTS[i]}" type="hinge" axis="0 0 1" limited="true" '
            f'range="{_f(q_min[i])} {_f(q_max[i])}"/>'
        )
    al = ur5.ALPHA_RAD[5]
    lb = robot.tool.flange_to_snakebase_m
    tx, ty, tz = tip_offset(robot)
    tool = (
        f'<body name="flange" pos="{_f(ur5.A_M[5])} 0 {_f(ur5.D_M[5])}" '
        f'quat="{_f(math.cos(al / 2))} {_f(math.sin(al / 2))} 0 0">'
        f'<body name="snake" pos="0 0 {_f(lb)}">{inertial}'
        f'<joint name="cable" type="slide" axis="0 0 1" limited="true" range="{_f(q_min[6])} {_f(q_max[6])}"/>'
        f'<site name="tip" pos="{_f(tx)} {_f(ty)} {_f(tz)}"/></body></body>'
    )
    body = "".join(open_tags) + tool + "</body>" * 6
    return f'<mujoco model="ur5_cable"><compiler angle="radian"/><worldbody>{body}</worldbody></mujoco>'


def urdf(robot: RobotModel) -> str:
    """URDF of the same chain (module docstring), velocity limits as ours."""
    q_min, q_max, qd_max = _limits(robot)
    inertial = (
        '<inertial><mass value="1"/><origin xyz="0 0 0"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
    )
    links = ["base", "link1", "link2", "link3", "link4", "link5", "link6", "flange", "snake", "tip"]
    parts = [f'<link name="{n}">{inertial}</link>' for n in links]
    for i in range(6):
        if i == 0:
            xyz, rpy = "0 0 0", "0 0 0"
        else:
            xyz, rpy = f"{_f(ur5.A_M[i - 1])} 0 {_f(ur5.D_M[i - 1])}", f"{_f(ur5.ALPHA_RAD[i - 1])} 0 0"
        parts.append(
            f'<joint name="{JOINTS[i]}" type="revolute"><parent link="{links[i]}"/><child link="{links[i + 1]}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/>'
            f'<limit lower="{_f(q_min[i])}" upper="{_f(q_max[i])}" velocity="{_f(qd_max[i])}" effort="100"/></joint>'
        )
    parts.append(
        f'<joint name="flange_fixed" type="fixed"><parent link="link6"/><child link="flange"/>'
        f'<origin xyz="{_f(ur5.A_M[5])} 0 {_f(ur5.D_M[5])}" rpy="{_f(ur5.ALPHA_RAD[5])} 0 0"/></joint>'
    )
    lb = robot.tool.flange_to_snakebase_m
    parts.append(
        f'<joint name="cable" type="prismatic"><parent link="flange"/><child link="snake"/>'
        f'<origin xyz="0 0 {_f(lb)}" rpy="0 0 0"/><axis xyz="0 0 1"/>'
        f'<limit lower="{_f(q_min[6])}" upper="{_f(q_max[6])}" velocity="{_f(qd_max[6])}" effort="100"/></joint>'
    )
    tx, ty, tz = tip_offset(robot)
    parts.append(
        f'<joint name="tip_fixed" type="fixed"><parent link="snake"/><child link="tip"/>'
        f'<origin xyz="{_f(tx)} {_f(ty)} {_f(tz)}" rpy="0 0 0"/></joint>'
    )
    return '<robot name="ur5_cable">' + "".join(parts) + "</robot>"


class MinkStep:
    """mink 1.x: ``FrameTask`` (position only) + ``ConfigurationLimit`` + ``VelocityLimit``, ``solve_ik``."""

    name = "mink"

    def __init__(self, robot: RobotModel, q0: np.ndarray, dt_s: float, solver: str = "daqp") -> None:
        import mink
        import mujoco

        self._mink = mink
        self.model = mujoco.MjModel.from_xml_string(mjcf(robot))
        self.configuration = mink.Configuration(self.model, np.asarray(q0, dtype=float).copy())
        self.task = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=0.0)
        _, _, qd_max = _limits(robot)
        self.limits = [
            mink.ConfigurationLimit(self.model),
            mink.VelocityLimit(self.model, dict(zip(JOINTS, qd_max.tolist(), strict=True))),
        ]
        self.dt_s = dt_s
        self.solver = solver
        self._site = self.model.site("tip").id

    @property
    def q(self) -> np.ndarray:
        return self.configuration.q.copy()

    def set_q(self, q: np.ndarray) -> None:
        self.configuration.update(np.asarray(q, dtype=float).copy())

    def tip(self) -> np.ndarray:
        return self.configuration.data.site_xpos[self._site].copy()

    def step(self, target_m: np.ndarray) -> None:
        """One period toward ``target_m`` [m]: set the target, solve, integrate (their FK runs there)."""
        mink = self._mink
        self.task.set_target(mink.SE3.from_translation(target_m))
        v = mink.solve_ik(
            self.configuration,
            [self.task],
            self.dt_s,
            self.solver,
            damping=DAMPING,
            limits=self.limits,
            safety_break=False,
        )
        self.configuration.integrate_inplace(v, self.dt_s)


class PinkStep:
    """pink 4.x (Pinocchio): ``FrameTask`` (position only) + ``ConfigurationLimit`` + ``VelocityLimit``."""

    name = "pink"

    def __init__(self, robot: RobotModel, q0: np.ndarray, dt_s: float, solver: str = "daqp") -> None:
        import pink
        import pinocchio as pin
        from pink.limits import ConfigurationLimit, VelocityLimit

        self._pin = pin
        self._pink = pink
        self.model = pin.buildModelFromXML(urdf(robot))
        self.data = self.model.createData()
        self.configuration = pink.Configuration(self.model, self.data, np.asarray(q0, dtype=float).copy())
        self.task = pink.tasks.FrameTask("tip", position_cost=1.0, orientation_cost=0.0)
        self.limits = [ConfigurationLimit(self.model), VelocityLimit(self.model)]
        self.dt_s = dt_s
        self.solver = solver
        self._eye = np.eye(3)

    @property
    def q(self) -> np.ndarray:
        return np.asarray(self.configuration.q).copy()

    def set_q(self, q: np.ndarray) -> None:
        self.configuration.update(np.asarray(q, dtype=float).copy())

    def tip(self) -> np.ndarray:
        return np.asarray(self.configuration.get_transform_frame_to_world("tip").translation).copy()

    def step(self, target_m: np.ndarray) -> None:
        """One period toward ``target_m`` [m]: set the target, solve, integrate, update (their FK)."""
        self.task.set_target(self._pin.SE3(self._eye, np.asarray(target_m, dtype=float)))
        v = self._pink.solve_ik(
            self.configuration,
            [self.task],
            self.dt_s,
            self.solver,
            damping=DAMPING,
            limits=self.limits,
            safety_break=False,
        )
        self.configuration.integrate_inplace(v, self.dt_s)


def peers(robot: RobotModel, q0: np.ndarray, dt_s: float) -> list[Any]:
    """Both peers at ``q0`` (6 joints [rad] + cable [m])."""
    return [MinkStep(robot, q0, dt_s), PinkStep(robot, q0, dt_s)]
