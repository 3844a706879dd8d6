"""Execute a paper's runs serially, on a local process pool or as Ray tasks; resumable, atomic.

A run is done when its `result.json` exists: the runner writes that file last and atomically,
so an interrupted reproduction redoes only the runs that had not finished. Torch is never
imported here, so a spawned worker limits its threads before a paper module pulls torch in.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import platform
import queue
import re
import shlex
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from experiments.registry import load_paper

__all__ = [
    "PROVENANCE_MARKER",
    "ReportContext",
    "RunResult",
    "RunSpec",
    "RunSummary",
    "RunnerError",
    "atomic_write_text",
    "plan_tasks",
    "population_enabled",
    "rendezvous",
    "run_paper",
]

PROVENANCE_MARKER = "<!-- rlcore:provenance -->"
PROJECT_ROOT = Path(__file__).resolve().parent.parent
_RUN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._=-]*$")
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


class RunnerError(RuntimeError):
    """A problem with how the runner was asked to run (not a failure inside one run)."""


@dataclass(frozen=True)
class RunSpec:
    """One training/evaluation run of a paper: everything needed to redo it, JSON-serialisable.

    `budget` is in `budget_unit` ("timesteps", "episodes", ...); `params` holds whatever
    else the paper module needs (variant name, evaluation settings, ...).
    """

    run_id: str
    algorithm: str
    env_id: str
    seed: int
    budget: int
    budget_unit: str = "timesteps"
    config: Mapping[str, Any] = field(default_factory=dict)
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    params: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not _RUN_ID.match(self.run_id):
            raise ValueError(
                f"run_id {self.run_id!r} must be a plain directory name (letters, digits, . _ = -)"
            )
        try:
            json.dumps(self.to_dict())
        except TypeError as exc:
            raise ValueError(f"RunSpec {self.run_id!r} is not JSON-serialisable: {exc}") from exc

    # Hash on the id: the dict fields are unhashable, and run ids are unique within a paper.
    def __hash__(self) -> int:
        return hash(self.run_id)

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (the form stored in config.json and sent to workers)."""
        return {k: dict(v) if isinstance(v, Mapping) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunSpec:
        """Inverse of to_dict."""
        return cls(**data)


@dataclass(frozen=True)
class RunResult:
    """A finished run as the paper's report() sees it: its spec, its directory, and the dict
    its execute() returned (`metrics`), read back from result.json."""

    spec: RunSpec
    run_dir: Path
    metrics: dict[str, Any]
    wall_time_s: float


@dataclass
class ReportContext:
    """What report() gets besides the results: how this reproduction was invoked and on what."""

    paper: str
    title: str
    command: str
    quick: bool
    seeds: int
    backend: str
    workers: int
    specs: list[RunSpec]
    failed: dict[str, str]
    n_resumed: int
    wall_time_s: float
    paper_budget: str
    versions: dict[str, str]
    machine: dict[str, str]
    started_at: str

    def budget_used(self, results: Sequence[RunResult]) -> dict[str, float]:
        """Total budget consumed per unit: each run's metrics["budget_used"] if it reports one,
        else its planned spec.budget."""
        totals: dict[str, float] = {}
        for r in results:
            used = r.metrics.get("budget_used", r.spec.budget)
            totals[r.spec.budget_unit] = totals.get(r.spec.budget_unit, 0) + used
        return totals

    def budget_planned(self) -> str:
        """E.g. '5 runs x 900 episodes' per distinct (budget, unit)."""
        counts: dict[tuple[int, str], int] = {}
        for s in self.specs:
            counts[(s.budget, s.budget_unit)] = counts.get((s.budget, s.budget_unit), 0) + 1
        return (
            ", ".join(f"{n} run{'s' if n != 1 else ''} x {b:,} {u}" for (b, u), n in counts.items())
            or "no runs"
        )

    def provenance_markdown(self, results: Sequence[RunResult]) -> str:
        """The block every report.md carries: command, versions, machine, budgets, failures."""
        used = self.budget_used(results)
        used_text = ", ".join(f"{v:,.0f} {u}" for u, v in used.items()) or "none"
        lines = [PROVENANCE_MARKER]
        if self.quick:
            lines += [
                "",
                "> **QUICK RUN** - a reduced-budget smoke run (`--quick`): it exercises every "
                "figure and table, but its numbers are not a reproduction of the paper.",
            ]
        resumed = f" ({self.n_resumed} of {len(self.specs)} runs resumed from earlier results)"
        failed = ", ".join(sorted(self.failed)) if self.failed else "none"
        lines += [
            "",
            "| provenance | |",
            "| --- | --- |",
            f"| command | `{self.command}` |",
            f"| started | {self.started_at} |",
            f"| wall time | {self.wall_time_s:,.1f} s{resumed if self.n_resumed else ''} |",
            "| versions | " + ", ".join(f"{k} {v}" for k, v in self.versions.items()) + " |",
            "| machine | " + ", ".join(f"{k} {v}" for k, v in self.machine.items()) + " |",
            f"| seeds | {self.seeds} |",
            f"| budget planned (ours) | {self.budget_planned()} |",
            f"| budget used (ours) | {used_text} over {len(results)} finished runs |",
            f"| budget (paper) | {self.paper_budget} |",
            f"| failed runs | {failed} |",
            "",
        ]
        return "\n".join(lines)


@dataclass
class RunSummary:
    """What one `run_paper` call did."""

    paper: str
    n_runs: int
    n_resumed: int
    n_executed: int
    failed: dict[str, str]
    report_path: Path | None
    wall_time_s: float

    @property
    def ok(self) -> bool:
        return not self.failed


# --------------------------------------------------------------------------- files


def _json_default(obj: Any) -> Any:
    """Let execute() return numpy scalars/arrays and paths without ceremony."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def to_json(data: Any) -> str:
    """JSON text as the runner writes it (numpy values converted)."""
    return json.dumps(data, indent=2, default=_json_default, allow_nan=True) + "\n"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write via a temp file in the same directory, fsync, then rename: never a partial file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Text form of atomic_write_bytes (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _is_done(spec: RunSpec, run_dir: Path) -> bool:
    """A run is resumed when its result.json exists and was made from this very spec; a
    spec the paper module has since changed is stale and runs again."""
    if not (run_dir / "result.json").exists():
        return False
    try:
        stored = json.loads((run_dir / "config.json").read_text())["spec"]
    except (OSError, ValueError, KeyError):
        stored = None
    if stored != json.loads(json.dumps(spec.to_dict())):
        print(
            f"run {spec.run_id}: its spec changed since {run_dir} was made; redoing it",
            file=sys.stderr,
        )
        (run_dir / "result.json").unlink()
        return False
    return True


def load_result(spec: RunSpec, run_dir: Path) -> RunResult:
    """Read a finished run's result.json."""
    record = json.loads((run_dir / "result.json").read_text())
    return RunResult(
        spec=spec, run_dir=run_dir, metrics=record["metrics"], wall_time_s=record["wall_time_s"]
    )


# --------------------------------------------------------------------------- provenance


def versions() -> dict[str, str]:
    """Package versions from installed metadata (no heavy imports) and the git commit."""
    out = {"python": platform.python_version()}
    for pkg in ("torch", "numpy", "gymnasium", "rlcore"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = _module_version(pkg)
    out["git"] = git_commit()
    return out


def _module_version(pkg: str) -> str:
    """Version of a package that is importable but not installed (e.g. this source checkout)."""
    if pkg == "rlcore":
        match = re.search(
            r'^version\s*=\s*"([^"]+)"', (PROJECT_ROOT / "pyproject.toml").read_text(), re.M
        )
        return f"{match.group(1)} (source tree)" if match else "unknown"
    try:
        return str(getattr(__import__(pkg), "__version__", "unknown"))
    except ImportError:
        return "not installed"


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=10, check=True
    ).stdout.strip()


def git_commit() -> str:
    """HEAD of the project checkout, '+dirty' if tracked files changed; 'unknown' without git."""
    try:
        head = _git("rev-parse", "--short=12", "HEAD")
        dirty = _git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> dict[str, str]:
    """The host as a report needs it."""
    return {
        "platform": platform.platform(),
        "cpus": str(os.cpu_count()),
    }


# --------------------------------------------------------------------------- one run


def _limit_threads() -> None:
    """One BLAS/OpenMP/torch thread per worker: N single-thread workers beat N contending ones."""
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _start_pool_worker(driver_pid: int) -> None:
    """Pool initializer: one thread per library, and exit as soon as the driver is gone.

    A driver killed alone (SIGKILL to its pid, not its group) would otherwise leave its
    workers finishing the running run and those already queued, writing into run folders
    that a restarted reproduction is filling at the same time."""
    _limit_threads()

    def watch() -> None:
        while os.getppid() == driver_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="rlcore-driver-watch", daemon=True).start()


