"""`python -m experiments.reproduce` killed with SIGKILL in the middle of a run, then restarted.

Bugs caught: a finished run recomputed after the restart (result.json not trusted, or
written before the run's files); the interrupted run's half-written files taken as a
result (a run dir counted as done without result.json); a report after the restart that
differs from an uninterrupted run's (lost or duplicated runs in the tables).
"""

import contextlib
import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HANG = "fast-s0"  # the third of four runs: slow-s0 and slow-s1 finish before it


_STARTED: list[subprocess.Popen] = []


@pytest.fixture(autouse=True)
def _no_leftover_reproduce():
    """A failing assert must not leave a hanging reproduction (and its pool) behind."""
    yield
    while _STARTED:
        proc = _STARTED.pop()
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)


def _reproduce(out: Path, counter: Path, hang: str = "", workers: int = 1) -> subprocess.Popen:
    env = {
        **os.environ,
        "RLCORE_SELFTEST_COUNTER": str(counter),
        "RLCORE_SELFTEST_HANG": hang,
        "OMP_NUM_THREADS": "1",
    }
    cmd = [sys.executable, "-m", "experiments.reproduce", "selftest", "--seeds", "2",
           "--workers", str(workers), "--out", str(out), "--no-progress"]  # fmt: skip
    # a process group of its own: SIGKILL reaches the pool's workers too
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    _STARTED.append(proc)
    return proc


def _tables(paper_dir: Path) -> dict[str, list[list[str]]]:
    """Every tables/*.csv without its timing columns."""
    out = {}
    for path in sorted((paper_dir / "tables").glob("*.csv")):
        with path.open() as f:
            rows = list(csv.reader(f))
        keep = [i for i, name in enumerate(rows[0]) if "time" not in name.lower()]
        out[path.name] = [[row[i] for i in keep] for row in rows]
    return out


@pytest.mark.parametrize("workers", [1, 2])
def test_a_sigkilled_reproduce_resumes_and_reports_like_an_uninterrupted_one(tmp_path, workers):
    killed_out, counter = tmp_path / "killed", tmp_path / "executed.txt"
    proc = _reproduce(killed_out, counter, hang=HANG, workers=workers)
    runs = killed_out / "selftest" / "runs"
    deadline = time.monotonic() + 60
    while HANG not in (counter.read_text() if counter.exists() else ""):
        assert proc.poll() is None, proc.stdout.read().decode()
        assert time.monotonic() < deadline, "the hanging run never started"
        time.sleep(0.05)
    # killed after a finished run (with 2 workers either slow run may be the one done)
    assert any((runs / r / "result.json").exists() for r in ("slow-s0", "slow-s1"))
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert not (runs / HANG / "result.json").exists()
    assert (runs / HANG / "metrics.csv").exists()  # the half-written run is left behind
    before = counter.read_text().split()
    finished = sorted(p.parent.name for p in runs.glob("*/result.json"))

    counter.write_text("")
    restart = _reproduce(killed_out, counter, workers=workers)
    assert restart.wait(timeout=120) == 0, restart.stdout.read().decode()
    rerun = counter.read_text().split()
    assert not set(rerun) & set(finished), "a finished run was recomputed"
    assert HANG in rerun and sorted(set(before) - set(finished) | set(rerun)) == sorted(rerun)
    assert len(rerun) == 4 - len(finished)

    straight_out = tmp_path / "straight"
    straight = _reproduce(straight_out, tmp_path / "straight.txt", workers=workers)
    assert straight.wait(timeout=120) == 0, straight.stdout.read().decode()
    got, want = _tables(killed_out / "selftest"), _tables(straight_out / "selftest")
    assert got and got == want


def _children(pid: int) -> list[int]:
    """Pids whose parent is `pid` (Linux /proc)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_pool_workers_exit_when_the_driver_alone_is_killed(tmp_path):
    # Bug caught: a driver killed by pid (not by process group) left its spawn workers
    # alive; they finished the running run and the queued ones and wrote into run folders
    # that a restarted reproduction was filling (seen once in a RoboNav run).
    counter = tmp_path / "executed.txt"
    proc = _reproduce(tmp_path / "out", counter, hang=HANG, workers=2)
    deadline = time.monotonic() + 60
    while HANG not in (counter.read_text() if counter.exists() else ""):
        assert proc.poll() is None, proc.stdout.read().decode()
        assert time.monotonic() < deadline, "the hanging run never started"
        time.sleep(0.05)
    workers = [
        p for p in _children(proc.pid) if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()
    ]
    assert workers, "no pool worker found"
    os.kill(proc.pid, signal.SIGKILL)  # the driver alone
    proc.wait(timeout=30)
    deadline = time.monotonic() + 15
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [p for p in workers if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"pool workers {left} outlived their driver"
