"""pybullet, imported once without the build-time banner its C extension prints on stderr.

pybullet's module initialisation prints "pybullet build time: ..." on the
process's standard error, before any log line, on every command that loads
the simulator. The first import happens here with file descriptor 2 on
/dev/null; every later ``import pybullet`` gets the loaded module. Nothing
else is said during that import.
"""

from __future__ import annotations

import os
import sys


def _import_quietly():
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return pybullet


pybullet = _import_quietly()
