"""What a process costs (core/resources.py), on Linux and where there is no /proc."""

from __future__ import annotations

import builtins
import math

from oxe_pipeline.core import resources


def test_on_linux_the_peak_is_at_least_the_current_size():
    now, peak = resources.process_rss_mb(), resources.peak_rss_mb()
    assert 10 < now <= peak < 1e6


def test_without_proc_the_figures_come_from_getrusage_and_psutil(monkeypatch):
    """macOS and Windows have no /proc: `oxe mix sample` and the demo still get figures."""
    linux_now, linux_peak = resources.process_rss_mb(), resources.peak_rss_mb()
    real_open = builtins.open

    def no_proc(path, *args, **kwargs):
        if str(path).startswith("/proc/"):
            raise FileNotFoundError(path)
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", no_proc)
    now, peak = resources.process_rss_mb(), resources.peak_rss_mb()
    # psutil reads /proc itself on Linux, so here the current size has no source: NaN, no error
    assert math.isnan(now) or abs(now - linux_now) < 0.5 * linux_now
    assert math.isfinite(peak) and peak >= 0.5 * linux_peak  # getrusage's, in MB
