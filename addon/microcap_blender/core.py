# SPDX-License-Identifier: GPL-3.0-or-later
"""THE ONE IMPORT of MicroCap's native package. Every other module of the add-on gets it here:

    from .core import require
    microcap = require()          # the package, or CoreUnavailable saying why it is missing

Where it comes from:
  1. bundled: a `microcap` package inside this add-on (addon/microcap_blender/microcap/, put
     there when the add-on is packaged), imported as `from . import microcap`;
  2. development: a `microcap` package on sys.path (build/python, e.g. tests/blender's runner).
If neither imports, `error` keeps why (the exception text of each attempt) for the preferences
panel to show, and require() raises CoreUnavailable with it.
"""
from __future__ import annotations

import importlib.util
import os

microcap = None          # the package once imported
source = None            # "bundled" or "sys.path"
error = None             # why it could not be imported (text), or None

_bundled_dir = os.path.join(os.path.dirname(__file__), "microcap")


class CoreUnavailable(ImportError):
    """MicroCap's native package could not be imported; the message says why."""


def _load():
    global microcap, source, error
    attempts = []
    if os.path.isdir(_bundled_dir) and importlib.util.find_spec(f"{__package__}.microcap") is not None:
        try:
            from . import microcap as bundled  # noqa: F401  (inside the add-on)
            microcap, source, error = bundled, "bundled", None
            return
        except Exception as exc:  # ImportError, or a broken build raising something else
            attempts.append(f"bundled package {_bundled_dir}: {type(exc).__name__}: {exc}")
    try:
        import microcap as installed
        microcap, source, error = installed, "sys.path", None
        return
    except Exception as exc:
        attempts.append(f"`import microcap` from sys.path: {type(exc).__name__}: {exc}")
    microcap, source = None, None
    error = "; ".join(attempts) + (" (build it with scripts/setup.sh and put build/python on "
                                   "sys.path, or install a packaged add-on that bundles it)")


def require():
    """The microcap package; CoreUnavailable (with the recorded reason) when it is missing."""
    if microcap is None:
        _load()  # a later call may succeed once sys.path was fixed
    if microcap is None:
        raise CoreUnavailable(f"MicroCap's native package is not available: {error}")
    return microcap


_load()
