"""The UR5 URDF of ``example-robot-data`` and how its frames map onto the DH model of ``ur5``.

The DH model is what the controller uses; the URDF is for display (the scene's meshes) and an
independent check of the DH numbers. This module finds and loads the URDF (yourdfpy, resolving
``package://`` mesh paths) and states the fixed transforms between the two models.

Verified in ``tests/kinematics/test_ur5.py``: DH ``world`` (frame 0, z up, the controller's
``base``) = URDF ``base``, DH ``flange`` (frame 6) = URDF ``tool0``, and the URDF joint angles
equal the DH ones. The URDF's own root is called ``urdfroot`` here (it is named ``world``).
Frame names and how they were found: ``docs/conventions.md`` and ``docs/kinematics.md``.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import site
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yourdfpy
from numpy.typing import ArrayLike

from workstation.core import FloatArray
from workstation.kinematics.ur5 import JOINT_NAMES

#: Distribution (PyPI name) that ships the URDF and its meshes.
DISTRIBUTION = "example-robot-data"
#: Where the URDF sits below the distribution's install root (``site-packages``).
URDF_RELPATH = Path("cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf")

#: Root link of the URDF tree (named ``world`` in the file; *not* our DH ``world``).
URDF_ROOT_LINK = "world"
#: URDF link whose frame coincides with DH frame 0 (our ``world``).
URDF_DH_BASE_LINK = "base"
#: URDF link whose frame coincides with DH frame 6 (the flange).
URDF_FLANGE_LINK = "tool0"
#: URDF link carrying the last joint (its frame is *not* the flange: see ``T_WRIST3_FLANGE``).
URDF_WRIST3_LINK = "wrist_3_link"
#: URDF joint names, in DH order (joint i+1 rotates about the z axis of DH frame i).
URDF_JOINT_NAMES = JOINT_NAMES

_ROT_Z_PI = np.array(
    [
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)

T_URDFROOT_WORLD: FloatArray = _ROT_Z_PI.copy()
"""Pose of our DH ``world`` (DH frame 0) in the URDF root link frame. Shape (4, 4), metres.

A rotation by π about z, no translation: DH frame 0 is the URDF ``base`` link, which the URDF
attaches to ``base_link`` with ``rpy = (0, 0, -π)``; ``base_link`` coincides with the root
(``world_joint`` is the identity). Written with exact ±1 entries (the URDF rounds π).
"""

T_BASELINK_WORLD: FloatArray = _ROT_Z_PI.copy()
"""Pose of DH ``world`` in the URDF ``base_link`` frame (= ``T_URDFROOT_WORLD``). Shape (4, 4)."""

T_BASE_WORLD: FloatArray = np.eye(4)
"""Pose of DH ``world`` in the URDF ``base`` link frame: the identity. Shape (4, 4)."""

T_TOOL0_FLANGE: FloatArray = np.eye(4)
"""Pose of the DH flange (DH frame 6) in the URDF ``tool0`` frame: the identity. Shape (4, 4).

``tool0`` is the URDF's "frame coincident with all-zeros TCP on UR controller", i.e. the flange.
"""

T_WRIST3_FLANGE: FloatArray = np.array(
    [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0823],
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
"""Pose of the DH flange in the URDF ``wrist_3_link`` frame. Shape (4, 4), metres.

