"""How a job's progress reads: one spelling of an ETA for `cw status`, `cw-server evaluate`
and `cw-server batch` (the `eta_s` of a job's progress, cw_server.eval.progress)."""
from __future__ import annotations


def format_eta(seconds: float | None) -> str:
    """'ETA 3m05s' ('ETA -' before the first episode of this run was timed)."""
    if seconds is None:
        return "ETA -"
    hours, rest = divmod(int(round(seconds)), 3600)
    minutes, seconds = divmod(rest, 60)
    return f"ETA {hours}h{minutes:02d}m" if hours else f"ETA {minutes}m{seconds:02d}s"
