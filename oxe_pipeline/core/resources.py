"""What this process costs: resident memory now and at its peak (Linux /proc; elsewhere the
peak from getrusage and the current size from psutil, or NaN)."""

from __future__ import annotations

import os
import sys


def process_rss_mb(field: str = "VmRSS") -> float:
    """Resident memory of this process in MB: ``VmRSS`` now, ``VmHWM`` the peak (Linux /proc).

    (On Linux the peak is read from VmHWM, not getrusage's ru_maxrss, which survives exec and so
    reports a forking parent's memory for a fresh child.) Without /proc (macOS, Windows): the
    peak from ``resource.getrusage`` and the current size from psutil; NaN when neither is
    there."""
    try:
        with open(f"/proc/{os.getpid()}/status") as f:
            for line in f:
                if line.startswith(f"{field}:"):
                    return int(line.split()[1]) / 1024
        return float("nan")
    except OSError:
        return _without_proc(field)


def _without_proc(field: str) -> float:
    if field == "VmHWM":
        try:
            import resource
        except ImportError:  # Windows
            return _psutil_rss()
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / (1 << 20) if sys.platform == "darwin" else peak / 1024  # bytes on macOS
    return _psutil_rss()


def _psutil_rss() -> float:
    try:
        import psutil

        return psutil.Process().memory_info().rss / (1 << 20)
    except Exception:  # no psutil, or none of its sources on this system
        return float("nan")


def peak_rss_mb() -> float:
    """Peak resident memory of this process in MB."""
    return process_rss_mb("VmHWM")
