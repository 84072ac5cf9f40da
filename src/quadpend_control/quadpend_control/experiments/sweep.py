"""Run a sweep plan: skip what DIR already holds, execute the rest, write rows as they finish.

Rows are flushed to a new Parquet part at most every ``flush_every_s`` seconds (default 5), at the end
and on Ctrl-C, so a kill -9 loses at most the runs finished in that window; a resumed sweep runs them again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

import quadpend_control
from quadpend_control.experiments.backends import check_backend, make_backend
from quadpend_control.experiments.spec import Plan
from quadpend_control.experiments.store import ResultStore, row, write_plan
from quadpend_sim.errors import make_directory
from quadpend_sim.provenance import source_revision


@dataclass(frozen=True)
class SweepSummary:
    total: int          # runs in the plan
    skipped: int        # already in DIR
    ok: int
    failed: int         # diverged or error, this invocation
    interrupted: bool


def software_version() -> str:
    """quadpend_control's version and, from a git checkout, the commit (``0.1.0+g1a2b3c4[.dirty]``)."""
    version = quadpend_control.__version__
    revision = source_revision()
    if revision is None:
        return version
    return f"{version}+g{revision.commit}{'.dirty' if revision.modified else ''}"


class _RateColumn(ProgressColumn):
    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:.2f} runs/s" if speed else "- runs/s")


def run_plan(plan: Plan, directory: Path, backend: str = "local", workers: int | None = None,
             address: str | None = None, flush_every_s: float = 5.0,
             console: Console | None = None) -> SweepSummary:
    """Execute the runs of ``plan`` missing from ``directory``; Ctrl-C keeps every finished run.

    Raises
    ------
    ConfigError
        Busy or incompatible directory, bad backend options, a Ray address that does not answer.
    """
    directory = Path(directory)
    check_backend(backend, workers, address)  # before the directory is made
    make_directory(directory)
    store = ResultStore(directory, plan)
    console = console or Console(stderr=True)
    failed = 0
    interrupted = False
    try:
        write_plan(directory, plan)
        done = store.done_hashes()
        others = len(done - {t.config_hash for t in plan.tasks})
        if others:  # a run's identity is its resolved configuration: changed defaults make every run new
            console.print(f"quadpend sweep: {directory} holds {others} runs that are not in this plan (flown by "
                          "another spec, or before the spec, its configuration or the defaults changed); sweep "
                          "report counts them too", markup=False, highlight=False)
        todo = [t for t in plan.tasks if t.config_hash not in done]
        skipped = len(plan.tasks) - len(todo)
        by_id = {t.run_id: t for t in todo}
        version = software_version()
        if todo:
            runner = make_backend(backend, workers, address)
            columns = [TextColumn(f"[bold]{plan.spec.name}"), BarColumn(), MofNCompleteColumn(),
                       TextColumn("failed {task.fields[failed]}"), _RateColumn(), TimeElapsedColumn(),
                       TextColumn("ETA"), TimeRemainingColumn()]
            try:
                with Progress(*columns, console=console, transient=False) as progress:
                    bar = progress.add_task("runs", total=len(todo), failed=0)
                    last_flush = time.monotonic()
                    for run_id, outcome in runner.run(todo):
                        store.append(row(by_id[run_id], outcome, plan.metrics, version))
                        failed += outcome.status != "ok"
                        progress.update(bar, advance=1, failed=failed)
                        if time.monotonic() - last_flush >= flush_every_s:
                            store.flush()
                            last_flush = time.monotonic()
            except KeyboardInterrupt:
                interrupted = True
            finally:
                runner.close()
        store.flush()
        # counted from the table, so that a Ctrl-C between keeping a run and counting it cannot make the summary
        # disagree with what was written
        ok, failed = store.status_counts(excluding=done)
    finally:
        store.close()
    return SweepSummary(len(plan.tasks), skipped, ok, failed, interrupted)