def _run_task(
    paper: str, specs_data: Sequence[dict[str, Any]], run_dirs: Sequence[str], pack_files: bool
) -> list[dict]:
    """Execute one task in this process: one run, or the runs of a population task (one
    variant, several seeds; see `_Task`). Never raises for a failure inside a run: each run
    gives one outcome dict.

    With pack_files (Ray: the worker may be on another machine) a run works in a temp
    directory and returns its files' bytes for the driver to write; otherwise it writes
    into its run_dir, result.json last.
    """
    _limit_threads()
    with contextlib.ExitStack() as stack:
        works = []
        for run_dir in run_dirs:
            if pack_files:
                tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="rlcore-run-"))
                works.append(Path(tmp))
            else:
                works.append(Path(run_dir))
            works[-1].mkdir(parents=True, exist_ok=True)
        calls = [
            _member_call(paper, data, work) for data, work in zip(specs_data, works, strict=True)
        ]
        if len(calls) == 1:
            start = time.perf_counter()
            try:
                metrics, error = calls[0](), None
            except Exception as exc:
                metrics, error = None, exc
            seconds = time.perf_counter() - start
            return [_outcome(paper, specs_data[0], works[0], metrics, error, seconds, pack_files)]
        task = [d.get("run_id", "?") for d in specs_data]
        outcomes = [
            {"run_id": run_id, "ok": False, "error": "the run ended without an outcome"}
            for run_id in task
        ]

        def finish(i: int, metrics: Any, error: BaseException | None, seconds: float) -> None:
            # In run i's thread as it ends: its result.json is written at once, not when
            # the whole task is done (an interrupted task keeps its finished runs).
            outcomes[i] = _outcome(
                paper, specs_data[i], works[i], metrics, error, seconds, pack_files, task
            )

        _Task(calls, on_finish=finish).run()
        return outcomes


