"""The `oxe` command line run in a subprocess, as a user runs it (exit code, stdout, stderr)."""

import subprocess
import sys

OXE = [sys.executable, "-m", "oxe_pipeline.app.cli"]


def oxe(*args: str, **kwargs) -> subprocess.CompletedProcess:
    """Run ``oxe ARGS...``; returns the finished process with text stdout/stderr captured.
    Keyword arguments go to ``subprocess.run`` (e.g. ``check=True``, ``env=...``)."""
    return subprocess.run([*OXE, *args], capture_output=True, text=True, **kwargs)
