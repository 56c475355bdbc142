# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch conversion of recordings onto a character, in Blender without a UI:

    blender -b [CHARACTER.blend] --python scripts/batch_convert.py -- INPUT... --out DIR
        [--armature NAME] [--mapping PRESET|auto] [--calibrate tpose|npose|none]
        [--formats blend,bvh,fbx,mdd,png] [--jobs N] [--force]

INPUT: takes (.mctake), raw captures (file://PATH?protocol=NAME), MVNX, Xsens DOT CSV or
OpenSense folders, or folders of takes/MVNX files (expanded). For each: solve (microcap.convert),
bake onto the character (microcap_blender.bake.bake_motion), write the formats into DIR, named
after the input (microcap_blender.batch.convert_file does all of it; this script only loops).
Without CHARACTER.blend the reference character is used (scripts/make_character.py, cached in
build/character.blend). One bad input is reported and skipped; a summary comes at the end and
the exit code is 1 if any input failed. Outputs newer than their input are kept unless --force.
--jobs N runs N Blender processes, each converting a share of the inputs.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_CHARACTER = os.path.join(ROOT, "build", "character.blend")


def parse(argv):
    p = argparse.ArgumentParser(prog="batch_convert.py",
                                description="Convert recordings onto a character (run inside blender -b).")
    p.add_argument("inputs", nargs="*", metavar="INPUT")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--armature", metavar="NAME", help="the armature object to bake onto (default: the "
                   "reference character, or the file's only armature)")
    p.add_argument("--mapping", default="auto", metavar="PRESET|auto")
    p.add_argument("--calibrate", default="tpose", choices=["tpose", "npose", "none"])
    p.add_argument("--root-motion", default="foot-contact", choices=["foot-contact", "none"])
    p.add_argument("--formats", default="blend,bvh", help="comma-separated: blend, bvh, fbx, mdd, png")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="Blender processes to run")
    p.add_argument("--force", action="store_true", help="convert even where the outputs are up to date")
    p.add_argument("--build", default=os.path.join(ROOT, "build", "python"),
                   help="directory holding the built microcap package")
    p.add_argument("--slurm", action="store_true",
                   help="submit an sbatch array (one task per input, logs per task, a summary job "
                        "after) instead of converting here")
    p.add_argument("--share", help=argparse.SUPPRESS)    # a job's inputs (JSON), from the parent
    p.add_argument("--report", help=argparse.SUPPRESS)   # where a job writes its results (JSON)
    p.add_argument("--label", default="", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    args.formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    if not args.inputs and not args.share:
        p.error("no INPUT given")
    if args.jobs < 1:
        p.error("--jobs must be at least 1")
    return args


def setup_paths(build):
    for path in (os.path.join(ROOT, "addon"), os.path.abspath(build)):
        if path not in sys.path:
            sys.path.insert(0, path)


def unique_stems(items):
    from microcap_blender.batch import output_stem

    seen, out = {}, []
    for item in items:
        stem = output_stem(item)
        n = seen.get(stem, 0) + 1
        seen[stem] = n
        out.append(stem if n == 1 else f"{stem}_{n}")
    return out


def load_reference_character(build):
    """Empties the start-up scene and appends the reference character from the cache."""
    import bpy
    from microcap_blender import character

    if character.ensure_character_file(DEFAULT_CHARACTER, [os.path.join(ROOT, "scripts", "make_character.py")]):
        print(f"batch_convert: made the reference character {DEFAULT_CHARACTER}", flush=True)
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    with bpy.data.libraries.load(DEFAULT_CHARACTER, link=False) as (src, dst):
        dst.objects = list(src.objects)
    for obj in dst.objects:
        bpy.context.scene.collection.objects.link(obj)
    return DEFAULT_CHARACTER


def run_here(args, pairs):
    """Converts (input, stem) pairs in this Blender; returns the list of result dicts."""
    import bpy
    from microcap_blender import batch, character

    if not bpy.data.filepath and not args.armature:
        load_reference_character(args.build)
    arm = character.find_character(args.armature)
    if arm is not None:
        # A character file written as a library (build/character.blend) holds the objects
        # without a scene: link them, so the saved .blend files keep them.
        scene = bpy.context.scene
        for obj in [arm] + list(arm.children):
            if obj.name not in scene.objects:
                scene.collection.objects.link(obj)
    results = []
    n = len(pairs)
    tag = f"{args.label} " if args.label else ""
    if arm is None:
        what = f"no armature named '{args.armature}'" if args.armature else "no armature (or several: name one with --armature)"
        for item, _ in pairs:
            print(f"{tag}{item}: FAILED: {what} in {bpy.data.filepath or 'the scene'}", flush=True)
            results.append({"input": item, "status": "failed", "message": what, "outputs": {}})
        return results
    failed = 0
    for i, (item, stem) in enumerate(pairs, start=1):
        head = f"{tag}[{i}/{n}] {item}"
        print(f"{head}: converting onto '{arm.name}'", flush=True)
        try:
            r = batch.convert_file(item, args.out, arm, mapping=args.mapping, calibrate=args.calibrate,
                                   formats=args.formats, force=args.force, root_motion=args.root_motion,
                                   stem=stem, progress=lambda m, head=head: print(f"{head}: {m}", flush=True))
            entry = {"input": item, "status": r.status, "outputs": r.outputs, "message": r.message,
                     "skipped_formats": r.skipped_formats, "seconds": round(r.seconds, 2),
                     "frames": r.frames, "warnings": r.warnings}
            for fmt, why in r.skipped_formats.items():
                print(f"{head}: {fmt}: {why}", flush=True)
            if r.status == "skipped":
                print(f"{head}: up to date, skipped ({r.message})", flush=True)
            else:
                print(f"{head}: done in {r.seconds:.1f} s: {', '.join(r.outputs.values())}", flush=True)
        except Exception as exc:  # one bad input must not stop the others
            failed += 1
            message = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
            print(f"{head}: FAILED: {message}", flush=True)
            entry = {"input": item, "status": "failed", "message": message, "outputs": {}}
        results.append(entry)
        print(f"{tag}overall: {i}/{n} inputs processed, {failed} failed", flush=True)
    return results


def run_jobs(args, pairs):
    """Runs args.jobs Blender processes, each on a share of the pairs; returns all results."""
    import bpy

    character_file = bpy.data.filepath
    if not character_file:
        setup_paths(args.build)
        from microcap_blender import character
        character.ensure_character_file(DEFAULT_CHARACTER, [os.path.join(ROOT, "scripts", "make_character.py")])
        character_file = DEFAULT_CHARACTER
    jobs = min(args.jobs, len(pairs))
    tmp = tempfile.mkdtemp(prefix="microcap-batch-")
    procs = []
    for k in range(jobs):
        share = pairs[k::jobs]
        share_path = os.path.join(tmp, f"share{k}.json")
        report = os.path.join(tmp, f"report{k}.json")
        with open(share_path, "w") as f:
            json.dump(share, f)
        cmd = [bpy.app.binary_path, "-b", "--factory-startup", character_file, "--python",
               os.path.abspath(__file__), "--", "--share", share_path, "--report", report,
               "--label", f"[job {k + 1}/{jobs}]", "--out", args.out, "--mapping", args.mapping,
               "--calibrate", args.calibrate, "--root-motion", args.root_motion,
               "--formats", ",".join(args.formats), "--build", args.build]
        if args.armature:
            cmd += ["--armature", args.armature]
        if args.force:
            cmd.append("--force")
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append((proc, report, share))
    print(f"batch_convert: {len(pairs)} inputs on {jobs} Blender processes", flush=True)

    def pump(proc):
        for line in proc.stdout:
            if line.startswith("[job "):
                print(line.rstrip(), flush=True)

    threads = [threading.Thread(target=pump, args=(p,), daemon=True) for p, _, _ in procs]
    for t in threads:
        t.start()
    results = []
    for (proc, report, share), t in zip(procs, threads):
        proc.wait()
        t.join()
        try:
            with open(report) as f:
                results += json.load(f)
        except (OSError, ValueError):
            results += [{"input": item, "status": "failed", "outputs": {},
                         "message": f"its Blender process ended with code {proc.returncode} before reporting"}
                        for item, _ in share]
    return results


def summary(results, seconds):
    ok = [r for r in results if r["status"] == "converted"]
    skipped = [r for r in results if r["status"] == "skipped"]
    failed = [r for r in results if r["status"] == "failed"]
    print("", flush=True)
    print(f"batch_convert summary: {len(ok)} converted, {len(skipped)} up to date, {len(failed)} failed "
          f"({len(results)} inputs, {seconds:.1f} s)")
    for r in results:
        if r["status"] == "failed":
            print(f"  FAILED     {r['input']}: {r['message']}")
        else:
            outs = ", ".join(r.get("outputs", {}).values())
            print(f"  {r['status']:<10} {r['input']} -> {outs}")
    sys.stdout.flush()
    return 1 if failed else 0


def submit_slurm(args, pairs):
    print("batch_convert: --slurm is not available yet", flush=True)
    return 2


def main(argv):
    args = parse(argv)
    setup_paths(args.build)
    start = time.monotonic()
    if args.share:
        with open(args.share) as f:
            pairs = [tuple(p) for p in json.load(f)]
        results = run_here(args, pairs)
        with open(args.report, "w") as f:
            json.dump(results, f)
        return 1 if any(r["status"] == "failed" for r in results) else 0
    from microcap_blender import batch

    items = batch.expand_inputs(args.inputs)
    bad = [f for f in args.formats if f not in batch.FORMATS]
    if bad:
        print(f"batch_convert: unknown format(s) {', '.join(bad)} (expected {', '.join(batch.FORMATS)})", flush=True)
        return 2
    pairs = list(zip(items, unique_stems(items)))
    os.makedirs(args.out, exist_ok=True)
    if args.slurm:
        return submit_slurm(args, pairs)
    print(f"batch_convert: {len(pairs)} inputs -> {args.out} ({', '.join(args.formats)})", flush=True)
    if args.jobs > 1 and len(pairs) > 1:
        results = run_jobs(args, pairs)
    else:
        results = run_here(args, pairs)
    return summary(results, time.monotonic() - start)


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    sys.exit(main(argv))