def _member_call(paper: str, spec_data: dict[str, Any], work: Path) -> Callable[[], dict]:
    """The work of one run: its config.json, then the paper's execute(); returns its dict."""

    def call() -> dict:
        module = load_paper(paper)
        # A paper module imports torch (via rlcore) at load; limit it before any work.
        _limit_threads()
        spec = RunSpec.from_dict(spec_data)
        config = {"paper": paper, "spec": spec.to_dict(), "versions": versions()}
        atomic_write_text(work / "config.json", to_json(config))
        metrics = module.execute(spec, work)
        if not isinstance(metrics, Mapping):
            raise TypeError(f"execute() must return a dict, got {type(metrics).__name__}")
        return dict(metrics)

    return call


def _outcome(
    paper: str,
    spec_data: dict[str, Any],
    work: Path,
    metrics: dict | None,
    error: BaseException | None,
    wall_time_s: float,
    pack_files: bool,
    task: list[str] | None = None,
) -> dict:
    """A finished run's outcome dict (and its result.json or error.txt); `task`: the run
    ids of its population task, recorded in result.json (wall_time_s is then this run's
    share of the task's time)."""
    run_id = spec_data.get("run_id", "?")
    if error is not None:
        text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
        with contextlib.suppress(OSError):
            atomic_write_text(work / "error.txt", text)
        return {"run_id": run_id, "ok": False, "error": text}
    record = {
        "run_id": run_id,
        "paper": paper,
        "wall_time_s": wall_time_s,
        "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "host": platform.node(),
        **({"task": task} if task else {}),
        "metrics": metrics,
    }
    try:
        result_text = to_json(record)
    except Exception as exc:  # execute() returned something JSON cannot hold
        return _outcome(paper, spec_data, work, None, exc, wall_time_s, pack_files, task)
    with contextlib.suppress(FileNotFoundError):
        (work / "error.txt").unlink()
    if not pack_files:
        atomic_write_text(work / "result.json", result_text)
        return {"run_id": run_id, "ok": True}
    files = {
        str(p.relative_to(work)): p.read_bytes()
        for p in sorted(work.rglob("*"))
        if p.is_file() and not p.name.startswith(".")
    }
    return {"run_id": run_id, "ok": True, "files": files, "result": result_text}


