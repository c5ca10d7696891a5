"""Each endpoint over a real socket: auth, the single lease (own lease ids, 409 naming the holder,
timeout), modes, entries, config, paths followed by the simulated robot, and bad input → 422.
The deadman's REST rules have their own tests (tests/safety/test_deadman_rest.py)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from tests.api.conftest import LEASE_TIMEOUT_S, Live
from tests.support.browser import holder_kept_alive
from tests.support.wait import wait_until

A = "alice"
B = "bob"


def _side(api: Live) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model tip and two unit directions perpendicular to the entry axis."""
    s = api.service.snapshot()
    axis = np.asarray(s.entry_axis)
    u = np.cross(axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    return np.asarray(s.model_tip_m), u, v


def _take(api: Live, who: str = A) -> str:
    """Take the lease as ``who``; returns the holder name (``rest:<who>#N``)."""
    r = api.call("POST", "/control", client=who)
    assert r.status == 200, r.body
    assert r.body["holder"].startswith(f"rest:{who}#") and r.body["lease_id"]
    return str(r.body["holder"])


# ------------------------------------------------------------------ auth ----------------------
@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/state"),
        ("PUT", "/target"),
        ("POST", "/paths"),
        ("GET", "/paths/1"),
        ("DELETE", "/paths/1"),
        ("POST", "/control"),
        ("POST", "/control/heartbeat"),
        ("DELETE", "/control"),
        ("POST", "/enable"),
        ("POST", "/disable"),
        ("POST", "/estop"),
        ("POST", "/estop/reset"),
        ("GET", "/entries"),
        ("PUT", "/entry"),
        ("GET", "/config"),
        ("PATCH", "/config"),
        ("GET", "/fixtures"),
        ("PUT", "/fixtures"),
        ("DELETE", "/fixtures"),
        ("POST", "/fixtures/planes"),
        ("DELETE", "/fixtures/planes/0"),
    ],
)
def test_every_route_but_health_needs_the_token(api: Live, method: str, path: str) -> None:
    for token in (None, "wrong-token-wrong-token"):
        r = api.call(method, path, {"position_m": [0.4, 0.1, 0.05]}, token=token)
        assert r.status == 401, (method, path, r.body)
        assert r.body["error"] == "unauthorized" and r.headers.get("www-authenticate") == "Bearer"
    assert not api.service.snapshot().estop and api.service.holder is None


def test_health_needs_no_token_and_landing_page(api: Live) -> None:
    r = api.call("GET", "/health", token=None)
    assert r.status == 200 and r.body["status"] == "ok" and r.body["running"] and r.body["scene_port"] == 8080
    page = api.call("GET", "/", token=None)
    assert page.status == 200 and "<html" in page.body and "/docs" in page.body and 'id="recordings"' in page.body
    js = api.call("GET", "/static/landing.js", token=None)
    assert js.status == 200 and "/api/v1/state" in js.body
    docs = api.call("GET", "/openapi.json", token=None)
    assert docs.status == 200 and "/api/v1/paths" in docs.body["paths"]


def test_state_is_the_snapshot(api: Live) -> None:
    r = api.call("GET", "/state")
    assert r.status == 200
    s = r.body
    assert len(s["q"]) == 7 and len(s["tip_m"]) == 3 and s["mode"] == "disabled" and s["holder"] is None
    assert s["rate_hz"] == 125.0 and s["eps_m"] == pytest.approx(1e-3) and s["seq"] > 0
    assert s["rcm_distance_m"] <= s["eps_m"]


