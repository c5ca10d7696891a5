"""The figures of a run (headless simulation or recording) from its ``frames.csv`` columns."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import numpy as np


class SummaryError(ValueError):
    """The frames cannot be summarized (e.g. no ``track`` frames)."""


class RunInfo(Protocol):
    """What a summary needs to know of the run besides its frames."""

    @property
    def name(self) -> str: ...
    @property
    def rate_hz(self) -> float: ...
    @property
    def speed_m_s(self) -> float: ...


@dataclass(frozen=True)
class Summary:
    """Figures of a run; tracking figures over ``track`` frames only (SI units)."""

    scenario: str
    rate_hz: float
    speed_m_s: float
    frames: int
    track_frames: int
    duration_s: float
    tip_error_mean_m: float
    tip_error_std_m: float
    tip_error_p99_m: float
    tip_error_max_m: float
    tip_error_max_at_s: float
    tip_error_max_at_m: list[float]
    model_error_max_m: float
    rcm_dist_max_m: float
    eps_m: float
    cable_min_m: float
    cable_max_m: float
    step_us_median: float
    step_us_p99: float
    step_us_max: float
    held_frames: int
    statuses: dict[str, int]
    tip_outside_lesion_max_m: float = float("nan")
    #: The lesion's coverage at the run's end, 0..1 (``frames.csv``'s ``coverage``); None without it.
    coverage_final: float | None = None
    #: A world run's (``simulate`` in a world) figures; None otherwise (and left out of ``to_dict``).
    world: dict[str, Any] | None = None
    hole_clearance_m: float | None = None
    wall_contact_frames: int | None = None
    true_rcm_dist_max_m: float | None = None
    feedback: dict[str, Any] | None = None
    failures: list[str] = field(default_factory=list)
    #: The pivot calibration at docking (``control.pivot_calibration``; None: none).
    pivot: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The figures as JSON values; a world run's only in a world run."""
        out = asdict(self)
        if self.coverage_final is None:
            out.pop("coverage_final")
        if self.world is None:
            for k in WORLD_FIELDS:
                out.pop(k)
        return out

    def with_world(
        self,
        world: dict[str, Any],
        hole_clearance_m: float,
        feedback: dict[str, Any],
        data: dict[str, np.ndarray],
        pivot: dict[str, Any] | None = None,
    ) -> Summary:
        """This summary with a world run's figures from its frames (``WORLD_COLUMNS``): the wall
        contacts (a failure), the largest true distance of the shaft from the true hole center."""
        contact = np.asarray(data["wall_contact"]).astype(bool)
        true_rcm = np.asarray(data["true_rcm_dist_m"], dtype=float)
        failures = []
        if contact.any():
            first = float(data["t_s"][int(np.argmax(contact))])
            failures.append(
                f"wall contact in {int(contact.sum())} frames (first at t = {first:.2f} s; the shaft came "
                f"{float(true_rcm.max()) * 1e3:.3f} mm from the true hole center, "
                f"clearance {hole_clearance_m * 1e3:.2f} mm)"
            )
        return replace(
            self,
            world=world,
            hole_clearance_m=hole_clearance_m,
            wall_contact_frames=int(contact.sum()),
            true_rcm_dist_max_m=float(true_rcm.max()),
            feedback=feedback,
            failures=failures,
            pivot=pivot,
        )

    def table(self) -> str:
        mm = 1000.0
        rows = [
            ("scenario", self.scenario),
            (
                "frames (track)",
                f"{self.frames} ({self.track_frames}) at {self.rate_hz:g} Hz, {self.duration_s:.1f} s",
            ),
            ("tip speed", f"{self.speed_m_s * mm:.1f} mm/s"),
            (
                "tip error mean ± std",
                f"{self.tip_error_mean_m * mm:.4f} ± {self.tip_error_std_m * mm:.4f} mm",
            ),
            (
                "tip error p99 / max",
                f"{self.tip_error_p99_m * mm:.4f} / {self.tip_error_max_m * mm:.4f} mm",
            ),
            ("worst at", f"t = {self.tip_error_max_at_s:.2f} s"),
            ("model vs plant tip, max", f"{self.model_error_max_m * mm:.4f} mm"),
            (
                "RCM distance max (ε)",
                f"{self.rcm_dist_max_m * mm:.4f} mm ({self.eps_m * mm:.2f} mm)",
            ),
            ("cable range used", f"{self.cable_min_m * mm:.3f} .. {self.cable_max_m * mm:.3f} mm"),
            (
                "step median / p99 / max",
                f"{self.step_us_median:.0f} / {self.step_us_p99:.0f} / {self.step_us_max:.0f} µs",
            ),
            ("held frames", f"{self.held_frames} {self.statuses}"),
            ("tip outside lesion, max", f"{self.tip_outside_lesion_max_m * mm:.4f} mm (> 0: outside)"),
        ]
        if self.coverage_final is not None:
            rows.append(("lesion coverage at the end", f"{self.coverage_final * 100:.2f} % (tool radius swept)"))
        if self.world is not None:
            fb = self.feedback or {}
            rows += [
                ("world", str(self.world.get("name", "custom")) + f" (seed {self.world.get('seed')})"),
                (
                    "tip correction",
                    f"sensor {fb.get('sensor', 'none')}, {fb.get('snake_model', 'one-curve')} snake model",
                ),
                (
                    "true shaft to hole, max",
                    f"{(self.true_rcm_dist_max_m or 0.0) * mm:.4f} mm "
                    f"(clearance {(self.hole_clearance_m or 0.0) * mm:.2f} mm)",
                ),
                ("wall contact frames", f"{self.wall_contact_frames}"),
            ]
            pv = self.pivot
            rows.append(
                (
                    "pivot calibration",
                    f"{pv['poses']} poses, residual rms / max {pv['residual_rms_m'] * mm:.3f} / "
                    f"{pv['residual_max_m'] * mm:.3f} mm"
                    if pv
                    else "none (the hole where the model puts the shaft at docking)",
                )
            )
            if fb.get("samples_received"):
                rows.append(
                    (
                        "sensor samples",
                        f"{fb['samples_accepted']} used, {fb['samples_rejected']} rejected of {fb['samples_received']}"
                        + (f", {fb['states'].get('stale', 0)} frames without (model only)" if fb.get("states") else ""),
                    )
                )
            rows += [("FAILED", f) for f in self.failures]
        w = max(len(k) for k, _ in rows)
        line = "-" * (w + 3 + max(len(v) for _, v in rows))
        return "\n".join([line, *(f"{k:<{w}} | {v}" for k, v in rows), line])