def _unpack(outcome: dict, run_dir: Path) -> None:
    """Write a packed run's files into run_dir, result.json last."""
    for rel, data in outcome.pop("files").items():
        atomic_write_bytes(run_dir / rel, data)
    atomic_write_text(run_dir / "result.json", outcome.pop("result"))


# --------------------------------------------------------------------------- population tasks

POPULATION_VAR = "RLCORE_POPULATION"  # "0": every run is its own task (no grouping)
POPULATION_ALGORITHMS = ("TD3", "DDPG", "DQN")  # what rlcore.Population batches
_member = threading.local()  # in a population task's threads: .task and .state


def population_enabled() -> bool:
    """Whether runs that differ only in seed are grouped (`RLCORE_POPULATION`, default on)."""
    return os.environ.get(POPULATION_VAR, "1").strip().lower() not in ("0", "false", "off", "no")


def _seedless_key(spec: RunSpec) -> str | None:
    """What a run's seed-mates share (the spec without id and seed), or None when it trains
    nothing rlcore.Population batches."""
    if spec.algorithm not in POPULATION_ALGORITHMS or spec.budget <= 0:
        return None
    data = spec.to_dict()
    del data["run_id"], data["seed"]
    return json.dumps(data, sort_keys=True, default=str)


def plan_tasks(todo: Sequence[RunSpec], workers: int, population: bool) -> list[list[RunSpec]]:
    """The tasks the backends execute, in `todo`'s order: with `population`, the runs of
    one variant that differ only in seed form one task (at its first run's place), split in
    halves while there are fewer tasks than workers (two populations of 4 on two cores beat
    one of 8) and both halves keep at least 2 runs (a member's numbers are the same in any
    population of 2 or more, not alone, so the worker count does not change a result);
    every other run, and every run without `population`, is a task of its own."""
    tasks: list[list[RunSpec]] = []
    by_key: dict[str, list[RunSpec]] = {}
    for spec in todo:
        key = _seedless_key(spec) if population else None
        if key is None:
            tasks.append([spec])
        elif key in by_key:
            by_key[key].append(spec)
        else:
            by_key[key] = [spec]
            tasks.append(by_key[key])
    while 0 < len(tasks) < workers:
        big = max(range(len(tasks)), key=lambda i: len(tasks[i]))
        if len(tasks[big]) < 4:
            break
        half = (len(tasks[big]) + 1) // 2
        tasks[big : big + 1] = [tasks[big][:half], tasks[big][half:]]
    return tasks


@dataclass
class _MemberState:
    """One run of a population task: its thread's turn, and what it waits to have trained."""

    index: int
    turn: threading.Semaphore = field(default_factory=lambda: threading.Semaphore(0))
    request: Any = None
    trainer: Callable[[list], Iterator] | None = None
    reply: tuple[Any, BaseException | None] | None = None
    clock: float = 0.0  # seconds this run used: its own turns plus its share of training
    turn_start: float = 0.0
    done: bool = False


