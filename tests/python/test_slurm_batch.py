# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch conversion past one machine: `batch_convert.py --slurm` on a one-node Slurm cluster
started here from Debian's packages (munge, slurmctld, slurmd; scripts/setup.sh installs them).

The cluster lives in a temporary folder: its own munge key and socket, a slurm.conf naming this
host as the only node (CPUs as nproc says, little memory, no cgroups: proctrack/linuxproc and
task/none, so it runs in a chroot without systemd too), state and spool folders, free ports.
The daemons run in the foreground as children of this test and are stopped afterwards, with
anything the jobs left running. Three short simulated takes go through --slurm; the test waits
for the summary job and checks the three outputs, the per-task logs and DIR/summary.json.

Skipped, saying why, when the daemons cannot run here: not root, a package missing, a daemon
that does not come up (its log is printed), or the sanitized run (Blender cannot load the
sanitized module; the release run does this)."""
import json
import os
import shutil
import signal
import socket
import subprocess
import time

import pytest

import microcap

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BUILD = os.path.dirname(os.path.dirname(os.path.abspath(microcap.__file__)))
TOOLS = ("mungekey", "munged", "slurmctld", "slurmd", "sbatch", "scontrol", "sinfo", "squeue", "scancel")


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tail(path, lines=15):
    try:
        with open(path, errors="replace") as f:
            return "".join(f.readlines()[-lines:])
    except OSError:
        return f"({path} was not written)"


class Cluster:
    """munged, slurmctld and slurmd in `base`; env: what the clients need (SLURM_CONF)."""

    def __init__(self, base):
        self.base = str(base)
        self.procs = []
        self.node = socket.gethostname().split(".")[0]
        self.env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "ASAN_OPTIONS", "UBSAN_OPTIONS")}
        self.conf = os.path.join(self.base, "slurm.conf")
        self.env["SLURM_CONF"] = self.conf
        self.env["PATH"] = self.env.get("PATH", "/usr/bin:/bin") + ":/usr/sbin:/sbin"  # the daemons
        for k in [k for k in self.env if k.startswith(("SLURM_", "SBATCH_", "SALLOC_", "SRUN_")) and k != "SLURM_CONF"]:
            del self.env[k]  # running inside another Slurm job must not leak into this cluster

    def path(self, *parts):
        return os.path.join(self.base, *parts)

    def spawn(self, name, cmd):
        log = open(self.path("log", f"{name}.out"), "w")
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()
        self.procs.append((name, proc))
        return proc

    def start(self):
        """Starts the daemons; returns None, or why the cluster could not start."""
        for d in ("munge", "state", "spool", "log", "jobs"):
            os.makedirs(self.path(d), exist_ok=True)
        os.chmod(self.base, 0o755)
        os.chmod(self.path("munge"), 0o755)  # munged: clients need to reach its socket
        key = self.path("munge", "munge.key")
        made = subprocess.run(["mungekey", "--create", f"--keyfile={key}"], capture_output=True, text=True,
                              env=self.env)
        if made.returncode != 0:
            return f"mungekey could not make a key: {made.stderr.strip()}"
        sock = self.path("munge", "munge.socket")
        munged = self.spawn("munged", ["munged", "--foreground", "--force", f"--key-file={key}",
                                       f"--socket={sock}", f"--pid-file={self.path('munge', 'munged.pid')}",
                                       f"--log-file={self.path('log', 'munged.log')}",
                                       f"--seed-file={self.path('munge', 'munged.seed')}"])
        if not self.wait(lambda: os.path.exists(sock), 10, munged):
            return f"munged did not start:\n{tail(self.path('log', 'munged.out'))}{tail(self.path('log', 'munged.log'))}"
        cpus = len(os.sched_getaffinity(0))
        with open(self.conf, "w") as f:
            f.write(f"""ClusterName=microcap-test
