"""Vehicle processes a ground tool starts: they never outlive the tool.

On Linux the child asks, between fork and exec, for SIGTERM when its parent dies
(PR_SET_PDEATHSIG): a tool stopped by SIGTERM or SIGKILL (a CI timeout, `timeout`, a killed
pytest) leaves no vehicle behind, and the vehicle's SIGTERM handler still packs its logs.
Elsewhere the tools' own `finally` blocks are all there is.
"""
from __future__ import annotations

import signal
import subprocess
import sys

__all__ = ["spawn"]


def _parent_death_signal():
    """prctl, looked up once here: the child between fork and exec must not load libraries."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _parent_death_signal()
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    _PRCTL(_PR_SET_PDEATHSIG, int(signal.SIGTERM))


def spawn(cmd: list[str], **popen) -> subprocess.Popen:
    """subprocess.Popen(cmd, **popen) whose process gets SIGTERM when this one dies."""
    return subprocess.Popen(cmd, preexec_fn=_die_with_parent if _PRCTL is not None else None,
                            **popen)
