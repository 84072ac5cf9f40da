"""Sweep results on disk: a directory of Parquet part files, written atomically, keyed by config hash.

Layout of a sweep directory ``DIR``::

    DIR/sweep.json          the plan (spec file, factors, metrics, replay data of every run)
    DIR/runs/part-*.parquet one file per flush; pyarrow.dataset.dataset("DIR/runs") reads them all
    DIR/.lock               held (flock) while a sweep writes, so two sweeps never share DIR

A part is written to a hidden temporary name and renamed into place, so after a kill -9 at any moment
every part is complete (pyarrow's dataset reader ignores the hidden leftovers, and opening the store
removes them). A run is in the table once: a resumed sweep skips every config hash already written.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
import uuid
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from quadpend_control.experiments.spec import Plan, RunTask, is_numeric
from quadpend_sim.errors import ConfigError, write_whole

RUNS_DIR = "runs"
PLAN_FILE = "sweep.json"
_INT_METRICS = {"num_ticks", "mpc_failures"}


def _arrow_type(value: Any) -> pa.DataType:
    if isinstance(value, bool):
        return pa.bool_()
    if isinstance(value, int):
        return pa.int64()
    if isinstance(value, float):
        return pa.float64()
    if isinstance(value, str):
        return pa.string()
    if isinstance(value, list) and value:
        return pa.list_(_arrow_type(value[0]))
    raise ConfigError(f"a factor value {value!r} cannot be stored in a Parquet column")


def schema(plan: Plan) -> pa.Schema:
    """Row schema: ids, outer, sample, seed, one column per factor, per metric, status, timing, version."""
    example = plan.tasks[0].factors if plan.tasks else {}
    fields = [pa.field("run_id", pa.string()), pa.field("config_hash", pa.string()),
              pa.field("outer", pa.string()), pa.field("sample", pa.int64()), pa.field("seed", pa.int64())]
    fields += [pa.field(name, _arrow_type(example[name])) for name in plan.factor_names]
    fields += [pa.field(m, pa.int64() if m in _INT_METRICS else pa.float64()) for m in plan.metrics]
    fields += [pa.field("status", pa.string()), pa.field("reason", pa.string()),
               pa.field("wall_time_s", pa.float64()), pa.field("software_version", pa.string()),
               pa.field("finished_utc", pa.string())]
    return pa.schema(fields)


def row(task: RunTask, outcome, metrics: tuple[str, ...], version: str) -> dict[str, Any]:
    """The result row of ``task`` (every factor, the seed, every metric, status, timing, version)."""
    out: dict[str, Any] = {"run_id": task.run_id, "config_hash": task.config_hash, "outer": task.outer,
                           "sample": task.sample, "seed": task.seed}
    out.update(task.factors)
    for name in metrics:
        value = outcome.metrics.get(name)
        out[name] = value if value is None or is_numeric(value) else None
    out.update(status=outcome.status, reason=outcome.reason, wall_time_s=outcome.wall_time_s,
               software_version=version, finished_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    return out


class ResultStore:
    """The runs of one sweep directory; ``append`` buffers rows, ``flush`` writes them as one part.

    Raises
    ------
    ConfigError
        When another sweep holds the directory, or the directory holds a sweep with other columns.
    """

    def __init__(self, directory: Path, plan: Plan | None = None) -> None:
        self.directory = Path(directory)
        self.runs_dir = self.directory / RUNS_DIR
        self._lock_file = None
        self._buffer: list[dict[str, Any]] = []
        self.schema = schema(plan) if plan is not None else None
        if plan is not None:
            self.runs_dir.mkdir(parents=True, exist_ok=True)
            self._lock()
            for leftover in self.runs_dir.glob(".tmp-*"):
                leftover.unlink()  # a part a killed sweep did not finish writing
            if self.existing_schema() not in (None, self.schema):
                self.close()
                raise ConfigError(f"{self.directory} holds a sweep with other factors or metrics; "
                                  f"use a new --out directory")

    def _lock(self) -> None:
        self._lock_file = open(self.directory / ".lock", "w")
        try:
            fcntl.flock(self._lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock_file.close()
            self._lock_file = None
            raise ConfigError(f"{self.directory} is in use by another sweep") from None

    def parts(self) -> list[Path]:
        return sorted(self.runs_dir.glob("part-*.parquet")) if self.runs_dir.is_dir() else []

    def existing_schema(self) -> pa.Schema | None:
        parts = self.parts()
        return pq.read_schema(parts[0]).remove_metadata() if parts else None

    def table(self) -> pa.Table:
        """Every written row (an empty table with the schema when nothing is written yet)."""
        parts = self.parts()
        if not parts:
            if self.schema is None:
                raise ConfigError(f"{self.directory}: no sweep results here "
                                  f"({RUNS_DIR}/ is empty or missing)")
            return self.schema.empty_table()
        return ds.dataset([str(p) for p in parts], format="parquet").to_table()

    def done_hashes(self) -> set[str]:
        if not self.parts():
            return set()
        return set(self.table().column("config_hash").to_pylist())

    def append(self, values: dict[str, Any]) -> None:
        self._buffer.append(values)

    @property
    def pending(self) -> int:
        return len(self._buffer)

    def flush(self) -> None:
        """Write the buffered rows as one new part (atomically: temporary file, fsync, rename)."""
        if not self._buffer:
            return
        # the rows leave the buffer before the part exists, and come back only if it was not written: a Ctrl-C
        # between the rename and clearing the buffer wrote them twice
        rows, self._buffer = self._buffer, []
        name = f"part-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{uuid.uuid4().hex[:12]}.parquet"
        temporary = self.runs_dir / f".tmp-{name}"
        try:
            pq.write_table(pa.Table.from_pylist(rows, schema=self.schema), temporary)
            with open(temporary, "rb") as handle:
                os.fsync(handle.fileno())
            os.replace(temporary, self.runs_dir / name)
        except BaseException:
            if not (self.runs_dir / name).exists():
                self._buffer[:0] = rows
            raise

    def status_counts(self, excluding: set[str]) -> tuple[int, int]:
        """``(ok, not ok)`` of the written rows whose ``config_hash`` is not in ``excluding``."""
        if not self.parts():
            return 0, 0
        columns = self.table().select(["config_hash", "status"]).to_pydict()
        statuses = [status for config_hash, status in zip(columns["config_hash"], columns["status"], strict=True)
                    if config_hash not in excluding]
        ok = statuses.count("ok")
        return ok, len(statuses) - ok

    def close(self) -> None:
        """Release the directory (safe to call twice); unflushed rows are dropped, call flush first."""
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None


def write_plan(directory: Path, plan: Plan) -> None:
    """``sweep.json``: what ``sweep show`` and ``sweep report`` need (atomically replaced)."""
    data = {"name": plan.spec.name, "spec_path": str(plan.spec_path.resolve()),
            "overlays": [str(p) for p in plan.overlays], "grid_factors": [k.text for k in plan.grid_keys],
            "monte_carlo_factors": [k.text for k in plan.mc_keys], "metrics": list(plan.metrics),
            "outer": list(plan.spec.outer),
            "runs": {t.run_id: {"outer": t.outer, "overlays": [str(p) for p in plan.overlays],
                                "overrides": list(t.overrides)} for t in plan.tasks}}
    path = Path(directory) / PLAN_FILE
    old = json.loads(path.read_text()) if path.is_file() else None
    if old is not None:  # a different spec into the same DIR: keep replay data of the earlier runs
        earlier = {run_id: {"overlays": old.get("overlays", []), **run} for run_id, run in old.get("runs", {}).items()}
        data["runs"] = {**earlier, **data["runs"]}
    write_whole(path, json.dumps(data, indent=1))


def read_plan(directory: Path) -> dict[str, Any]:
    path = Path(directory) / PLAN_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{directory}: not a sweep directory (no {PLAN_FILE})") from None
    except (OSError, ValueError) as error:
        raise ConfigError(f"{path}: unreadable: {error}") from None