SlurmctldHost={self.node}(127.0.0.1)
SlurmctldPort={free_port()}
SlurmdPort={free_port()}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={sock}
StateSaveLocation={self.path('state')}
SlurmdSpoolDir={self.path('spool')}
SlurmctldPidFile={self.path('slurmctld.pid')}
SlurmdPidFile={self.path('slurmd.pid')}
SlurmctldLogFile={self.path('log', 'slurmctld.log')}
SlurmdLogFile={self.path('log', 'slurmd.log')}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MailProg=/bin/true
ReturnToService=2
SlurmctldTimeout=30
SlurmdTimeout=30
MinJobAge=600
NodeName={self.node} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=256 State=UNKNOWN
PartitionName=microcap Nodes={self.node} Default=YES MaxTime=INFINITE State=UP
""")
        ctld = self.spawn("slurmctld", ["slurmctld", "-D", "-f", self.conf])
        if not self.wait(lambda: self.query(["scontrol", "ping"]).find("UP") >= 0, 30, ctld):
            return f"slurmctld did not come up:\n{tail(self.path('log', 'slurmctld.out'))}"
        slurmd = self.spawn("slurmd", ["slurmd", "-D", "-f", self.conf, "-N", self.node])
        if not self.wait(lambda: self.query(["sinfo", "-h", "-n", self.node, "-o", "%T"]).strip()
                         in ("idle", "mixed", "allocated"), 60, slurmd):
            return (f"slurmd did not register node {self.node} (sinfo: "
                    f"{self.query(['sinfo', '-h', '-o', '%T %E']).strip() or 'nothing'}):\n"
                    f"{tail(self.path('log', 'slurmd.out'))}")
        return None

    def query(self, cmd):
        try:
            return subprocess.run(cmd, capture_output=True, text=True, env=self.env, timeout=20).stdout
        except (OSError, subprocess.TimeoutExpired):
            return ""

    @staticmethod
    def wait(ready, seconds, proc=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if ready():
                return True
            if proc is not None and proc.poll() is not None:
                return False
            time.sleep(0.3)
        return ready()

    def job(self, job_id):
        """{field: value} of `scontrol show job` for one job (the first record)."""
        out = self.query(["scontrol", "-o", "show", "job", str(job_id)])
        first = out.splitlines()[0] if out.strip() else ""
        return dict(part.split("=", 1) for part in first.split() if "=" in part)

    def stop(self):
        """Cancels what is left, stops the daemons (newest first) and any process the jobs
        started that outlived them (found by this cluster's SLURM_CONF in its environment)."""
        if any(proc.poll() is None for _, proc in self.procs):
            self.query(["scancel", "--full", "--user", "root"])
            self.wait(lambda: not self.query(["squeue", "-h"]).strip(), 30)
        for name, proc in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)
        mark = f"SLURM_CONF={self.conf}".encode()
        for pid in [int(p) for p in os.listdir("/proc") if p.isdigit() and int(p) != os.getpid()]:
            try:
                with open(f"/proc/{pid}/environ", "rb") as f:
                    if mark in f.read().split(b"\0"):
                        os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    if "build-sanitize" in BUILD or "asan" in os.environ.get("LD_PRELOAD", ""):
        pytest.skip("the sanitized run: Blender cannot load the sanitized module (the release Python "
                    "suite converts through Slurm)")
    if os.geteuid() != 0:
        pytest.skip("starting munged, slurmctld and slurmd as this test does needs root")
    missing = [t for t in TOOLS if shutil.which(t, path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin") is None]
    if missing:
        pytest.skip(f"Slurm/munge not installed ({', '.join(missing)} missing): apt-get install "
                    f"slurm-wlm munge (scripts/setup.sh does)")
    if shutil.which("blender") is None:
        pytest.skip("no blender on PATH")
    c = Cluster(tmp_path_factory.mktemp("slurm"))
    try:
        why = c.start()
    except OSError as exc:
        why = f"{type(exc).__name__}: {exc}"
    if why:
        c.stop()
        pytest.skip(f"a one-node Slurm cluster could not start here: {why}")
    yield c
    c.stop()
    left = [name for name, proc in c.procs if proc.poll() is None]
    assert not left, f"still running after stop: {left}"


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    from microcap import performance
    from microcap.simulate import SimulationOptions, simulate_to_take

    d = tmp_path_factory.mktemp("slurm-takes")
    bvh = performance.performance_bvh(motion=performance.performance_motion(rate_hz=60, duration_s=4.0))
    out = []
    for seed in (1, 2, 3):
        path = str(d / f"take{seed}.mctake")
        simulate_to_take(bvh, SimulationOptions(rate_hz=50, prelude="tpose:1", prelude_rig="hanim/loa1",
                                                seed=seed, mount_deg=20), path)
        out.append(path)
    return out


def submit(cluster, inputs, out, *extra):
    cmd = ["blender", "-b", "--factory-startup", "--python-exit-code", "1", "--python",
           os.path.join(ROOT, "scripts", "batch_convert.py"), "--", *inputs, "--out", str(out),
           "--formats", "blend,bvh", "--build", BUILD, "--slurm", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, env=cluster.env, timeout=300)


def wait_for_job(cluster, job_id, seconds=600):
    """The job's final state and exit code once it has ended."""
    ended = ("COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED")
    end = time.monotonic() + seconds
    info = {}
    while time.monotonic() < end:
        info = cluster.job(job_id)
        if info.get("JobState") in ended:
            return info
        time.sleep(1)
    raise AssertionError(f"job {job_id} did not end in {seconds} s: {info.get('JobState')} "
                         f"({info.get('Reason')}); squeue:\n{cluster.query(['squeue'])}")


def task_logs(out):
    """The ends of the tasks' and the summary's logs, for a failure message."""
    folder = os.path.join(str(out), "slurm", "logs")
    names = sorted(n for n in os.listdir(folder) if n.endswith(".log")) if os.path.isdir(folder) else []
    return "".join(f"\n--- {n}:\n{tail(os.path.join(folder, n), 12)}" for n in names)


def job_ids(text):
    for line in text.splitlines():
        if "submitted" in line and "array job" in line:
            words = line.replace(",", " ").replace("(", " ").split()
            return words[words.index("array") + 2], words[words.index("summary") + 2]
    raise AssertionError(f"no job ids in the output:\n{text}")


def test_three_takes_through_a_slurm_array(cluster, takes, tmp_path):
    out = tmp_path / "out"
    run = submit(cluster, takes, out)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    array_job, summary_job = job_ids(run.stdout)
    assert f"logs in {out}/slurm/logs/" in run.stdout
    script = (out / "slurm" / "convert.sbatch").read_text()
    assert "#SBATCH --array=0-2\n" in script
    info = wait_for_job(cluster, summary_job)
    log = (out / "slurm" / "logs" / "summary.log").read_text()
    assert info["JobState"] == "COMPLETED" and info["ExitCode"] == "0:0", task_logs(out)
    for k in range(3):  # each task ended and left its log and report
        task = cluster.job(f"{array_job}_{k}")
        assert task.get("JobState") == "COMPLETED", (task, task_logs(out))
        assert (out / "slurm" / "logs" / f"task-{k}.json").is_file()
        assert f"[task {k + 1}/3]" in (out / "slurm" / "logs" / f"task-{k}.log").read_text()
    names = sorted(p.name for p in out.iterdir() if p.is_file())
    assert names == ["summary.json", "take1.blend", "take1.bvh", "take2.blend", "take2.bvh",
                     "take3.blend", "take3.bvh"], names
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["inputs"], summary["converted"], summary["failed"]) == (3, 3, 0), summary
    assert [r["input"] for r in summary["results"]] == takes
    assert all(r["frames"] > 100 for r in summary["results"])
    assert "batch_convert summary: 3 converted, 0 up to date, 0 failed (3 inputs" in log
    for name in ("take1", "take2", "take3"):
        assert os.path.getsize(out / f"{name}.blend") > 100_000


def test_a_failing_input_fails_the_summary_job(cluster, takes, tmp_path):
    """One corrupt input of two: its task fails, the summary job still runs after it
    (afterany), reports it, and ends with a non-zero exit code."""
    bad = tmp_path / "broken.mctake"
    bad.write_bytes(b"\x00not a take at all" * 40)
    out = tmp_path / "out"
    run = submit(cluster, [takes[0], str(bad)], out, "--jobs", "1")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    array_job, summary_job = job_ids(run.stdout)
    assert "#SBATCH --array=0-1%1\n" in (out / "slurm" / "convert.sbatch").read_text()
    info = wait_for_job(cluster, summary_job)
    log = (out / "slurm" / "logs" / "summary.log").read_text()
    assert info["JobState"] == "FAILED" and info["ExitCode"].startswith("1:"), task_logs(out)
    assert cluster.job(f"{array_job}_1").get("JobState") == "FAILED"
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["converted"], summary["failed"]) == (1, 1), summary
    failed = [line for line in log.splitlines() if line.strip().startswith("FAILED")]
    assert len(failed) == 1 and "broken.mctake" in failed[0], log


def test_no_sbatch_on_path_is_a_clear_error(takes, tmp_path):
    """Needs no cluster: with PATH holding no sbatch, --slurm says so and exits 2."""
    if shutil.which("blender") is None:
        pytest.skip("no blender on PATH")
    if "build-sanitize" in BUILD or "asan" in os.environ.get("LD_PRELOAD", ""):
        pytest.skip("the sanitized run: Blender cannot load the sanitized module")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "blender").symlink_to(shutil.which("blender"))
    env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"}
    env["PATH"] = str(bin_dir)
    cmd = [shutil.which("blender"), "-b", "--factory-startup", "--python",
           os.path.join(ROOT, "scripts", "batch_convert.py"), "--", takes[0], "--out", str(tmp_path / "out"),
           "--build", BUILD, "--slurm"]
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 2, run.stdout[-2000:]
    assert "--slurm needs Slurm's sbatch, and there is no sbatch on PATH" in run.stdout
