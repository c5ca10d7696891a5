"""The figures of a run (headless simulation or recording) from its ``frames.csv`` columns."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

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
        ]
        w = max(len(k) for k, _ in rows)
        line = "-" * (w + 3 + max(len(v) for _, v in rows))
        return "\n".join([line, *(f"{k:<{w}} | {v}" for k, v in rows), line])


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
    )
