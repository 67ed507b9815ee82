"""The experiments of ``cargo xtask reproduce`` on a Ray cluster: one run a Ray task.

The plan is data (``mts3 reproduce --plan-only DIR``: a ``config.toml`` per distinct run and
``manifest.jsonl``); this module writes it, runs its runs as Ray tasks — the largest expected
cost first, ``num_cpus`` = the run's ``threads`` — and tabulates the finished run folders as
``mts3 reproduce --report`` does::

    import mts3.ray
    md = mts3.ray.reproduce("auto", "/shared/mts3-reproduce", quick=True, only=["maze2d"])

or ``python -m mts3.ray reproduce --address auto --storage /shared/mts3-reproduce --quick``.

Each task executes its run exactly as the local ``mts3 reproduce`` does (the same Rust
function, :func:`mts3._mts3.reproduce_run`): same seed, same numbers, whichever node trains it.
Storage layout: the run folders under ``STORAGE/DATASET/KIND-seedS-KEY`` (as ``mts3 reproduce
--out STORAGE`` makes them), the plan under ``STORAGE/plan``.

- **A worker or node that dies**: Ray retries the task (``max_retries``); the retry resumes
  the run from its last training state in the run folder and ends with the same bytes as an
  uninterrupted run. A task waits while another process holds the run folder's lock, so a
  folder never has two writers.
- **A driver that was stopped**: calling it again skips the finished runs.
- **No shared file system** (``shared_storage=False``): each task trains in a folder of its
  node's temporary directory and returns the finished run folder's files to the driver, which
  writes them into ``storage``; a retry then resumes only on the same node.

Ray is an optional dependency: ``pip install ./crates/python[ray]``.
"""

from __future__ import annotations

import fcntl
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence

from .. import _mts3

__all__ = [
    "PlannedRun",
    "Progress",
    "read_plan",
    "reproduce",
    "run_plan",
    "write_plan",
]

PLAN_DIR = "plan"
MANIFEST_FILE = "manifest.jsonl"
LOCK_FILE = ".mts3.lock"


def _ray():
    try:
        import ray
    except ImportError as e:  # pragma: no cover - exercised without the extra
        raise ImportError(
            "mts3.ray needs Ray: pip install './crates/python[ray]' (or pip install 'ray[tune]')"
        ) from e
    return ray


@dataclass
class PlannedRun:
    """A line of ``manifest.jsonl``: one distinct run of the plan."""

    key: str
    dir: str
    dataset: str
    kind: str
    seed: int
    threads: int
    epochs: int
    long_horizon: bool
    expected_cost_s: float
    line: str = field(repr=False)

    @staticmethod
    def parse(line: str) -> "PlannedRun":
        d = json.loads(line)
        return PlannedRun(
            key=d["key"],
            dir=d["dir"],
            dataset=d["dataset"],
            kind=d["kind"],
            seed=d["seed"],
            threads=d["threads"],
            epochs=d["epochs"],
            long_horizon=d["long_horizon"],
            expected_cost_s=d["expected_cost_s"],
            line=line,
        )


def write_plan(
    plan_dir: "os.PathLike[str] | str",
    *,
    budget: str = "default",
    seeds: Optional[int] = None,
    only: Sequence[str] = (),
    runs_dir: "os.PathLike[str] | str | None" = None,
) -> Dict[str, Any]:
    """Writes the plan (``mts3 reproduce --plan-only``) into ``plan_dir``; returns its header.
    ``runs_dir`` holds earlier runs whose epoch times count as measured costs."""
    header = _mts3.reproduce_plan(
        str(plan_dir),
        budget=budget,
        seeds=seeds,
        only=list(only),
        runs_dir=None if runs_dir is None else str(runs_dir),
    )
    return json.loads(header)


def read_plan(plan_dir: "os.PathLike[str] | str") -> List[PlannedRun]:
    """The runs of the plan in ``plan_dir``, in the manifest's order."""
    path = pathlib.Path(plan_dir) / MANIFEST_FILE
    lines = path.read_text(encoding="utf-8").splitlines()
    return [PlannedRun.parse(line) for line in lines if line.strip()]


def _finished(folder: pathlib.Path, run: PlannedRun) -> bool:
    if (folder / "diverged.txt").is_file():
        return True
    done = (folder / "checkpoint.safetensors").is_file() and (folder / "eval.json").is_file()
    return done and (not run.long_horizon or (folder / "long-horizon.json").is_file())


def _wait_for_lock(folder: pathlib.Path, poll_s: float = 1.0, timeout_s: float = 3600.0) -> None:
    """Waits while another process holds the run folder's lock (a worker Ray believes dead that
    still runs, say), so that a folder never has two writers."""
    lock = folder / LOCK_FILE
    if not lock.is_file():
        return
    deadline = time.monotonic() + timeout_s
    while True:
        with open(lock, "a+b") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pass
            else:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)
                return
        if time.monotonic() > deadline:
            raise TimeoutError(f"{folder}: still in use by another mts3 after {timeout_s:.0f} s")
        time.sleep(poll_s)