class _Task:
    """The runs of one population task, each its own execute() in its own thread, holding
    a baton: exactly one thread runs at a time, in a fixed order, so the task is as
    deterministic as running them one after the other (and nothing contends for the GIL).

    `rendezvous` (called by `common.train_agent` inside execute()) parks a thread with its
    request; when every run has parked or finished, the requests go to their trainer
    together (which trains the compatible ones as one rlcore.Population), and each thread
    resumes, in order, with its own result. An error in one run is that run's outcome only:
    it finishes (counts as arrived) and the others go on; an error in the training of a
    group reaches each of its runs.
    """

    def __init__(
        self,
        calls: Sequence[Callable[[], Any]],
        on_finish: Callable[[int, Any, BaseException | None, float], None] | None = None,
    ) -> None:
        self.calls = list(calls)
        self.on_finish = on_finish  # (index, result, error, seconds), in the run's thread
        self.states = [_MemberState(i) for i in range(len(self.calls))]
        self.results: list[Any] = [None] * len(self.calls)
        self.errors: list[BaseException | None] = [None] * len(self.calls)
        self._yielded: queue.SimpleQueue[int] = queue.SimpleQueue()

    def run(self) -> list[tuple[Any, BaseException | None, float]]:
        """(result, error, seconds) of each call, in order."""
        for state in self.states:
            threading.Thread(
                target=self._body, args=(state,), name=f"rlcore-run-{state.index}", daemon=True
            ).start()
            self._turn(state)
        while parked := [s for s in self.states if s.request is not None]:
            for trainer in dict.fromkeys(s.trainer for s in parked):
                group = [s for s in parked if s.trainer is trainer]
                requests = [s.request for s in group]
                for s in group:
                    s.request = None
                waiting = set(range(len(group)))
                try:
                    for k, value, error, seconds in trainer(requests):
                        waiting.discard(k)
                        group[k].clock += seconds
                        self._resume(group[k], value, error)
                except Exception as exc:  # the trainer itself failed: every run still waiting
                    for k in sorted(waiting):
                        self._resume(group[k], None, exc)
                else:
                    for k in sorted(waiting):
                        self._resume(
                            group[k], None, RuntimeError("population trainer gave no result")
                        )
        return [(self.results[i], self.errors[i], s.clock) for i, s in enumerate(self.states)]

    def _resume(self, state: _MemberState, value: Any, error: BaseException | None) -> None:
        state.reply = (value, error)
        self._turn(state)

    def _turn(self, state: _MemberState) -> None:
        """Hand the baton to this run's thread; take it back when it parks or finishes."""
        state.turn_start = time.perf_counter()
        state.turn.release()
        index = self._yielded.get()
        if index != state.index:
            raise RuntimeError(f"population task: run {index} moved out of turn")
        if not state.done:
            state.clock += time.perf_counter() - state.turn_start

    def _body(self, state: _MemberState) -> None:
        _member.task, _member.state = self, state
        state.turn.acquire()
        i = state.index
        try:
            self.results[i] = self.calls[i]()
        except BaseException as exc:
            self.errors[i] = exc
        finally:
            state.clock += time.perf_counter() - state.turn_start
            try:
                if self.on_finish is not None:
                    self.on_finish(i, self.results[i], self.errors[i], state.clock)
            finally:
                state.done = True
                self._yielded.put(i)

    def park(self, state: _MemberState, request: Any, trainer: Callable) -> Any:
        state.request, state.trainer = request, trainer
        self._yielded.put(state.index)
        state.turn.acquire()
        value, error = state.reply
        state.reply = None
        if error is not None:
            raise error
        return value


def rendezvous(request: Any, trainer: Callable[[list], Iterator]) -> Any:
    """Train `request` with `trainer`, together with the other runs of this population task.

    `trainer(requests)` yields (index, value, error, seconds) once per request, in any
    order; this returns that request's value (or raises its error). Outside a population
    task the request is trained alone, at once."""
    task = getattr(_member, "task", None)
    if task is None:
        for _, value, error, _ in trainer([request]):
            if error is not None:
                raise error
            return value
        raise RuntimeError("population trainer gave no result")
    return task.park(_member.state, request, trainer)


# --------------------------------------------------------------------------- backends


@contextlib.contextmanager
def _thread_env() -> Iterator[None]:
    """Spawned workers inherit os.environ at start: set the thread limits for their lifetime."""
    saved = {var: os.environ.get(var) for var in _THREAD_VARS}
    os.environ.update(dict.fromkeys(_THREAD_VARS, "1"))
    try:
        yield
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


def _task_args(task: list[RunSpec], runs_dir: Path) -> tuple[list[dict], list[str]]:
    return [s.to_dict() for s in task], [str(runs_dir / s.run_id) for s in task]


def _serial(paper: str, tasks: list[list[RunSpec]], runs_dir: Path) -> Iterator[dict]:
    for task in tasks:
        yield from _run_task(paper, *_task_args(task, runs_dir), False)


