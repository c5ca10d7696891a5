"""The fixture routes against a live loop: a planar wall placed through the API holds the tip (it
stops on the wall, slides along it, the state names the plane), the lease, refusals and 422s."""

from __future__ import annotations

import numpy as np

from tests.api.conftest import Live
from tests.support.wait import wait_until

ME = "fixture-tests"


def _frame(api: Live) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    snap = api.service.snapshot()
    n = np.asarray(snap.entry_axis)
    e = np.cross(n, (0.0, 0.0, 1.0))
    e /= np.linalg.norm(e)
    return np.asarray(snap.model_tip_m), e, np.cross(n, e)


def test_a_wall_placed_through_the_api_holds_the_tip(api: Live) -> None:
    tip, e, side = _frame(api)
    assert api.call("POST", "/control", client=ME).status == 200
    wall = tip + 0.002 * e
    r = api.call(
        "POST", "/fixtures/planes", {"point_m": wall.tolist(), "normal": (-e).tolist(), "margin_m": 1e-4}, client=ME
    )
    assert r.status == 201, r.body
    assert r.body["planes"][0]["margin_m"] == 1e-4
    wait_until(lambda: api.call("GET", "/fixtures").body["active"] == ["planes[0]"], 2.0, "the loop runs the plane")
    with api.keep_alive(ME):  # the deadman wants the holder heard from every 0.5 s
        assert api.call("POST", "/enable", client=ME).status == 200
        # A target 4 mm beyond the wall: the tip stops the margin short of it.
        assert api.call("PUT", "/target", {"position_m": (tip + 0.006 * e).tolist()}, client=ME).status == 200

        def on_wall() -> bool:
            h = float((np.asarray(api.service.snapshot().model_tip_m) - tip) @ e)
            return h > 0.002 - 1e-4 - 3e-5

        wait_until(on_wall, 5.0, "the tip at the wall")
        # Binding from the period the reference itself reaches the wall (a few periods after the tip).
        body = wait_until(
            lambda: (b := api.call("GET", "/fixtures").body)["binding"] and b, 2.0, "the plane named as binding"
        )
        assert "planes[0]" in body["binding"]
        assert abs(body["wall_clearance_m"] - 1e-4) < 3e-5
        # Sideways along the wall, still beyond it: the tip slides there.
        goal = tip + 0.006 * e + 0.003 * side
        assert api.call("PUT", "/target", {"position_m": goal.tolist()}, client=ME).status == 200

        def slid() -> bool:
            return float((np.asarray(api.service.snapshot().model_tip_m) - tip) @ side) > 0.0029

        worst = []
        api.service.add_listener(lambda s: worst.append(float((np.asarray(s.model_tip_m) - tip) @ e)))
        wait_until(slid, 5.0, "the tip slid along the wall")
        assert max(worst) <= 0.002 - 1e-4 + 1e-9
        # Removing the plane lets it go on to the target.
        assert api.call("DELETE", "/fixtures/planes/0", client=ME).body["planes"] == []
        wait_until(
            lambda: float(np.linalg.norm(np.asarray(api.service.snapshot().model_tip_m) - goal)) < 1e-4,
            5.0,
            "the tip at the target once the wall is gone",
        )
        api.call("POST", "/disable", client=ME)


def test_fixture_changes_need_the_lease_and_valid_bodies(api: Live) -> None:
    r = api.call("PUT", "/fixtures", {"tip_in_lesion": {"margin_m": 0.0003}}, client="someone")
    assert r.status == 409
    assert api.call("POST", "/control", client=ME).status == 200
    for body, field in (
        ({"tip_in_lesion": {"margin_m": -1}}, "margin_m"),
        ({"planes": [{"point_m": [0, 0, 0], "normal": [0, 0, 0]}]}, "planes.normal"),
        ({"plane": []}, "plane"),
    ):
        r = api.call("PUT", "/fixtures", body, client=ME)
        assert r.status == 422 and field in r.body["detail"], r.body
    assert api.call("DELETE", "/fixtures/planes/3", client=ME).status == 422
    # The docked tip is outside the default lesion ellipsoid: turning tip_in_lesion on is refused.
    out = api.service.snapshot().tip_outside_lesion_m
    assert out > 5e-4
    r = api.call("PUT", "/fixtures", {"tip_in_lesion": {"margin_m": 0.0003}}, client=ME)
    assert r.status == 409 and "past its limit" in r.body["detail"], r.body
    assert api.call("GET", "/fixtures").body["tip_in_lesion"] is None
    assert api.call("DELETE", "/fixtures", client=ME).status == 200