def _folder_files(folder: pathlib.Path) -> Dict[str, bytes]:
    files = {}
    for p in folder.rglob("*"):
        if p.is_file() and p.name != LOCK_FILE and not p.name.startswith("."):
            files[str(p.relative_to(folder))] = p.read_bytes()
    return files


def _write_folder(folder: pathlib.Path, files: Dict[str, bytes]) -> None:
    """Writes a run folder returned by a task as one step: into a sibling, then renamed."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    for name, data in files.items():
        p = tmp / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    if folder.exists():
        shutil.rmtree(folder)
    os.replace(tmp, folder)


def _execute(run_line: str, config_toml: str, config_file: str, out: Optional[str], progress):
    """The body of a run's Ray task: the run executed as ``mts3 reproduce`` executes it, in its
    folder under ``out`` (shared storage), or under this node's temporary directory, its files
    returned (no shared storage)."""
    run = PlannedRun.parse(run_line)
    shared = out is not None
    root = pathlib.Path(out) if shared else pathlib.Path(tempfile.gettempdir()) / "mts3-ray"
    folder = root / run.dir
    _wait_for_lock(folder)
    if progress is not None:
        progress.started.remote(run.key, os.getpid(), _node())

    def on_epoch(e: Dict[str, Any]) -> None:
        if progress is not None:
            progress.epoch.remote(
                run.key, e["epochs_done"], e["epoch_limit"], e["val_nll"], e["elapsed_s"]
            )

    result = json.loads(
        _mts3.reproduce_run(run_line, config_toml, config_file, str(root), callback=on_epoch)
    )
    if not shared:
        result["files"] = _folder_files(folder)
        # The driver keeps it now; the node's copy would only fill its disk.
        shutil.rmtree(folder, ignore_errors=True)
    return result


def _node() -> str:
    try:
        return _ray().get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - only for the progress line
        return "?"


class _ProgressStore:
    """What the tasks report, kept by a Ray actor the driver reads (no storage needed)."""

    def __init__(self) -> None:
        self.runs: Dict[str, Dict[str, Any]] = {}

    def started(self, key: str, pid: int, node: str) -> None:
        self.runs.setdefault(key, {}).update(pid=pid, node=node, started=time.time())

    def epoch(self, key: str, done: int, limit: Optional[int], val_nll: float, elapsed: float):
        self.runs.setdefault(key, {}).update(epochs=done, limit=limit, val_nll=val_nll, elapsed=elapsed)

    def snapshot(self) -> Dict[str, Dict[str, Any]]:
        return dict(self.runs)


@dataclass
class Progress:
    """The driver's view of a plan being run, given to ``on_progress`` after every change."""

    total: int
    done: int = 0
    skipped: int = 0
    failed: int = 0
    running: int = 0
    epochs: int = 0
    elapsed_s: float = 0.0
    eta_s: Optional[float] = None
    failures: Dict[str, str] = field(default_factory=dict)
    last: str = ""

    def line(self) -> str:
        eta = "–" if self.eta_s is None else f"{self.eta_s / 60:.1f} min"
        return (
            f"[{self.elapsed_s:6.0f} s] runs {self.done}/{self.total} done "
            f"({self.skipped} before), {self.running} running, {self.failed} failed; "
            f"{self.epochs} epochs; ETA {eta}" + (f" — {self.last}" if self.last else "")
        )


def _print_progress(p: Progress) -> None:
    print(p.line(), file=sys.stderr, flush=True)


