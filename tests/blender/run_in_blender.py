# SPDX-License-Identifier: GPL-3.0-or-later
"""Runs the Blender test suite with pytest inside Blender's own Python:

    blender -b --factory-startup --python-exit-code 1 --python tests/blender/run_in_blender.py -- \
        --build build/python [--junitxml FILE] tests/blender

Blender's exit code is pytest's: non-zero when a test fails.
"""
import argparse
import os
import sys

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
parser = argparse.ArgumentParser(prog="run_in_blender.py")
parser.add_argument("--build", required=True, help="directory holding the built microcap package")
parser.add_argument("--junitxml")
parser.add_argument("paths", nargs="*", default=[os.path.dirname(__file__)])
args = parser.parse_args(argv)

sys.path.insert(0, os.path.abspath(args.build))
try:
    import pytest
except ImportError as exc:
    print(f"run_in_blender.py: pytest is not importable from Blender's Python ({exc}); "
          f"install python3-pytest for Python {sys.version.split()[0]}")
    sys.exit(2)

pytest_args = ["-q", "-rs", "-p", "no:cacheprovider", *args.paths]
if os.environ.get("MICROCAP_TEST_OUTPUT"):  # print what the tests print (their figures)
    pytest_args.append("-s")
if args.junitxml:
    pytest_args.append(f"--junitxml={args.junitxml}")
code = int(pytest.main(pytest_args))
sys.stdout.flush()
# Blender turns an uncaught exception into --python-exit-code; a plain sys.exit keeps pytest's code.
sys.exit(code)
