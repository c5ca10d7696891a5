"""Schemathesis against the app's own OpenAPI over the live socket: no 5xx, responses match the schema.

Bounded: ``MAX_EXAMPLES`` generated cases per operation (deadline off), authenticated with the
token. The service is this module's own (the cases take the lease, e-stop, dock, ...).
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, settings  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import response_schema_conformance  # noqa: E402

from tests.api.conftest import TOKEN, Live, serve_live  # noqa: E402

MAX_EXAMPLES = 30


@pytest.fixture(scope="module")
def fuzz_live() -> Iterator[Live]:
    # Its own service: the fuzzed calls take the lease, e-stop and dock.
    yield from serve_live()


@pytest.fixture(scope="module")
def api_schema(fuzz_live: Live) -> object:
    return schemathesis.openapi.from_url(f"{fuzz_live.url}/openapi.json")


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors_and_responses_match_the_schema(case: schemathesis.Case) -> None:
    case.call_and_validate(
        headers={"Authorization": f"Bearer {TOKEN}"},
        checks=[not_a_server_error, response_schema_conformance],
        timeout=30,
    )