# ------------------------------------------------------------------ the lease ------------------
def test_lease_is_single_and_409_names_the_holder(api: Live) -> None:
    holder = _take(api, A)
    lease = api.leases[A]
    r = api.call("POST", "/control", client=A)  # idempotent for the holder: the same lease
    assert r.status == 200 and r.body["lease_id"] == lease and r.body["holder"] == holder
    tip, u, _ = _side(api)
    for method, path, body in [
        ("POST", "/control", None),
        ("POST", "/control/heartbeat", None),
        ("PUT", "/target", {"position_m": (tip + 0.001 * u).tolist()}),
        ("POST", "/paths", {"points_m": [tip.tolist(), (tip + 0.001 * u).tolist()]}),
        ("POST", "/enable", None),
        ("POST", "/disable", None),
        ("POST", "/estop/reset", None),
        ("PUT", "/entry", {"index": 0}),
        ("PATCH", "/config", {"eps_m": 0.0009}),
        ("DELETE", "/control", None),
    ]:
        r = api.call(method, path, body, client=B)
        assert r.status == 409, (method, path, r.body)
        assert r.body["holder"] == holder and "lease_id" not in r.body
    # the same label without the lease id is another client
    r = api.call("PUT", "/target", {"position_m": (tip + 0.001 * u).tolist()}, client=A, lease="x" * 24)
    assert r.status == 409 and r.body["holder"] == holder and "X-Lease-Id" in r.body["detail"]
    # the browser's lease is the same one: a browser holder blocks REST, named in the 409
    assert api.call("DELETE", "/control", client=A).status == 200
    api.service.take_control("client 7")
    r = api.call("POST", "/control")
    assert r.status == 409 and r.body["holder"] == "client 7"
    api.service.release_control("client 7")
    # anyone authenticated may press the e-stop; only the holder resets it
    _take(api, A)
    r = api.call("POST", "/estop", client=B)
    assert r.status == 200 and r.body["estop"] and r.body["mode"] == "estop"
    assert api.service.estop_by == "rest:bob"
    r = api.call("POST", "/enable", client=A)
    assert r.status == 409 and "e-stop" in r.body["detail"]
    assert api.call("POST", "/estop/reset", client=B).status == 409
    assert api.service.snapshot().estop
    r = api.call("POST", "/estop/reset", client=A)
    assert r.status == 200 and not r.body["estop"] and r.body["mode"] == "disabled"


def test_two_rest_clients_never_share_a_lease(api: Live) -> None:
    first = api.call("POST", "/control")  # no X-Client-Id: once every client shared "rest"
    assert first.status == 200 and first.body["holder"].startswith("rest#")
    second = api.call("POST", "/control", lease="y" * 24)  # another anonymous client
    assert second.status == 409 and second.body["holder"] == first.body["holder"]
    assert api.call("POST", "/enable", lease=first.body["lease_id"]).status == 200
    assert api.call("DELETE", "/control", lease=first.body["lease_id"]).status == 200
    again = api.call("POST", "/control")
    assert again.status == 200 and again.body["lease_id"] != first.body["lease_id"]
    assert again.body["holder"] != first.body["holder"]
    assert api.call("POST", "/enable", lease=first.body["lease_id"]).status == 409  # the old id is dead


def test_lease_lapses_when_its_rest_holder_goes_quiet(api: Live) -> None:
    holder = _take(api, A)
    r = api.call("POST", "/enable", client=A)
    assert r.status == 200 and r.body["enabled"]
    tip, u, _ = _side(api)
    assert api.call("PUT", "/target", {"position_m": (tip + 0.002 * u).tolist()}, client=A).status == 200
    # heartbeats keep it alive; reads do not count ...
    with api.keep_alive(A):
        for _ in range(4):
            time.sleep(LEASE_TIMEOUT_S / 3)
            assert api.call("GET", "/state", client=A).body["holder"] == holder
    # ... silence for longer than the timeout releases it and stops motion
    t0 = time.monotonic()
    while api.service.holder is not None and time.monotonic() - t0 < LEASE_TIMEOUT_S + 2.0:
        time.sleep(0.05)
    lapsed_after = time.monotonic() - t0
    assert api.service.holder is None, "the lease did not lapse"
    assert LEASE_TIMEOUT_S - 0.3 <= lapsed_after <= LEASE_TIMEOUT_S + 1.0
    time.sleep(0.05)  # the next period's snapshot
    s = api.call("GET", "/state", client=B).body
    assert not s["enabled"] and s["mode"] == "disabled"
    assert api.call("POST", "/control", client=B).status == 200