#: ``Summary`` fields of a world run only.
WORLD_FIELDS = (
    "world",
    "hole_clearance_m",
    "wall_contact_frames",
    "true_rcm_dist_max_m",
    "feedback",
    "failures",
    "pivot",
)


def summarize(run: RunInfo, eps_m: float, data: dict[str, np.ndarray]) -> Summary:
    """The figures of a run's frames (``FRAME_COLUMNS`` as arrays); tracking figures over ``track`` frames."""
    track = data["phase"] == "track"
    if not np.any(track):
        raise SummaryError("the run has no track frames")
    err = data["tip_error_m"][track].astype(float)
    i_max = int(np.argmax(err))
    idx = np.flatnonzero(track)[i_max]
    model_err = np.linalg.norm(
        np.column_stack([data[f"tip_{a}_m"] - data[f"model_tip_{a}_m"] for a in "xyz"]).astype(float),
        axis=1,
    )
    step = data["step_us"].astype(float)
    statuses: dict[str, int] = {}
    for s in data["status"]:
        statuses[str(s)] = statuses.get(str(s), 0) + 1
    return Summary(
        scenario=run.name,
        rate_hz=run.rate_hz,
        speed_m_s=run.speed_m_s,
        frames=len(step),
        track_frames=int(track.sum()),
        duration_s=float(data["t_s"][-1]),
        tip_error_mean_m=float(err.mean()),
        tip_error_std_m=float(err.std()),
        tip_error_p99_m=float(np.percentile(err, 99)),
        tip_error_max_m=float(err.max()),
        tip_error_max_at_s=float(data["t_s"][idx]),
        tip_error_max_at_m=[float(data[f"tip_{a}_m"][idx]) for a in "xyz"],
        model_error_max_m=float(model_err.max()),
        rcm_dist_max_m=float(data["rcm_dist_m"].astype(float).max()),
        eps_m=eps_m,
        cable_min_m=float(data["q_sdm_m"].min()),
        cable_max_m=float(data["q_sdm_m"].max()),
        step_us_median=float(np.median(step)),
        step_us_p99=float(np.percentile(step, 99)),
        step_us_max=float(step.max()),
        held_frames=int(sum(n for s, n in statuses.items() if s != "solved")),
        statuses=statuses,
        tip_outside_lesion_max_m=float(data["tip_outside_lesion_m"].astype(float).max()),
        coverage_final=float(data["coverage"][-1]) if "coverage" in data else None,
    )
