# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch conversion of recordings onto a character, in Blender without a UI:

    blender -b [CHARACTER.blend] --python scripts/batch_convert.py -- INPUT... --out DIR
        [--armature NAME] [--mapping PRESET|auto] [--calibrate tpose|npose|none]
        [--worlds auto|shared|per-sensor] [--assign take|auto]
        [--formats blend,bvh,fbx,mdd,pc2,png] [--jobs N] [--force] [--slurm]

INPUT: takes (.mctake), raw captures (file://PATH?protocol=NAME), MVNX, Xsens DOT CSV or
OpenSense folders, or folders of takes/MVNX files (expanded). For each: solve (microcap.convert),
bake onto the character (microcap_blender.bake.bake_motion), write the formats into DIR, named
after the input (microcap_blender.batch.convert_file does all of it; this script only loops).
Without CHARACTER.blend the reference character is used (scripts/make_character.py, cached in
build/character.blend). One bad input is reported and skipped; a summary comes at the end and
the exit code is 1 if any input failed. Outputs newer than their input are kept unless --force.
--jobs N runs N Blender processes (this one and N - 1 more), each taking the next input not yet
taken as it becomes free.

--slurm submits the same conversion to Slurm instead (submit_slurm): DIR/slurm/convert.sbatch,
an array of one task per input (each runs blender -b with the same options on its input and
writes DIR/slurm/logs/task-K.json and task-K.log), then DIR/slurm/summary.sbatch, a job that
runs after the array however its tasks end (--dependency=afterany), gathers the task reports,
writes DIR/summary.json, prints the summary this script prints and fails if an input failed
(its log: DIR/slurm/logs/summary.log). DIR and the inputs must be on a file system the nodes
share; sbatch's own environment variables (SBATCH_PARTITION, SBATCH_TIMELIMIT, SBATCH_ACCOUNT...)
choose where the jobs run. With --jobs N at most N tasks run at once.
"""
import argparse
import json
import os
import shlex
import shutil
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
    p.add_argument("--worlds", default="auto", choices=["auto", "shared", "per-sensor"],
                   help="as microcap convert --worlds: each sensor's own heading (per-sensor) for "
                        "suits without a magnetometer; auto: where the recording says so")
    p.add_argument("--assign", default="take", choices=["take", "auto"],
                   help="take: each input's own sensor assignment; auto: find every sensor's "
                        "segment from the pose and the motion after it (microcap assign --auto; "
                        "an input whose sensors cannot be told apart fails, naming them)")
    p.add_argument("--root-motion", default="foot-contact", choices=["foot-contact", "none"])
    p.add_argument("--formats", default="blend,bvh", help="comma-separated: blend, bvh, fbx, mdd, pc2 (point caches of the "
                   "deformed mesh), png (a contact sheet)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="Blender processes to run (with --slurm: array tasks running at once, default no limit)")
    p.add_argument("--force", action="store_true", help="convert even where the outputs are up to date")
    p.add_argument("--build", default=os.path.join(ROOT, "build", "python"),
                   help="directory holding the built microcap package")
    p.add_argument("--slurm", action="store_true",
                   help="submit an sbatch array (one task per input, logs per task, a summary job "
                        "after) instead of converting here")
    p.add_argument("--share", help=argparse.SUPPRESS)    # a job's inputs (JSON), from the parent
    p.add_argument("--report", metavar="FILE", help="also write the results (per input: status, outputs, "
                   "seconds of work, frames) to FILE as JSON")
    p.add_argument("--label", default="", help=argparse.SUPPRESS)
    p.add_argument("--gather", help=argparse.SUPPRESS)   # the Slurm summary job: its manifest (JSON)
    p.add_argument("--claims", help=argparse.SUPPRESS)   # --jobs: the folder the processes claim inputs in
    args = p.parse_args(argv)
    args.formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    if not args.inputs and not args.share and not args.gather:
        p.error("no INPUT given")
    args.jobs_given = args.jobs is not None
    if args.jobs is None:
        args.jobs = 1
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


def claim(claims, stem):
    """True if this process is the first to take the input of `stem` (a file made exclusively
    in the shared `claims` folder): the --jobs processes take inputs from one list as they
    become free."""
    try:
        os.close(os.open(os.path.join(claims, stem + ".claim"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        return True
    except FileExistsError:
        return False


def run_here(args, pairs, claims=None, label=None, report=None):
    """Converts (input, stem) pairs in this Blender; returns the list of result dicts. claims:
    a folder shared with other processes on the same list (claim()): only the pairs this one
    takes are converted. report: a JSON file rewritten with the results after each input."""
    import bpy
    from microcap_blender import batch, character

    label = args.label if label is None else label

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
    tag = f"{label} " if label else ""

    def save():
        if report:
            with open(report + ".partial", "w") as f:
                json.dump(results, f)
            os.replace(report + ".partial", report)

    if arm is None:
        what = f"no armature named '{args.armature}'" if args.armature else "no armature (or several: name one with --armature)"
        for item, stem in pairs:
            if claims and not claim(claims, stem):
                continue
            print(f"{tag}{item}: FAILED: {what} in {bpy.data.filepath or 'the scene'}", flush=True)
            results.append({"input": item, "stem": stem, "status": "failed", "message": what, "outputs": {}})
        save()
        return results
    failed = done = 0
    skins = {}  # meshes bound for the point caches, once per process
    if claims:
        print(f"{tag}ready on '{arm.name}' (process {os.getpid()}), taking inputs as they come", flush=True)
    for i, (item, stem) in enumerate(pairs, start=1):
        if claims and not claim(claims, stem):
            continue
        done += 1
        head = f"{tag}[{i}/{n}] {item}"
        print(f"{head}: converting onto '{arm.name}'", flush=True)
        try:
            r = batch.convert_file(item, args.out, arm, mapping=args.mapping, calibrate=args.calibrate,
                                   formats=args.formats, force=args.force, root_motion=args.root_motion,
                                   worlds=args.worlds, assign=args.assign, stem=stem, progress=lambda m, head=head: print(f"{head}: {m}", flush=True),
                                   skins=skins)
            entry = {"input": item, "stem": stem, "status": r.status, "outputs": r.outputs, "message": r.message,
                     "skipped_formats": r.skipped_formats, "seconds": round(r.seconds, 2),
                     "frames": r.frames, "warnings": r.warnings, "checks": r.checks}
            for fmt, why in r.skipped_formats.items():
                print(f"{head}: {fmt}: {why}", flush=True)
            if r.status == "skipped":
                print(f"{head}: up to date, skipped ({r.message})", flush=True)
            else:
                print(f"{head}: done in {r.seconds:.1f} s: {', '.join(r.outputs.values())}", flush=True)
                print(f"{head}: checked {'; '.join(r.checks.values())}", flush=True)
        except Exception as exc:  # one bad input must not stop the others
            failed += 1
            message = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
            print(f"{head}: FAILED: {message}", flush=True)
            entry = {"input": item, "stem": stem, "status": "failed", "message": message, "outputs": {}}
        results.append(entry)
        save()
        if claims:
            started = sum(name.endswith(".claim") for name in os.listdir(claims))
            print(f"{tag}overall: {started}/{n} inputs taken by the processes, {done} done here, "
                  f"{failed} failed here", flush=True)
        else:
            print(f"{tag}overall: {i}/{n} inputs processed, {failed} failed", flush=True)
    save()
    return results


def character_file():
    """The .blend the worker processes open: the open file, else the reference character."""
    import bpy

    if bpy.data.filepath:
        return bpy.data.filepath
    from microcap_blender import character
    character.ensure_character_file(DEFAULT_CHARACTER, [os.path.join(ROOT, "scripts", "make_character.py")])
    return DEFAULT_CHARACTER


def worker_command(args, blend, share, report, label, claims=None, out=None):
    """blender -b on `blend` running this script on the pairs in `share` (JSON), writing its
    results to `report`: the options are this run's (--out absolute unless `out` is given)."""
    import bpy

    cmd = [bpy.app.binary_path, "-b", "--factory-startup", blend, "--python",
           os.path.abspath(__file__), "--", "--share", share, "--report", report,
           "--label", label, "--out", os.path.abspath(args.out) if out is None else out, "--mapping", args.mapping,
           "--calibrate", args.calibrate, "--root-motion", args.root_motion, "--worlds", args.worlds,
           "--assign", args.assign,
           "--formats", ",".join(args.formats), "--build", os.path.abspath(args.build)]
    if args.armature:
        cmd += ["--armature", args.armature]
    if args.force:
        cmd.append("--force")
    if claims:
        cmd += ["--claims", claims]
    return cmd


def run_jobs(args, pairs):
    """Converts the pairs in args.jobs Blender processes: this one and args.jobs - 1 started
    here, all taking inputs from the one list as they become free (claim()), so a process that
    starts later or gets shorter takes does more. Returns the results in input order."""
    blend = character_file()
    jobs = min(args.jobs, len(pairs))
    tmp = tempfile.mkdtemp(prefix="microcap-batch-")
    claims = os.path.join(tmp, "claims")
    os.makedirs(claims)
    share_path = os.path.join(tmp, "inputs.json")
    with open(share_path, "w") as f:
        json.dump(pairs, f)
    procs = []
    for k in range(1, jobs):
        report = os.path.join(tmp, f"report{k}.json")
        # --out as the user wrote it (the processes share this one's working directory), so every
        # process names its outputs alike and the summary does not mix path styles.
        cmd = worker_command(args, blend, share_path, report, f"[job {k + 1}/{jobs}]", claims, out=args.out)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append((proc, report))
    print(f"batch_convert: {len(pairs)} inputs on {jobs} Blender processes", flush=True)

    def pump(proc):
        for line in proc.stdout:
            if line.startswith("[job "):
                print(line.rstrip(), flush=True)

    threads = [threading.Thread(target=pump, args=(p,), daemon=True) for p, _ in procs]
    for t in threads:
        t.start()
    results = run_here(args, pairs, claims=claims, label=f"[job 1/{jobs}]")
    codes = []
    for (proc, report), t in zip(procs, threads):
        proc.wait()
        t.join()
        codes.append(proc.returncode)
        try:
            with open(report) as f:
                results += json.load(f)
        except (OSError, ValueError):
            pass
    by_stem = {r.get("stem"): r for r in results}
    ordered = []
    for item, stem in pairs:
        r = by_stem.get(stem)
        if r is None:  # taken by a process that died before reporting it
            bad = [c for c in codes if c not in (0, 1)]
            why = f"ended with code {bad[0]}" if bad else "ended"
            r = {"input": item, "stem": stem, "status": "failed", "outputs": {},
                 "message": f"its Blender process {why} before reporting it"}
        ordered.append(r)
    shutil.rmtree(tmp, ignore_errors=True)
    return ordered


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


def counts(results):
    return {status: sum(r["status"] == status for r in results) for status in ("converted", "skipped", "failed")}


def absolute_input(item):
    """An input as a path the Slurm nodes can open wherever their jobs start."""
    if item.startswith("file://"):
        return item
    return os.path.abspath(item)


def _sbatch(cmd, what):
    """Runs sbatch --parsable; the job id, or None after saying why."""
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        print(f"batch_convert: submitting {what} failed: {exc}", flush=True)
        return None
    if run.returncode != 0:
        print(f"batch_convert: sbatch refused {what} (exit code {run.returncode}): "
              f"{(run.stderr or run.stdout).strip()}", flush=True)
        return None
    job = run.stdout.strip().split(";")[0]
    if not job.isdigit():
        print(f"batch_convert: sbatch gave no job id for {what}: {run.stdout.strip()!r}", flush=True)
        return None
    return job


def _shell_word(word):
    """`word` quoted for bash, with @K@ and @N@ left to expand to the task's $K and $N."""
    if "@K@" not in word and "@N@" not in word:
        return shlex.quote(word)
    for c in "\\\"$`":
        word = word.replace(c, "\\" + c)
    return '"' + word.replace("@K@", "${K}").replace("@N@", "${N}") + '"'


def directives(**options):
    """#SBATCH lines for the options whose values hold no white space (those go on sbatch's
    command line only)."""
    return "".join(f"#SBATCH --{k}={v}\n" for k, v in options.items() if not any(c.isspace() for c in str(v)))


def submit_slurm(args, pairs):
    """Writes DIR/slurm/convert.sbatch (a job array, one task per input) and
    DIR/slurm/summary.sbatch (the summary job, after the array) and submits both (module
    docstring). Returns 0 once both are submitted, 2 when they could not be."""
    import bpy

    sbatch = shutil.which("sbatch")
    if sbatch is None:
        print("batch_convert: --slurm needs Slurm's sbatch, and there is no sbatch on PATH "
              f"({os.environ.get('PATH', '')}): run this on a Slurm login node (Debian: apt-get install "
              "slurm-client), or convert here without --slurm", flush=True)
        return 2
    if not pairs:
        print("batch_convert: --slurm: no input to convert", flush=True)
        return 2
    out = os.path.abspath(args.out)
    slurm_dir = os.path.join(out, "slurm")
    logs = os.path.join(slurm_dir, "logs")
    shares = os.path.join(slurm_dir, "inputs")
    os.makedirs(logs, exist_ok=True)
    os.makedirs(shares, exist_ok=True)
    for old in os.listdir(logs):  # a report left by an earlier run must not count for this one
        if old.startswith("task-") or old.startswith("summary"):
            os.remove(os.path.join(logs, old))
    for old in os.listdir(shares):
        os.remove(os.path.join(shares, old))
    summary_path = os.path.join(out, "summary.json")
    if os.path.exists(summary_path):
        os.remove(summary_path)
    blend = character_file()
    n = len(pairs)
    tasks = []
    for k, (item, stem) in enumerate(pairs):
        share = os.path.join(shares, f"task-{k}.json")
        with open(share, "w") as f:
            json.dump([[absolute_input(item), stem]], f)
        tasks.append({"task": k, "input": item, "share": share,
                      "report": os.path.join(logs, f"task-{k}.json"),
                      "log": os.path.join(logs, f"task-{k}.log")})
    # The task's command, with its number filled in by the shell from SLURM_ARRAY_TASK_ID.
    cmd = worker_command(args, blend, os.path.join(shares, "task-@K@.json"),
                         os.path.join(logs, "task-@K@.json"), "[task @N@/%d]" % n)
    line = " ".join(_shell_word(c) for c in cmd)
    throttle = f"%{args.jobs}" if args.jobs_given else ""
    convert_script = os.path.join(slurm_dir, "convert.sbatch")
    with open(convert_script, "w") as f:
        f.write(f"""#!/bin/bash
# Written by MicroCap's scripts/batch_convert.py --slurm: one array task per input (the task's
# inputs: inputs/task-K.json; its report and log: logs/task-K.json, logs/task-K.log).
#SBATCH --job-name=microcap-convert
#SBATCH --array=0-{n - 1}{throttle}
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
{directives(output=f"{logs}/task-%a.log", chdir=out)}set -u
K=${{SLURM_ARRAY_TASK_ID:?not run as a Slurm array task}}
N=$((K + 1))
echo "microcap batch task $N/{n} (array job ${{SLURM_ARRAY_JOB_ID:-?}}) on $(hostname)"
exec {line}
""")
    manifest = os.path.join(slurm_dir, "manifest.json")
    with open(manifest, "w") as f:
        json.dump({"out": out, "submitted": time.time(), "tasks": tasks}, f, indent=1)
    gather = [bpy.app.binary_path, "-b", "--factory-startup", "--python", os.path.abspath(__file__), "--",
              "--gather", manifest, "--out", out, "--build", os.path.abspath(args.build)]
    summary_script = os.path.join(slurm_dir, "summary.sbatch")
    with open(summary_script, "w") as f:
        f.write(f"""#!/bin/bash
# Written by MicroCap's scripts/batch_convert.py --slurm: gathers the array's task reports into
# {summary_path} and prints the batch summary; fails if an input failed.
#SBATCH --job-name=microcap-summary
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
{directives(output=f"{logs}/summary.log", chdir=out)}exec {" ".join(shlex.quote(c) for c in gather)}
""")
    # The paths go on the command line too: a directive cannot hold a path with a space.
    array_job = _sbatch([sbatch, "--parsable", f"--output={logs}/task-%a.log", f"--chdir={out}",
                         convert_script], convert_script)
    if array_job is None:
        return 2
    summary_job = _sbatch([sbatch, "--parsable", f"--dependency=afterany:{array_job}",
                           f"--output={logs}/summary.log", f"--chdir={out}", summary_script], summary_script)
    if summary_job is None:
        print(f"batch_convert: the array job {array_job} is submitted, but without its summary job "
              f"(scancel {array_job} to withdraw it)", flush=True)
        return 2
    with open(manifest, "w") as f:
        json.dump({"out": out, "submitted": time.time(), "array_job": array_job, "summary_job": summary_job,
                   "tasks": tasks}, f, indent=1)
    print(f"batch_convert: submitted {n} inputs to Slurm: array job {array_job} ({n} tasks"
          f"{f', at most {args.jobs} at once' if throttle else ''}), summary job {summary_job} after it", flush=True)
    print(f"batch_convert: scripts {convert_script}, {summary_script}", flush=True)
    print(f"batch_convert: logs in {logs}/ (task-K.log and task-K.json per input, summary.log); "
          f"the summary will be {summary_path}", flush=True)
    print(f"batch_convert: follow with: squeue -j {array_job},{summary_job}", flush=True)
    return 0


def gather_slurm(manifest_path):
    """The Slurm summary job: the task reports named in the manifest (a task that left none
    counts as failed, pointing at its log) -> DIR/summary.json and the summary. Exit code 1 if
    an input failed."""
    with open(manifest_path) as f:
        manifest = json.load(f)
    results = []
    for task in manifest["tasks"]:
        try:
            with open(task["report"]) as f:
                got = json.load(f)
            for r in got:  # the task saw the absolute path; report the input as it was given
                r["input"] = task["input"]
            results += got
        except (OSError, ValueError) as exc:
            why = "left no report" if isinstance(exc, OSError) else f"left an unreadable report ({exc})"
            results.append({"input": task["input"], "status": "failed", "outputs": {},
                            "message": f"its Slurm task {task['task']} {why}: see {task['log']}"})
    seconds = time.time() - float(manifest.get("submitted", time.time()))
    c = counts(results)
    data = {"inputs": len(results), "converted": c["converted"], "up_to_date": c["skipped"],
            "failed": c["failed"], "seconds": round(seconds, 1),
            "array_job": manifest.get("array_job"), "summary_job": manifest.get("summary_job"),
            "results": results}
    path = os.path.join(manifest["out"], "summary.json")
    with open(path + ".partial", "w") as f:
        json.dump(data, f, indent=1)
    os.replace(path + ".partial", path)
    code = summary(results, seconds)
    print(f"batch_convert: summary written to {path}", flush=True)
    return code


def main(argv):
    args = parse(argv)
    setup_paths(args.build)
    if args.gather:
        return gather_slurm(args.gather)
    start = time.monotonic()
    if args.share:
        with open(args.share) as f:
            pairs = [tuple(p) for p in json.load(f)]
        results = run_here(args, pairs, claims=args.claims, report=args.report)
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
    if args.report:
        with open(args.report, "w") as f:
            json.dump(results, f, indent=1)
    return summary(results, time.monotonic() - start)


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    sys.exit(main(argv))