def _pool(paper: str, tasks: list[list[RunSpec]], runs_dir: Path, workers: int) -> Iterator[dict]:
    # spawn, not fork: forking a process that holds torch/OpenMP thread pools can deadlock.
    ctx = mp.get_context("spawn")
    with _thread_env():
        ex = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=ctx,
            initializer=_start_pool_worker,
            initargs=(os.getpid(),),
        )
        try:
            futures = {
                ex.submit(_run_task, paper, *_task_args(t, runs_dir), False): t for t in tasks
            }
            for fut in as_completed(futures):
                try:
                    outcomes = fut.result()
                except Exception as exc:  # the worker process itself died (OOM, segfault)
                    outcomes = [
                        {"run_id": s.run_id, "ok": False, "error": f"worker process died: {exc!r}"}
                        for s in futures[fut]
                    ]
                yield from outcomes
        finally:
            # On Ctrl-C, drop the queued runs instead of waiting for all of them.
            ex.shutdown(wait=True, cancel_futures=True)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise RunnerError(
            "--backend ray needs Ray, the optional `ray` extra of rlcore: "
            'pip install -e ".[ray]"  (or pip install ray)'
        ) from exc
    return ray


def _ray(
    paper: str, tasks: list[list[RunSpec]], runs_dir: Path, address: str | None
) -> Iterator[dict]:
    ray = _import_ray()
    started_here = not ray.is_initialized()
    if started_here:
        env_vars = dict.fromkeys(_THREAD_VARS, "1")
        if address is None:
            # A local instance: its workers import this checkout through PYTHONPATH.
            env_vars["PYTHONPATH"] = os.pathsep.join(
                p for p in (str(PROJECT_ROOT), os.environ.get("PYTHONPATH")) if p
            )
            ray.init(runtime_env={"env_vars": env_vars}, include_dashboard=False)
        else:
            # A cluster: ship this checkout's packages so every node runs the driver's code.
            import envs
            import experiments
            import rlcore

            ray.init(
                address=address,
                runtime_env={"env_vars": env_vars, "py_modules": [rlcore, envs, experiments]},
            )
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_run_task)
        refs = {remote.remote(paper, *_task_args(t, runs_dir), True): t for t in tasks}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            task = refs[done[0]]
            try:
                outcomes = ray.get(done[0])
            except Exception as exc:  # the task's worker died or could not start
                outcomes = [
                    {"run_id": s.run_id, "ok": False, "error": f"ray task failed: {exc}"}
                    for s in task
                ]
            for outcome in outcomes:
                if outcome["ok"]:
                    _unpack(outcome, runs_dir / outcome["run_id"])
                yield outcome
    finally:
        if started_here:
            ray.shutdown()


# --------------------------------------------------------------------------- driver


def default_command(argv: Sequence[str] | None = None) -> str:
    """The command line that reproduces this invocation."""
    args = sys.argv[1:] if argv is None else list(argv)
    return "python -m experiments.reproduce " + shlex.join(args)


