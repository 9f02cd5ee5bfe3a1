"""Sweeps on a real Slurm cluster: one node of Debian's slurm-wlm, with munge, started on
this machine for these tests and stopped after them (`make slurm` installs the packages).

The sweep submits its Dask workers as Slurm jobs through dask-jobqueue (`--slurm`), as it
would on a university cluster; only the cluster's size differs.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest
from beaconforage.experiment import load_experiment
from beaconforage.results import load_results
from beaconforage.sweep import run_sweep
from conftest import REPO
from test_sweep import assert_resumes_whole, small_experiment, without_wall_time

pytestmark = pytest.mark.core

DAEMONS = ("munged", "slurmctld", "slurmd")


def _missing() -> str | None:
    """Why a Slurm cluster cannot be started here, or None."""
    absent = [name for name in (*DAEMONS, "sbatch", "sinfo") if shutil.which(name, path="/usr/sbin:/usr/bin") is None]
    if absent:
        return f"{', '.join(absent)} missing (`make slurm` installs Debian's slurm-wlm and munge)"
    if os.geteuid() != 0:
        return "slurmd runs jobs as their users, so it must be started as root"
    return None


def _free_ports(count: int) -> list[int]:
    sockets = [socket.socket() for _ in range(count)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def _wait(what: str, ready, timeout: float = 60.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not ready():
        if time.monotonic() > deadline:
            raise TimeoutError(f"the test cluster: {what} after {timeout:.0f} s")
        time.sleep(0.2)


class Cluster:
    """A one-node Slurm cluster in `root`: munged, slurmctld and slurmd, all in the
    foreground of this test run, with their own sockets, ports, state and logs."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.processes: list[subprocess.Popen[bytes]] = []
        munge = root / "munge"
        munge.mkdir(mode=0o700)
        (munge / "munge.key").write_bytes(os.urandom(1024))
        (munge / "munge.key").chmod(0o600)
        socket_path = munge / "munge.socket"
        host = socket.gethostname().split(".")[0]  # slurmctld must find itself in SlurmctldHost
        ctld_port, d_port = _free_ports(2)
        for directory in ("state", "spool", "log", "jobs"):
            (root / directory).mkdir()
        self.conf = root / "slurm.conf"
        self.conf.write_text(
            f"""ClusterName=beaconforage-test
SlurmctldHost={host}(127.0.0.1)
SlurmUser=root
SlurmdUser=root
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
AuthType=auth/munge
AuthInfo=socket={socket_path}
CredType=cred/munge
StateSaveLocation={root / 'state'}
SlurmdSpoolDir={root / 'spool'}
SlurmctldPidFile={root / 'slurmctld.pid'}
SlurmdPidFile={root / 'slurmd.pid'}
SlurmctldLogFile={root / 'log' / 'slurmctld.log'}
SlurmdLogFile={root / 'log' / 'slurmd.log'}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
NodeName=beaconforage NodeAddr=127.0.0.1 CPUs={os.cpu_count() or 1} RealMemory=1000 State=UNKNOWN
PartitionName=test Nodes=beaconforage Default=YES MaxTime=INFINITE State=UP
"""
        )
        self.env = {
            **os.environ,
            "SLURM_CONF": str(self.conf),
            # dask-jobqueue's configuration, as a user's jobqueue.yaml would give it.
            "DASK_JOBQUEUE__SLURM__CORES": "1",
            "DASK_JOBQUEUE__SLURM__MEMORY": "400MB",
            "DASK_JOBQUEUE__SLURM__WALLTIME": "00:30:00",
            "DASK_JOBQUEUE__SLURM__LOG_DIRECTORY": str(root / "jobs"),
            "DASK_JOBQUEUE__SLURM__SCHEDULER_OPTIONS__HOST": "127.0.0.1",
            "DASK_JOBQUEUE__SLURM__SCHEDULER_OPTIONS__DASHBOARD_ADDRESS": "None",
            # Workers whose sweep was killed give up on it after this, and free the node.
            "DASK_JOBQUEUE__SLURM__DEATH_TIMEOUT": "5",
        }
        log = root / "log"
        self._start(
            ["munged", "-F", "-f", f"--key-file={munge / 'munge.key'}", f"--socket={socket_path}",
             f"--pid-file={munge / 'munged.pid'}", f"--seed-file={munge / 'munged.seed'}",
             f"--log-file={log / 'munged.log'}"],
            log / "munged.out",
        )
        _wait("munged's socket", socket_path.exists, 20)
        self._start(["slurmctld", "-D", "-f", str(self.conf)], log / "slurmctld.out")
        self._start(["slurmd", "-D", "-N", "beaconforage", "-f", str(self.conf)], log / "slurmd.out")
        _wait("the node idle", lambda: self.slurm("sinfo", "-h", "-o", "%T").strip() == "idle")

    def _start(self, command: list[str], output: Path) -> None:
        with output.open("wb") as out:
            self.processes.append(subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=self.env))

    def slurm(self, *command: str) -> str:
        """A Slurm client command's output (sinfo, squeue, scancel)."""
        return subprocess.run(command, env=self.env, capture_output=True, text=True, check=False, timeout=30).stdout

    def jobs(self) -> list[str]:
        return self.slurm("squeue", "-h", "-o", "%i").split()

    def stop(self) -> None:
        if self.jobs():
            self.slurm("scancel", "--full", *self.jobs())
            _wait("jobs cancelled", lambda: not self.jobs(), 30)
        for process in reversed(self.processes):
            process.terminate()
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def logs(self) -> str:
        """Every daemon's and job's log, for a failure's message."""
        files = sorted((self.root / "log").iterdir()) + sorted((self.root / "jobs").iterdir())
        return "\n".join(f"--- {f.name}\n{f.read_text(errors='replace')[-3000:]}" for f in files)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    reason = _missing()
    if reason is not None:
        if os.environ.get("BEACONFORAGE_REQUIRE_CORE") or os.environ.get("CI"):
            pytest.fail(f"a Slurm cluster is needed for this test: {reason}")
        pytest.skip(reason)
    started = Cluster(tmp_path_factory.mktemp("slurm"))
    try:
        yield started
    finally:
        started.stop()


