"""`warp_notice_filtered()`: importing `mujoco.mjx` prints "Failed to import warp: ..." on
stdout (and "Failed to import mujoco_warp") when NVIDIA Warp, an optional MJX backend this
project does not use, is absent; the context drops those lines and passes any other output
through."""

from __future__ import annotations

import contextlib
import io
import sys


@contextlib.contextmanager
def warp_notice_filtered():
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            yield
    finally:
        for line in buf.getvalue().splitlines(keepends=True):
            if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
                sys.stdout.write(line)