def run_paper(
    paper: str,
    *,
    out_dir: str | Path = "results",
    quick: bool = False,
    seeds: int | None = None,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
    command: str | None = None,
    progress: bool = True,
    population: bool | None = None,
) -> RunSummary:
    """Run every not-yet-finished run of `paper`, then write its report into out_dir/paper/.

    seeds=None uses the paper's DEFAULT_SEEDS (1 with quick); workers=None uses every core;
    workers=1 runs serially in this process (which then also keeps one torch/OpenMP thread,
    so results do not depend on the worker count). Quick runs go to runs-quick/, full ones
    to runs/. A failed run is reported and the rest go on; see RunSummary.failed.
    population (None: `RLCORE_POPULATION`, default on) trains the runs of a variant that
    differ only in seed as one rlcore.Population where the algorithm batches (`plan_tasks`);
    each run still gets its own folder and results, as if trained alone.
    """
    t0 = time.perf_counter()
    started_at = datetime.now(timezone.utc).isoformat(timespec="seconds")
    module = load_paper(paper)
    if backend not in ("local", "ray"):
        raise RunnerError(f"backend must be 'local' or 'ray', got {backend!r}")
    if backend == "ray":
        _import_ray()  # fail before any work if it is missing
    if seeds is None:
        seeds = 1 if quick else int(getattr(module, "DEFAULT_SEEDS", 5))
    if seeds < 1:
        raise RunnerError(f"--seeds must be >= 1, got {seeds}")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise RunnerError(f"--workers must be >= 1, got {workers}")

    specs = list(module.runs(quick=quick, seeds=seeds))
    ids = [s.run_id for s in specs]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise RunnerError(f"paper {paper!r} declares duplicate run ids: {', '.join(dup)}")

    paper_dir = Path(out_dir) / paper
    # Quick runs live apart so a smoke run never overwrites (or is resumed as) a full one.
    runs_dir = paper_dir / ("runs-quick" if quick else "runs")
    todo = [s for s in specs if not _is_done(s, runs_dir / s.run_id)]
    n_resumed = len(specs) - len(todo)
    population = population_enabled() if population is None else population
    tasks = plan_tasks(todo, workers, population)

    if not tasks:
        outcomes: Iterator[dict] = iter(())
    elif backend == "ray":
        outcomes = _ray(paper, tasks, runs_dir, address)
    elif workers == 1 or len(tasks) == 1:
        outcomes = _serial(paper, tasks, runs_dir)
    else:
        outcomes = _pool(paper, tasks, runs_dir, min(workers, len(tasks)))

    failed: dict[str, str] = {}
    bar = tqdm(
        total=len(specs),
        initial=n_resumed,
        desc=paper,
        unit="run",
        disable=not progress,
        dynamic_ncols=True,
    )
    with bar:
        for outcome in outcomes:
            if not outcome["ok"]:
                failed[outcome["run_id"]] = outcome["error"]
                msg = f"[{paper}] run {outcome['run_id']} FAILED:\n{outcome['error']}"
                tqdm.write(msg, file=sys.stderr)
            bar.update(1)
            bar.set_postfix(failed=len(failed), refresh=False)

    results = [
        load_result(s, runs_dir / s.run_id)
        for s in specs
        if (runs_dir / s.run_id / "result.json").exists()
    ]
    context = ReportContext(
        paper=paper,
        title=getattr(module, "TITLE", paper),
        command=command or default_command(),
        quick=quick,
        seeds=seeds,
        backend=backend,
        workers=workers,
        specs=specs,
        failed=dict(failed),
        n_resumed=n_resumed,
        wall_time_s=time.perf_counter() - t0,
        paper_budget=getattr(module, "PAPER_BUDGET", "not stated"),
        versions=versions(),
        machine={
            **machine(),
            "backend": backend,
            "workers": str(workers),
            "seed populations": "on" if population else "off",
        },
        started_at=started_at,
    )
    report_path = _report(module, results, paper_dir, context, failed)
    return RunSummary(
        paper=paper,
        n_runs=len(specs),
        n_resumed=n_resumed,
        n_executed=len(todo),
        failed=failed,
        report_path=report_path,
        wall_time_s=time.perf_counter() - t0,
    )


def _report(
    module: Any,
    results: list[RunResult],
    paper_dir: Path,
    context: ReportContext,
    failed: dict[str, str],
) -> Path | None:
    """Call the paper's report() and make sure report.md carries the provenance block."""
    path = paper_dir / "report.md"
    if not results:
        atomic_write_text(
            path, f"# {context.title}\n\nNo run finished.\n\n" + context.provenance_markdown([])
        )
        return path
    (paper_dir / "figures").mkdir(parents=True, exist_ok=True)
    (paper_dir / "tables").mkdir(parents=True, exist_ok=True)
    try:
        module.report(results, paper_dir, context)
    except Exception:
        failed["report"] = traceback.format_exc()
        print(f"[{context.paper}] report FAILED:\n{failed['report']}", file=sys.stderr)
        return None
    text = path.read_text() if path.exists() else f"# {context.title}\n"
    if PROVENANCE_MARKER not in text:
        head, sep, rest = text.partition("\n")
        text = head + sep + "\n" + context.provenance_markdown(results) + "\n" + rest
        atomic_write_text(path, text)
    return path
