"""The contract between the loop and its users: both forms of the loop offer it, the child serves its requests."""

from __future__ import annotations

import inspect

import pytest

from workstation.service.control_service import ControlService
from workstation.service.errors import NotHolderError
from workstation.service.lease import ControlLease
from workstation.service.loop_process import REQUESTS, ControlProcess
from workstation.service.port import ControlPort, ControlRequests, request_names


def test_the_child_serves_exactly_the_contracts_requests() -> None:
    assert request_names() == REQUESTS
    assert {"take_control", "estop", "run_path", "update_settings", "path_outcome"} <= REQUESTS
    assert not REQUESTS & {"snapshot", "snapshots_since", "holder", "settings", "start", "stop", "tick"}


@pytest.mark.parametrize("cls", [ControlService, ControlProcess])
def test_both_loops_offer_every_request_with_its_signature(cls: type) -> None:
    for name in REQUESTS:
        want = inspect.signature(getattr(ControlRequests, name))
        got = inspect.signature(getattr(cls, name))
        assert list(got.parameters) == list(want.parameters), (cls.__name__, name)


@pytest.mark.parametrize("cls", [ControlService, ControlProcess])
def test_both_loops_offer_the_reading_side(cls: type) -> None:
    for name in ("snapshot", "snapshots_since", "holder", "settings", "running"):
        assert hasattr(cls, name), (cls.__name__, name)
    members = {n for n in vars(ControlPort) if not n.startswith("_")} - REQUESTS
    assert {"rate_hz", "period_s", "scheduling", "anatomy", "holes", "model"} <= members


def test_the_lease_has_one_holder_at_a_time() -> None:
    lease = ControlLease()
    with pytest.raises(NotHolderError, match="held by nobody"):
        lease.require("a")
    lease.take("a", 0.0)
    lease.take("a", 0.0)  # idempotent for the holder
    with pytest.raises(NotHolderError, match="control is held by a"):
        lease.take("b", 0.0)
    with pytest.raises(NotHolderError, match="b does not hold control"):
        lease.release("b")
    assert not lease.client_disconnected("b") and lease.holder == "a"
    assert lease.client_disconnected("a") and lease.holder is None
    lease.take("b", 0.0)
    lease.release("b")
    assert lease.holder is None