def sweep(cluster: Cluster, *args: str | Path) -> subprocess.CompletedProcess[str]:
    command = [str(Path(sys.executable).with_name("beaconforage")), "sweep", *map(str, args), "--slurm"]
    return subprocess.run(command, env=cluster.env, cwd=REPO, capture_output=True, text=True, timeout=300, check=False)


def test_a_sweep_on_slurm_gives_exactly_the_table_of_a_local_sweep(cluster: Cluster, tmp_path: Path) -> None:
    path = small_experiment(tmp_path)
    result = sweep(cluster, path, "--workers", "2", "--out", tmp_path / "slurm")
    assert result.returncode == 0, result.stderr + cluster.logs()
    workers = sorted((cluster.root / "jobs").glob("dask-worker-*.err"))
    assert workers, "no worker ran as a Slurm job"
    _, on_slurm = load_results(tmp_path / "slurm")
    local = run_sweep(load_experiment(path), tmp_path / "local", workers=1)
    pd.testing.assert_frame_equal(without_wall_time(on_slurm), without_wall_time(local))
    assert len(local) == 2 * 3 * 2
    _wait("the sweep's jobs ended", lambda: not cluster.jobs(), 30)


def test_a_killed_sweep_on_slurm_resumes_to_the_same_table(cluster: Cluster, tmp_path: Path) -> None:
    path = small_experiment(tmp_path, runs=12, steps=3200)
    out = tmp_path / "killed"
    command = [str(Path(sys.executable).with_name("beaconforage")), "sweep", str(path), "--out", str(out), "--workers", "2", "--slurm"]
    process = subprocess.Popen(command, env=cluster.env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list((out / "runs").glob("*.parquet"))) < 3 and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)  # the sweep and its scheduler; its jobs live on, orphaned
    process.wait()
    assert_resumes_whole(path, out, tmp_path, lambda: sweep(cluster, path, "--out", out, "--workers", "2"))