def run_plan(
    plan_dir: "os.PathLike[str] | str",
    storage: "os.PathLike[str] | str",
    *,
    address: Optional[str] = None,
    shared_storage: bool = True,
    max_retries: int = 3,
    on_progress: Optional[Callable[[Progress], None]] = _print_progress,
    poll_s: float = 2.0,
    report_every_s: float = 30.0,
) -> Progress:
    """Runs the plan in ``plan_dir`` on the Ray cluster at ``address`` (``None``: the one this
    process is connected to, or a new local one; ``"local"``: a new local one), the run folders
    under ``storage``. Finished runs are skipped. ``on_progress`` hears of every run that ends
    and, while runs train, every ``report_every_s`` seconds. Returns the final progress; its
    ``failures`` name each run that failed (an error of the run, not its divergence, which is a
    result)."""
    ray = _ray()
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    plan_dir = pathlib.Path(plan_dir).resolve()
    storage = pathlib.Path(storage).resolve()
    runs = read_plan(plan_dir)
    # The largest expected cost first, so the long runs do not start last.
    runs.sort(key=lambda r: -r.expected_cost_s)
    prog = Progress(total=len(runs))
    start = time.monotonic()
    store = ray.remote(num_cpus=0)(_ProgressStore).remote()
    task = ray.remote(_execute)
    pending: Dict[Any, PlannedRun] = {}
    cost_left = 0.0
    for run in runs:
        if _finished(storage / run.dir, run):
            prog.done += 1
            prog.skipped += 1
            continue
        config_file = plan_dir / run.dir / "config.toml"
        ref = task.options(
            num_cpus=run.threads, max_retries=max_retries, name=f"mts3 {run.dir}"
        ).remote(
            run.line,
            config_file.read_text(encoding="utf-8"),
            str(config_file),
            str(storage) if shared_storage else None,
            store,
        )
        pending[ref] = run
        cost_left += run.expected_cost_s
    cost_done = 0.0
    last_report = time.monotonic()
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=poll_s)
        for ref in ready:
            run = pending.pop(ref)
            try:
                result = ray.get(ref)
            except Exception as e:  # noqa: BLE001 - a failed run is reported, the rest go on
                prog.failed += 1
                prog.failures[run.dir] = _one_line(e)
                prog.last = f"{run.dir}: failed: {prog.failures[run.dir]}"
                continue
            if not shared_storage:
                _write_folder(storage / run.dir, result.pop("files"))
            prog.done += 1
            prog.last = f"{run.dir}: {result['line']}"
            if result["status"] == "diverged":
                # Ended early, at no telling what share of its cost: not a measure of the rate.
                cost_left -= run.expected_cost_s
            else:
                cost_done += run.expected_cost_s
        snap = ray.get(store.snapshot.remote())
        prog.running = sum(1 for r in pending.values() if r.key in snap)
        prog.epochs = sum(v.get("epochs", 0) for v in snap.values())
        prog.elapsed_s = time.monotonic() - start
        rate = cost_done / prog.elapsed_s if cost_done > 0 else None
        prog.eta_s = None if rate is None else (cost_left - cost_done) / rate
        due = time.monotonic() - last_report >= report_every_s
        if on_progress is not None and (ready or (due and prog.running)):
            on_progress(prog)
            last_report = time.monotonic()
    ray.kill(store)
    return prog


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    # A task's exception arrives wrapped; its last line is the run's own message.
    return text[-1] if text else type(e).__name__


def reproduce(
    address: Optional[str],
    storage: "os.PathLike[str] | str",
    *,
    quick: bool = False,
    budget: Optional[str] = None,
    seeds: Optional[int] = None,
    only: Sequence[str] = (),
    docs: "os.PathLike[str] | str | None" = None,
    commit: Optional[str] = None,
    shared_storage: bool = True,
    max_retries: int = 3,
    on_progress: Optional[Callable[[Progress], None]] = _print_progress,
) -> str:
    """``cargo xtask reproduce`` on a Ray cluster: writes the plan of ``budget`` (``quick``,
    ``default``, ``full``, ``converge``; ``quick=True`` is ``budget="quick"``) into
    ``storage/plan``, runs it (:func:`run_plan`), and writes the tables of the finished runs as
    ``mts3 reproduce --report`` does (``storage/results.md``, ``storage/results.json`` and,
    with ``docs``, ``docs/RESULTS.md`` and its figures). Returns the markdown.

    Raises ``RuntimeError`` naming the runs that failed (after the tables of the others)."""
    if quick and budget not in (None, "quick"):
        raise ValueError(f"--quick and --budget {budget}: give one")
    budget = "quick" if quick else (budget or "default")
    storage = pathlib.Path(storage)
    plan_dir = storage / PLAN_DIR
    write_plan(plan_dir, budget=budget, seeds=seeds, only=only, runs_dir=storage)
    prog = run_plan(
        plan_dir,
        storage,
        address=address,
        shared_storage=shared_storage,
        max_retries=max_retries,
        on_progress=on_progress,
    )
    md = report(plan_dir, storage, docs=docs, commit=commit) if prog.done > 0 else ""
    if prog.failures:
        names = "; ".join(f"{d}: {why}" for d, why in prog.failures.items())
        raise RuntimeError(f"{prog.failed} of {prog.total} runs failed: {names}")
    return md


def report(
    plan_dir: "os.PathLike[str] | str",
    storage: "os.PathLike[str] | str",
    *,
    docs: "os.PathLike[str] | str | None" = None,
    commit: Optional[str] = None,
) -> str:
    """The tables of the plan's finished runs under ``storage`` (``mts3 reproduce --report
    --plan PLAN --out STORAGE``)."""
    return _mts3.reproduce_report(
        str(plan_dir),
        str(storage),
        docs=None if docs is None else str(docs),
        commit=commit,
    )
