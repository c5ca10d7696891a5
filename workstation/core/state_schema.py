"""``StateOut``: the JSON shape of a ``Snapshot`` (the API's state and the recordings' ``/state``).

Built from ``Snapshot``'s fields and their annotated docs, so the three can never differ: arrays
become fixed-length lists, ``mode`` the ``Mode`` values.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, get_type_hints

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, create_model

from workstation.core.state import Mode, Snapshot, field_doc
from workstation.core.types import FloatArray

#: Length of each array field (the others are 3-vectors).
VECTOR_LEN = {"q": 7}


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _field(name: str, hint: Any) -> tuple[Any, Any]:
    doc = field_doc(name)
    if hint is FloatArray:
        n = VECTOR_LEN.get(name, 3)
        return list[float], Field(min_length=n, max_length=n, description=doc)
    if name == "mode":
        return Literal[tuple(m.value for m in Mode)], Field(description=doc)
    return hint, Field(description=doc)


_HINTS = get_type_hints(Snapshot)
_FIELDS: dict[str, Any] = {f.name: _field(f.name, _HINTS[f.name]) for f in dataclasses.fields(Snapshot)}
#: The state as JSON: one field per ``Snapshot`` field, in the same order.
StateOut: type[BaseModel] = create_model("StateOut", __base__=_Out, **_FIELDS)
StateOut.__doc__ = "The control loop's latest snapshot (world frame, SI units; see ``Snapshot``)."
#: The field names of ``StateOut`` (= ``Snapshot``'s), in order.
STATE_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Snapshot))


def state_dict(snap: Snapshot) -> dict[str, Any]:
    """The JSON-ready dict of a snapshot: every field, arrays as lists."""
    out: dict[str, Any] = {}
    for name in STATE_FIELDS:
        v = getattr(snap, name)
        out[name] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


def state_out(snap: Snapshot) -> BaseModel:
    """``StateOut`` of a snapshot (validated)."""
    return StateOut.model_validate(state_dict(snap))
