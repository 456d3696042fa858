"""Import pybullet without its 'pybullet build time' banner on stderr.

The banner would be the first line of every CLI error message; sdv promises one line.
"""

from __future__ import annotations

import os
import sys


def _import():
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


pb = _import()