# ------------------------------------------------------------------ entries, config -----------
def test_entries_and_docking(api: Live) -> None:
    r = api.call("GET", "/entries")
    assert r.status == 200 and len(r.body) == 3
    assert [e["docked"] for e in r.body] == [True, False, False]
    for e in r.body:
        assert math.isclose(float(np.linalg.norm(e["axis"])), 1.0, abs_tol=1e-9)
    _take(api, A)
    assert api.call("POST", "/enable", client=A).status == 200
    r = api.call("PUT", "/entry", {"index": 1}, client=A)
    assert r.status == 409 and "disable" in r.body["detail"]
    assert api.call("POST", "/disable", client=A).status == 200
    r = api.call("PUT", "/entry", {"name": "hole_2"}, client=A)
    assert r.status == 200 and r.body["index"] == 1 and r.body["docked"], r.body
    s = api.call("GET", "/state", client=A).body
    assert s["hole_index"] == 1 and np.allclose(s["rcm_m"], r.body["point_m"]) and s["rcm_distance_m"] <= s["eps_m"]
    r = api.call("PUT", "/entry", {"index": 0}, client=A)
    assert r.status == 200 and r.body["docked"] and api.service.snapshot().hole_index == 0
    for body, field in [
        ({"index": 3}, "body.index"),
        ({"name": "hole_9"}, "body.name"),
        ({}, "body"),
        ({"index": 0, "name": "hole_1"}, "body"),
        ({"index": -1}, "body.index"),
    ]:
        r = api.call("PUT", "/entry", body, client=A)
        assert r.status == 422 and r.body["field"] == field, (body, r.body)


def test_config_get_and_patch(api: Live) -> None:
    r = api.call("GET", "/config")
    assert r.status == 200 and r.body["tip_speed_max_m_s"] == pytest.approx(0.02) and len(r.body["weights"]) == 7
    _take(api, A)
    try:
        r = api.call("PATCH", "/config", {"eps_m": 0.0008, "polygon_sides": 12}, client=A)
        assert r.status == 200 and r.body["eps_m"] == 0.0008 and r.body["polygon_sides"] == 12
        time.sleep(0.05)
        assert api.call("GET", "/state", client=A).body["eps_m"] == 0.0008  # swapped in by the loop
        for body, field in [
            ({"eps_m": 0.01}, "body.eps_m"),
            ({"eps_m": 1e-6}, "body.eps_m"),
            ({"polygon_sides": 2}, "body.polygon_sides"),
            ({"polygon_sides": 3.5}, "body.polygon_sides"),
            ({"weights": [1e-4] * 6}, "body.weights"),
            ({"weights": [1e-4] * 6 + [-1.0]}, "body.weights[6]"),
            ({"tip_speed_max_m_s": 0.0}, "body.tip_speed_max_m_s"),
            ({"tip_speed_max_m_s": 0.5}, "body.tip_speed_max_m_s"),
            ({"q_max": 1.0}, "body.q_max"),
        ]:
            r = api.call("PATCH", "/config", body, client=A)
            assert r.status == 422 and r.body["field"] == field, (body, r.body)
            assert field in r.body["detail"]
    finally:
        assert api.call("PATCH", "/config", {"eps_m": 0.001, "polygon_sides": 16}, client=A).status == 200


# ------------------------------------------------------------------ targets and paths ---------
def test_target_moves_the_tip_with_the_rcm_held(api: Live) -> None:
    _take(api, A)
    assert api.call("POST", "/enable", client=A).status == 200
    tip, u, _ = _side(api)
    goal = tip + 0.003 * u
    r = api.call("PUT", "/target", {"position_m": goal.tolist()}, client=A)
    assert r.status == 200 and np.allclose(r.body["position_m"], goal)
    t0 = time.monotonic()
    with api.keep_alive(A):
        while time.monotonic() - t0 < 3.0:
            s = api.call("GET", "/state", client=A).body
            assert s["rcm_distance_m"] <= s["eps_m"] + 1e-9
            if np.linalg.norm(np.asarray(s["tip_m"]) - goal) < 2e-4:
                break
            time.sleep(0.05)
    assert np.linalg.norm(np.asarray(s["tip_m"]) - goal) < 2e-4, s


