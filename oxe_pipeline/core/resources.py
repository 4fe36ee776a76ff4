"""What this process costs: resident memory now and at its peak (Linux /proc)."""

from __future__ import annotations

import os


def process_rss_mb(field: str = "VmRSS") -> float:
    """Resident memory of this process in MB (Linux /proc): ``VmRSS`` now, ``VmHWM`` the peak.

    (The peak is read from VmHWM, not getrusage's ru_maxrss, which survives exec and so reports
    a forking parent's memory for a fresh child.)"""
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def peak_rss_mb() -> float:
    """Peak resident memory of this process in MB."""
    return process_rss_mb("VmHWM")
