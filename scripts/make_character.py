# SPDX-License-Identifier: GPL-3.0-or-later
"""Makes MicroCap's reference character: the H-Anim LOA-1 armature and a skinned mannequin
(addon/microcap_blender/character.py says what it is made of).

    blender -b --factory-startup --python scripts/make_character.py -- --out build/character.blend [--force]

The .blend is a cache: it is rebuilt only when it is missing or older than this script,
character.py, armature.py or the rig file (rigs/hanim/loa1.json), or with --force.
The microcap package is taken from --build (default build/python beside this script).
"""
import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def setup_paths(build):
    for p in (os.path.join(ROOT, "addon"), os.path.abspath(build)):
        if p not in sys.path:
            sys.path.insert(0, p)


def main(argv):
    parser = argparse.ArgumentParser(prog="make_character.py")
    parser.add_argument("--out", default=os.path.join(ROOT, "build", "character.blend"))
    parser.add_argument("--build", default=os.path.join(ROOT, "build", "python"),
                        help="directory holding the built microcap package")
    parser.add_argument("--force", action="store_true", help="rebuild even if the cache is fresh")
    args = parser.parse_args(argv)
    setup_paths(args.build)
    from microcap_blender import character

    built = character.ensure_character_file(args.out, extra_sources=[os.path.abspath(__file__)],
                                            force=args.force)
    print(f"make_character: {'wrote' if built else 'up to date:'} {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    sys.exit(main(argv))