def test_path_through_rest_is_followed_by_the_simulated_robot(api: Live) -> None:
    _take(api, A)
    with api.keep_alive(A):  # from the lease on: the POST's workspace check may outlast the deadman
        assert api.call("POST", "/enable", client=A).status == 200
        tip, u, v = _side(api)
        square = [tip + 0.002 * (a * u + b * v) for a, b in [(1, 1), (-1, 1), (-1, -1), (1, -1)]]
        r = api.call(
            "POST", "/paths", {"points_m": [p.tolist() for p in square], "speed_m_s": 0.01, "closed": True}, client=A
        )
        assert r.status == 201, r.body
        pid = r.body["id"]
        assert r.body["state"] == "approaching" and r.body["length_m"] == pytest.approx(0.016)
        errors, rcm, seen, indices = [], [], set(), []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 6.0:
            st = api.call("GET", f"/paths/{pid}", client=A).body
            s = api.call("GET", "/state", client=A).body
            seen.add(st["state"])
            indices.append(st["index"])
            if st["state"] == "running":
                errors.append(s["tip_error_m"])
                rcm.append(s["rcm_distance_m"])
            if st["state"] == "done":
                break
            time.sleep(0.04)
    assert st["state"] == "done" and st["fraction"] == 1.0, st
    assert {"running", "done"} <= seen and len(errors) > 20
    assert np.all(np.diff(indices) >= 0) and indices[-1] == 3
    assert max(errors) < 3e-4, f"tip error up to {max(errors) * 1e3:.3f} mm"
    assert max(rcm) <= 1e-3, f"RCM distance up to {max(rcm) * 1e3:.3f} mm (ε = 1 mm)"
    s = api.call("GET", "/state", client=A).body
    assert np.linalg.norm(np.asarray(s["reference_m"]) - square[0]) < 1e-9  # closed: back at the start
    assert api.call("DELETE", f"/paths/{pid}", client=A).body["state"] == "done"  # ended: as is


def test_a_path_posted_while_disabled_waits_and_runs_on_enable(api: Live) -> None:
    _take(api, A)
    tip, u, _ = _side(api)
    ref0 = np.asarray(api.call("GET", "/state", client=A).body["reference_m"])
    pts = [(tip + 0.001 * u).tolist(), (tip + 0.002 * u).tolist()]
    r = api.call("POST", "/paths", {"points_m": pts, "speed_m_s": 0.01}, client=A)
    assert r.status == 201 and r.body["state"] == "waiting" and r.body["fraction"] == 0.0, r.body
    time.sleep(0.3)
    st = api.call("GET", f"/paths/{r.body['id']}", client=A).body
    assert st["state"] == "waiting", st  # nothing moves until the holder enables
    assert np.linalg.norm(np.asarray(api.call("GET", "/state", client=A).body["reference_m"]) - ref0) < 1e-9
    with api.keep_alive(A):
        assert api.call("POST", "/enable", client=A).status == 200
        st = wait_until(
            lambda: (b := api.call("GET", f"/paths/{r.body['id']}", client=A).body)["state"] == "done" and b,
            10,
            "the path done after the enable",
        )
    assert st["fraction"] == 1.0


def test_delete_path_cancels_and_holds(api: Live) -> None:
    _take(api, A)
    assert api.call("POST", "/enable", client=A).status == 200
    tip, u, _ = _side(api)
    pts = [(tip + 0.001 * u).tolist(), (tip + 0.004 * u).tolist()]
    pid = api.call("POST", "/paths", {"points_m": pts, "speed_m_s": 0.002}, client=A).body["id"]
    with api.keep_alive(A):
        time.sleep(0.6)
    r = api.call("DELETE", f"/paths/{pid}", client=A)
    assert r.status == 200 and r.body["state"] == "stopped" and 0.0 <= r.body["fraction"] < 1.0
    ref = np.asarray(api.call("GET", "/state", client=A).body["reference_m"])
    time.sleep(0.2)
    s = api.call("GET", "/state", client=A).body
    assert s["mode"] == "idle" and np.linalg.norm(np.asarray(s["reference_m"]) - ref) < 1e-9 and s["path_id"] == 0
    assert api.call("GET", "/paths/999999", client=A).status == 404
    assert api.call("DELETE", "/paths/999999", client=A).status == 404
    assert api.call("GET", "/paths/0", client=A).status == 422


