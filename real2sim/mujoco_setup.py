"""MuJoCo imported the one way real2sim uses it: offscreen GL chosen, warnings kept in the process.

MuJoCo's default warning handler appends to MUJOCO_LOG.TXT in the current directory, i.e. in the
user's folder; real2sim counts warnings from MjData.warning (report.json) and sends the text to
the `real2sim.mujoco` logger instead.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger("real2sim.mujoco")
_configured = False


def load_mujoco():
    """The mujoco module, with MUJOCO_GL defaulting to osmesa and no MUJOCO_LOG.TXT written."""
    global _configured
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    import mujoco

    if not _configured:
        mujoco.set_mju_user_warning(lambda message: log.warning("%s", message))
        _configured = True
    return mujoco