Translation 0.0823 m (= DH ``d6``) along the link's y axis (the URDF's wrist-3 axis), rotation
``Rot_x(-π/2)`` (flange z = link y, flange y = −link z): the URDF's
``wrist_3_link-tool0_fixed_joint``, exact. (``ee_link`` is a different frame: it has x along
the flange z axis, ROS-Industrial style; do not use it as the flange.)
"""


def T_world_urdfroot() -> FloatArray:
    """Where to place the URDF root in our ``world`` so the URDF coincides with the DH model.

    With this root pose and the configuration :func:`dh_to_urdf_cfg` ``(q)``, every URDF link
    is where the DH model puts it (``tool0`` on DH frame 6, the joint axes on the DH z axes).

    Returns:
        ``T_world_urdfroot`` = inverse of ``T_URDFROOT_WORLD`` (a rotation by π about z).
        Shape (4, 4), metres. A fresh array, safe to modify.
    """
    R = T_URDFROOT_WORLD[:3, :3]
    t = T_URDFROOT_WORLD[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def dh_to_urdf_cfg(q: ArrayLike) -> FloatArray:
    """URDF joint configuration for the DH joint angles ``q``.

    The mapping is the identity: the URDF joints have the same zeros, the same positive
    directions and the same order (``URDF_JOINT_NAMES``) as the DH joints. The function exists
    so callers do not depend on that fact.

    Args:
        q: DH joint angles [rad]. Shape (6,).
    Returns:
        URDF joint positions [rad], ordered as ``URDF_JOINT_NAMES`` (yourdfpy's
        ``actuated_joint_names`` for this URDF). Shape (6,), a fresh array.
    Raises:
        ValueError: if ``q`` does not have shape (6,).
    """
    q_arr = np.array(q, dtype=float)
    if q_arr.shape != (6,):
        raise ValueError(f"q must have shape (6,), got {q_arr.shape}")
    return q_arr


def urdf_to_dh_cfg(cfg: ArrayLike) -> FloatArray:
    """Inverse of :func:`dh_to_urdf_cfg` (also the identity). Shape (6,) [rad] in and out."""
    cfg_arr = np.array(cfg, dtype=float)
    if cfg_arr.shape != (6,):
        raise ValueError(f"cfg must have shape (6,), got {cfg_arr.shape}")
    return cfg_arr


def _candidate_roots() -> list[Path]:
    """Directories that may contain ``URDF_RELPATH`` (install roots of the distribution)."""
    roots: list[Path] = []
    try:
        dist = importlib.metadata.distribution(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        pass
    else:
        for f in dist.files or ():
            if Path(f).as_posix().endswith(URDF_RELPATH.as_posix()):
                located = Path(str(dist.locate_file(f)))
                # located = <root>/URDF_RELPATH; recover <root>.
                roots.append(located.parents[len(URDF_RELPATH.parts) - 1])
        roots.append(Path(str(dist.locate_file(""))))
    dirs: list[str] = []
    with contextlib.suppress(AttributeError):  # some virtualenv flavours lack it
        dirs += site.getsitepackages()
    if site.ENABLE_USER_SITE:
        dirs.append(site.getusersitepackages())
    dirs += [p for p in sys.path if p]
    py = f"python{sys.version_info.major}.{sys.version_info.minor}"
    dirs += [str(Path(sys.prefix) / "lib" / py / "site-packages"), sys.prefix]
    roots += [Path(d) for d in dirs]
    return roots


def ur5_urdf_path() -> Path:
    """Path of ``ur5_robot.urdf`` installed by the PyPI distribution ``example-robot-data``.

    Looks first in the distribution's own file list (``importlib.metadata``), then in the
    site-packages directories and ``sys.path``.

    Raises:
        FileNotFoundError: if the file is not found (the distribution is not installed).
    """
    seen: set[Path] = set()
    for root in _candidate_roots():
        if root in seen:
            continue
        seen.add(root)
        candidate = root / URDF_RELPATH
        if candidate.is_file():
            return candidate.resolve()
    raise FileNotFoundError(
        f"ur5_robot.urdf not found (looked for {URDF_RELPATH} under the install root of the "
        f"'{DISTRIBUTION}' distribution and under {len(seen)} site-packages/sys.path "
        f"directories). Install it with: pip install {DISTRIBUTION}"
    )


def share_dir(urdf_path: Path | None = None) -> Path:
    """The ``cmeel.prefix/share`` directory holding the ``package://`` packages of the URDF.

    ``package://<pkg>/<rest>`` resolves to ``share_dir() / <pkg> / <rest>``.
    """
    p = ur5_urdf_path() if urdf_path is None else Path(urdf_path)
    # .../share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf
    return p.parents[4]


def make_filename_handler(urdf_path: Path | None = None) -> Callable[[str], str]:
    """A yourdfpy ``filename_handler`` resolving this URDF's mesh file names.

    ``package://example-robot-data/...`` (and any ``package://<pkg>/...``) maps to
    ``<share>/<pkg>/...``; other names go to yourdfpy's ``filename_handler_magic`` relative to
    the URDF's directory.
    """
    p = ur5_urdf_path() if urdf_path is None else Path(urdf_path)
    share = share_dir(p)
    urdf_dir = str(p.parent)

    def handler(fname: str) -> str:
        prefix = "package://"
        if fname.startswith(prefix):
            resolved = share / fname[len(prefix) :]
            if resolved.is_file():
                return str(resolved)
        return str(yourdfpy.filename_handler_magic(fname, dir=urdf_dir))

    return handler


def mesh_filenames(urdf: yourdfpy.URDF, collision: bool = False) -> list[str]:
    """File names of the mesh geometries in ``urdf``, as written in the file (not resolved)."""
    names: list[str] = []
    for link in urdf.robot.links:
        for item in link.collisions if collision else link.visuals:
            mesh = item.geometry.mesh if item.geometry is not None else None
            if mesh is not None:
                names.append(mesh.filename)
    return names


def load_ur5_urdf(load_meshes: bool = False, *, load_collision_meshes: bool = False) -> yourdfpy.URDF:
    """Load the UR5 URDF with yourdfpy, mesh paths resolved.

    Args:
        load_meshes: load the visual meshes (``.dae``; slow, ~1 s). A scene (viser's
            ``ViserUrdf``) needs them; kinematics-only users do not.
        load_collision_meshes: also load the collision meshes (``.stl``) into a collision
            scene graph.
    Returns:
        A ``yourdfpy.URDF`` with its (visual) scene graph built, root link ``URDF_ROOT_LINK``.
        Place that root at :func:`T_world_urdfroot` in our world and feed it
        :func:`dh_to_urdf_cfg` ``(q)``.
    Raises:
        FileNotFoundError: if the URDF is not installed.
    """
    path = ur5_urdf_path()
    return yourdfpy.URDF.load(
        str(path),
        build_scene_graph=True,
        load_meshes=load_meshes,
        build_collision_scene_graph=load_collision_meshes,
        load_collision_meshes=load_collision_meshes,
        filename_handler=make_filename_handler(path),
    )


def urdf_flange_pose(urdf: yourdfpy.URDF, q: ArrayLike) -> FloatArray:
    """``T_world_flange`` computed from the URDF (yourdfpy forward kinematics), for checks.

    Sets ``urdf``'s configuration to :func:`dh_to_urdf_cfg` ``(q)`` (side effect) and returns
    ``T_world_urdfroot · T_urdfroot_tool0 · T_TOOL0_FLANGE``. Shape (4, 4), metres.
    """
    urdf.update_cfg(dh_to_urdf_cfg(q))
    T_root_tool0 = np.asarray(urdf.get_transform(URDF_FLANGE_LINK, URDF_ROOT_LINK), dtype=float)
    out: FloatArray = T_world_urdfroot() @ T_root_tool0 @ T_TOOL0_FLANGE
    return out