# ------------------------------------------------------------------ bad input → 422 -----------
def test_bad_input_is_422_naming_the_field_and_nothing_moves(api: Live) -> None:
    _take(api, A)
    assert api.call("POST", "/enable", client=A).status == 200
    time.sleep(0.05)
    ref0 = np.asarray(api.service.snapshot().reference_m)
    tip, u, _ = _side(api)
    ok = tip.tolist()
    near = (tip + 0.001 * u).tolist()
    far = (tip + 0.3 * u).tolist()
    cases: list[tuple[str, str, object, str]] = [
        ("PUT", "/target", '{"position_m": [NaN, 0.1, 0.05]}', "body.position_m[0]"),
        ("PUT", "/target", '{"position_m": [0.4, Infinity, 0.05]}', "body.position_m[1]"),
        ("PUT", "/target", '{"position_m": [0.4, 0.1, -Infinity]}', "body.position_m[2]"),
        ("PUT", "/target", {"position_m": [0.4, 0.1]}, "body.position_m"),
        ("PUT", "/target", {"position_m": [0.4, 0.1, 0.05, 0.0]}, "body.position_m"),
        ("PUT", "/target", {"position_m": ["0.4", 0.1, 0.05]}, "body.position_m[0]"),
        ("PUT", "/target", {"position_m": ok, "speed": 1}, "body.speed"),
        ("PUT", "/target", {}, "body.position_m"),
        ("PUT", "/target", "[1, 2", "body"),
        ("PUT", "/target", {"position_m": far}, "body.position_m"),
        ("POST", "/paths", {"points_m": []}, "body.points_m"),
        ("POST", "/paths", {"points_m": [ok]}, "body.points_m"),
        ("POST", "/paths", {"points_m": [ok] * 10_001}, "body.points_m"),
        ("POST", "/paths", {"points_m": [ok, near], "speed_m_s": 0.05}, "body.speed_m_s"),
        ("POST", "/paths", {"points_m": [ok, near], "speed_m_s": 0.0}, "body.speed_m_s"),
        ("POST", "/paths", {"points_m": [ok, near], "speed_m_s": -0.01}, "body.speed_m_s"),
        ("POST", "/paths", '{"points_m": [[0.4, 0.1, 0.05], [0.4, 0.1, NaN]]}', "body.points_m[1][2]"),
        ("POST", "/paths", {"points_m": [ok, near, far]}, "body.points_m[2]"),
        ("POST", "/paths", {"points_m": [ok, [0.4, 0.1]]}, "body.points_m[1]"),
        ("POST", "/paths", {"points_m": [ok, near], "closed": "yes"}, "body.closed"),
        ("POST", "/paths", {"points_m": [ok, near], "loop": True}, "body.loop"),
    ]
    with api.keep_alive(A), holder_kept_alive(api.service):  # the deadman's beats unhurried by HTTP
        for method, path, body, field in cases:
            if isinstance(body, str):
                r = api.call(method, path, raw=body, client=A)
            else:
                r = api.call(method, path, body, client=A)
            assert r.status == 422, (path, body if not isinstance(body, list) else "...", r.status, r.body)
            assert r.body["field"] == field and field in r.body["detail"], (field, r.body)
        r = api.call("PUT", "/target", {"position_m": far}, client=A)
        assert "beyond the tool's reach" in r.body["detail"]
        r = api.call("POST", "/paths", {"points_m": [ok, near], "speed_m_s": 0.05}, client=A)
        assert "tip speed limit" in r.body["detail"]
        assert api.call("GET", "/state", client=A, token=None).status == 401
        r = api.call("GET", "/state", client="not ok!")
        assert r.status == 422 and r.body["field"] == "header.X-Client-Id"
        r = api.call("GET", "/state", lease="bad id!")
        assert r.status == 422 and r.body["field"] == "header.X-Lease-Id"
        time.sleep(0.05)
        s = api.service.snapshot()
    assert s.mode == "idle" and np.linalg.norm(np.asarray(s.reference_m) - ref0) < 1e-9  # nothing moved
