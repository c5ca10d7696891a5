"""Virtual fixtures in the controller: the tip kept inside an irregular lesion mesh (a raster 4 mm
past its wall, a concave dent), sliding along a wall without stopping or chatter, planar walls, the
snake's body, the rows against the distance they linearize, and the status naming the binding one."""

from __future__ import annotations

import copy
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from workstation.control import Controller, FixtureError, FixtureSpec, PathReference, PlaneSpec, Polyline, dock
from workstation.control.constraints.body_in_lesion import BodyInLesion
from workstation.control.constraints.planes import Planes
from workstation.control.constraints.tip_in_lesion import TipInLesion
from workstation.control.fixtures import build_fixtures
from workstation.core import anatomy_lesion
from workstation.headless.scenario import Scenario, parse_scenario
from workstation.headless.simulate import run

ASSETS = Path(__file__).resolve().parents[2] / "assets"
IRREGULAR = ASSETS / "scenarios" / "irregular_lesion.json"
MARGIN = 3e-4


def _scenario(mutate=None) -> Scenario:
    data = json.loads(IRREGULAR.read_text())
    if mutate is not None:
        mutate(data)
    return parse_scenario(data, IRREGULAR.parent)


def _no_fixtures(data: dict) -> None:
    data.pop("fixtures")


