"""Figures without a display: matplotlib loaded on first use (it costs ~0.5 s to import), PNGs
written atomically like every other file."""

from __future__ import annotations

import io

from oxe_pipeline.core import files


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend, imported on first use."""
    import matplotlib  # lazily: keeps `oxe --help` and the stream's start fast

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str, dpi: int = 110) -> str:
    """Render ``fig`` as PNG into ``path`` (atomically; folders created), close it; returns path."""
    files.makedirs(files.dirname(path) or ".")  # a URL's folder is no local folder
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    pyplot().close(fig)
    files.write_bytes_atomically(path, buf.getvalue())
    return path