def _mk():
    spec = importlib.util.spec_from_file_location(
        "make_irregular_lesion", ASSETS / "lesions" / "make_irregular_lesion.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_raster_past_the_wall_of_an_irregular_lesion_stays_inside() -> None:
    """The shipped raster runs 4 mm past the mesh's wall on every line. With ``tip_in_lesion`` the
    plant's tip never leaves the mesh (it stays the margin inside) and, where the reference is
    inside, tracks as without the fixture; without it the tip leaves by ≥ 2 mm."""
    sc = _scenario()
    lesion = sc.lesion_surface()
    _, with_fx = run(sc)
    _, without = run(_scenario(_no_fixtures), allow_lag=True)
    out_with = float(with_fx["tip_outside_lesion_m"].max())
    out_without = float(without["tip_outside_lesion_m"].max())
    assert out_with <= 1e-4  # the bound: never more than 0.1 mm outside
    assert out_with <= -MARGIN + 2e-5  # in fact the margin inside (model vs plant ≤ 0.05 mm)
    assert out_without >= 2e-3
    ref = np.column_stack([with_fx[f"target_{a}_m"] for a in "xyz"])
    inside = (with_fx["phase"] == "track") & (lesion.signed_distance(ref) <= -MARGIN)
    assert inside.sum() > 2000
    mean_with = float(with_fx["tip_error_m"][inside].mean())
    mean_without = float(without["tip_error_m"][inside].mean())
    assert mean_with <= 1e-4
    assert mean_with <= mean_without + 5e-6


def test_a_concave_dent_is_held() -> None:
    """A path from one flank of the dent, into the bone bulging into the lesion, to the other flank:
    the tip goes round the bulge on the wall (concave there) and arrives; without the fixture it
    cuts through the bone by ~3 mm."""
    mk = _mk()
    R, c, _ = mk.lesion_frame()
    d = np.asarray(mk.DENT_DIRECTION) / np.linalg.norm(mk.DENT_DIRECTION)
    r_dent = float(mk.radius(d[None])[0])
    bump = c + R @ (d * r_dent / (1 - mk.DENT_DEPTH) * (1 - 0.4 * mk.DENT_DEPTH))  # in the bone
    axis = np.cross(d, (0.0, 0.0, 1.0))
    axis /= np.linalg.norm(axis)

    def flank(sign: float) -> np.ndarray:
        a = sign * 2.2 * mk.DENT_WIDTH_RAD
        v = d * math.cos(a) + np.cross(axis, d) * math.sin(a)
        return c + R @ (v * float(mk.radius(v[None])[0]) * 0.85)

    path = [flank(1.0).tolist(), bump.tolist(), flank(-1.0).tolist()]

    def with_path(data: dict) -> None:
        data["path_m"] = path

    sc = _scenario(with_path)
    assert sc.lesion_surface().signed_distance(np.array(path)).tolist()[1] > 2e-3  # the middle point is bone
    summary, data = run(sc)
    assert float(data["tip_outside_lesion_m"].max()) <= -MARGIN + 2e-5
    assert summary.held_frames == 0
    end = np.array([data[f"tip_{a}_m"][-1] for a in "xyz"])
    assert float(np.linalg.norm(end - np.array(path[-1]))) < 1e-4

    def both(data: dict) -> None:
        with_path(data)
        _no_fixtures(data)

    _, free = run(_scenario(both), allow_lag=True)
    assert float(free["tip_outside_lesion_m"].max()) > 2e-3


@pytest.fixture(scope="module")
def docked(seed):
    """The seed entry docked 30 mm deep: the straight snake's tip inside the default lesion."""
    q = dock(seed.robot, seed.r, seed.n, 0.03).q
    return seed, q


def _walk(ctrl: Controller, q: np.ndarray, path: np.ndarray, closed: bool, periods: int, dt: float = 0.008):
    """Step ``ctrl`` on its own model along ``path`` (5 mm/s from the current tip): the model tips, the
    held steps, each step's binding fixtures and the final configuration."""
    tip0 = ctrl.model.evaluate(q).p_tip
    ref = PathReference(tip0, Polyline.through(path, closed=closed), 0.005, dt)
    tips, held, bound, allowed = [], 0, [], []
    for _ in range(periods):
        target = ref.next_point().point_m
        res = ctrl.step(q, target, dt)
        if res.ok:
            ref.advance()
            q = res.q_next
        else:
            held += 1
        tips.append(ctrl.model.evaluate(q).p_tip)
        bound.append(res.fixture)
        allowed.append(ctrl.allowed_target(target))
    _walk.allowed = np.array(allowed)  # type: ignore[attr-defined]
    return np.array(tips), held, bound, q


def test_a_target_beyond_the_wall_slides_along_it_without_stopping_or_chatter(docked) -> None:
    """The lesion's boundary path pushed 3 mm outside the default (ellipsoid) lesion: the tip rides the
    wall the margin inside, keeps moving along it at about the projected reference's speed (never
    stops), its distance from the wall steady (no chatter), and the status names the fixture."""
    seed, q = docked
    lesion = anatomy_lesion()
    path = seed.scenario.path_array()
    out = lesion.closest(path)
    pushed = path + 0.003 * out.normal  # every point beyond the wall
    fx = build_fixtures(FixtureSpec(tip_in_lesion_m=MARGIN), seed.robot, lesion, seed.r, seed.n)
    ctrl = Controller(seed.robot, seed.r, seed.n, seed.settings, fixtures=fx)
    assert not ctrl.compiled
    tips, held, bound, _ = _walk(ctrl, q, pushed, True, 1500)
    assert held == 0
    sd_all = lesion.signed_distance(tips)
    settle = int(np.flatnonzero(sd_all > -MARGIN - 4e-5)[0]) + 25  # after the approach onto the wall
    assert settle < 700
    sd = sd_all[settle:]
    assert np.all(sd <= -MARGIN + 1e-6)
    assert np.all(sd >= -MARGIN - 4e-5)  # on the wall: the margin and the rows' 20 µm
    # No chatter: the wall distance moves by ≤ 5 µm a period and stays within a few µm (a step is
    # 40 µm along the wall; bouncing off it would move it by tens of µm; the mesh's facet edges
    # give a ~2 µm ripple).
    assert float(np.max(np.abs(np.diff(sd)))) < 5e-6
    assert float(np.std(sd)) < 3e-6
    # No stop: it keeps within 0.1 mm of the target's nearest allowed point, which moves along the wall.
    lag = np.linalg.norm(tips[settle:] - _walk.allowed[settle:], axis=1)  # type: ignore[attr-defined]
    assert float(lag.max()) < 1e-4
    travelled = float(np.sum(np.linalg.norm(np.diff(tips[settle:], axis=0), axis=1)))
    assert travelled > 0.7 * 0.005 * 0.008 * (len(tips) - settle)
    assert all("tip_in_lesion" in b for b in bound[settle:])


def test_planes_hold_the_tip_and_name_the_plane(docked) -> None:
    """Two walls 2 mm either side of the docked tip; a path straight through the second: the tip stops
    the margin short of it, slides along it sideways, and the status names planes[1]."""
    seed, q = docked
    tip = seed.robot.evaluate(q).p_tip
    e = np.cross(seed.n, (0.0, 0.0, 1.0))
    e /= np.linalg.norm(e)
    side = np.cross(seed.n, e)
    spec = FixtureSpec(
        planes=(
            PlaneSpec(tuple(tip - 0.002 * e), tuple(e)),  # the tip must stay at e·(p − p0) ≥ 0 ...
            PlaneSpec(tuple(tip + 0.002 * e), tuple(-e), 1e-4),  # ... and 0.1 mm short of this one
        )
    )
    ctrl = Controller(
        seed.robot, seed.r, seed.n, seed.settings, fixtures=build_fixtures(spec, seed.robot, None, seed.r, seed.n)
    )
    path = np.array([tip, tip + 0.006 * e, tip + 0.006 * e + 0.004 * side])
    tips, held, bound, _ = _walk(ctrl, q, path, False, 500)
    assert held == 0
    h = (tips - tip) @ e
    assert float(h.max()) <= 0.002 - 1e-4 + 1e-9
    assert float(h.max()) >= 0.002 - 1e-4 - 3e-5  # it reached the wall
    assert float((tips[-1] - tip) @ side) > 0.003  # and slid along it
    assert "planes[1]" in bound[-1] and "planes[0]" not in bound[-1]
    # Without the planes the same path crosses the second by ~4 mm.
    free = Controller(seed.robot, seed.r, seed.n, seed.settings)
    tips_free, _, _, _ = _walk(free, q, path, False, 500)
    assert float(((tips_free - tip) @ e).max()) > 0.005


def test_rows_are_the_linearized_wall_distance(docked) -> None:
    """Each tip row ``G_j`` is ``∇sd_j · J_tip``: for small steps ``sd(tip(q + Δq)) ≈ sd + G Δq`` to second
    order (checked on the nearest wall, whose row is the first)."""
    seed, q = docked
    lesion = anatomy_lesion()
    # A configuration with the tip at the wall: walk toward points 2 mm beyond it with the fixture on.
    path = seed.scenario.path_array()[:5]
    fx = TipInLesion(lesion, MARGIN)
    ctrl = Controller(seed.robot, seed.r, seed.n, seed.settings, fixtures=[fx])
    _, _, _, q_wall = _walk(ctrl, q, path + 0.002 * lesion.closest(path).normal, False, 700)
    prob, ctx = ctrl.build(q_wall, q_wall, None, seed.robot.evaluate(q_wall).p_tip, 0.008)
    rows = fx.rows(ctx)
    sd0 = float(lesion.signed_distance(ctx.state.p_tip)[0])
    assert -1e-3 < sd0 < 0
    rng = np.random.default_rng(0)
    for _ in range(10):
        dq = rng.normal(size=7) * np.array([1e-5] * 6 + [1e-6])
        sd1 = float(lesion.signed_distance(seed.robot.evaluate(q_wall + dq).p_tip)[0])
        assert sd1 == pytest.approx(sd0 + float(rows.G[0] @ dq), abs=2e-9)
    # Planes: exact (a plane's distance is linear in the tip).
    pl = Planes([(ctx.state.p_tip + np.array([0.0, 0.0, -0.001]), np.array([0.0, 0.0, 1.0]), 0.0)])
    r = pl.rows(ctx)
    np.testing.assert_allclose(r.G[0], ctx.state.J_tip[2])
    assert r.lo[0] == pytest.approx(2e-5 - 0.001)


def test_the_snake_body_is_kept_in_the_lesion_or_the_channel() -> None:
    """The raster's first lines with the body fixture on as well: the sampled backbone never leaves the
    lesion ∪ the shaft's channel; with the tip fixture alone the bending body sweeps ≥ 2 mm into bone."""

    def short(data: dict) -> None:
        data["path_m"] = data["path_m"][:4]

    def with_body(data: dict) -> None:
        short(data)
        data["fixtures"]["body_in_lesion"] = {"margin_m": 0.0}

    sc = _scenario(with_body)
    summary, data = run(sc, allow_lag=True)
    _, tip_only = run(_scenario(short), allow_lag=True)
    fx = next(
        f
        for f in build_fixtures(sc.fixture_spec(), sc_robot(), sc.lesion_surface(), *_entry(sc))
        if isinstance(f, BodyInLesion)
    )

    def body_excess(cols) -> float:
        qs = np.column_stack([cols[f"q{i}"] for i in range(1, 7)] + [cols["q_sdm_m"]])
        return max(fx.excess_m(q, q[:3]) for q in qs[::4])

    assert summary.held_frames == 0
    assert body_excess(data) <= 1e-6
    assert body_excess(tip_only) >= 2e-3
    assert float(data["tip_outside_lesion_m"].max()) <= -MARGIN + 2e-5


def sc_robot():
    from workstation.kinematics import RobotModel, load_default

    return RobotModel(load_default())


def _entry(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(sc.entry.point_m), np.asarray(sc.entry.axis)


@pytest.mark.parametrize(
    ("build", "fragment"),
    [
        (lambda: FixtureSpec(tip_in_lesion_m=-1e-4), "tip_in_lesion.margin_m"),
        (lambda: FixtureSpec(tip_in_lesion_m=float("nan")), "tip_in_lesion.margin_m"),
        (lambda: PlaneSpec((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), "planes.normal"),
        (lambda: PlaneSpec((0.0, math.inf, 0.0), (0.0, 0.0, 1.0)), "planes.point_m"),
        (lambda: FixtureSpec(planes=tuple(PlaneSpec((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)) for _ in range(9))), "at most"),
    ],
)
def test_bad_fixture_descriptions_name_the_field(build, fragment: str) -> None:
    with pytest.raises(FixtureError, match=fragment):
        build()


def test_lesion_fixtures_need_a_lesion(seed) -> None:
    with pytest.raises(FixtureError, match="no lesion"):
        build_fixtures(FixtureSpec(tip_in_lesion_m=0.0), seed.robot, None, seed.r, seed.n)


def test_fixture_free_controller_keeps_the_compiled_step(seed) -> None:
    ctrl = Controller(
        seed.robot,
        seed.r,
        seed.n,
        seed.settings,
        fixtures=build_fixtures(FixtureSpec(), seed.robot, None, seed.r, seed.n),
    )
    assert ctrl.compiled == (ctrl._fused is not None)
    assert copy.copy(ctrl.fixtures) == []


def test_the_post_solve_check_holds_where_the_linearization_would_not(docked) -> None:
    """At 10 Hz the tip moves up to 2 mm a period: sliding along a small (8 mm) sphere's wall, each
    linearized step would leave it by ~ℓ²/2R ≈ 0.2 mm. The check on the model tip after the solve
    shortens those steps, so the tip never passes the margin."""
    from workstation.control import ControllerSettings
    from workstation.core import ellipsoid_surface

    seed, q = docked
    tip = seed.robot.evaluate(q).p_tip
    ball = ellipsoid_surface(tip, np.eye(3), [0.008] * 3, name="small lesion")
    e1 = np.cross(seed.n, (0.0, 0.0, 1.0))
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(seed.n, e1)
    ring = np.array([tip + 0.011 * (math.cos(a) * e1 + math.sin(a) * e2) for a in np.linspace(0, 2 * math.pi, 40)])
    settings = ControllerSettings(tip_speed_max_m_s=0.02)
    ctrl = Controller(seed.robot, seed.r, seed.n, settings, fixtures=[TipInLesion(ball, 0.0)])
    dt = 0.1
    ref = PathReference(tip, Polyline.through(ring, closed=True), 0.018, dt)
    worst = -1.0
    for _ in range(60):
        res = ctrl.step(q, ref.next_point().point_m, dt)
        assert res.ok, res.message
        ref.advance()
        q = res.q_next
        worst = max(worst, float(ball.signed_distance(seed.robot.evaluate(q).p_tip)[0]))
    assert worst > -1e-4  # it did ride the wall
    assert worst <= 1e-9
