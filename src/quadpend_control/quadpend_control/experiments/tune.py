"""``quadpend tune``: Optuna multi-objective search over weight / gain ranges with the sweep worker.

Trials are asked from the study in batches of the backend's size, flown by the same backends as a sweep
(local process pool or Ray) and told back (ask-and-tell), so one code path runs every headless run and
Optuna's thread-based ``n_jobs`` (no help for CPU-bound Python) is not used. The study lives in an RDB
storage: by default ``sqlite:///DIR/study.db`` (embedded, no server); several machines can work on one
study by giving each the same ``--storage`` URL (e.g. PostgreSQL) and spec. A run that diverges or fails
is told as a failed trial. Every trial in flight records a heartbeat in the storage, so a trial whose invocation
was killed (kill -9, a lost machine) is failed by the next invocation once its heartbeat is older than
:data:`HEARTBEAT_GRACE_S` (Optuna's ``fail_stale_trials``; ``Study.optimize`` runs the same heartbeat for its
one trial, ask-and-tell has none of its own).

The best configuration is the Pareto-optimal trial closest to the utopia point after scaling each
objective to [0, 1] over the Pareto set (the knee of the front); it is written as an overlay YAML that
``quadpend run --config`` and ``quadpend headless --config`` accept.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import signal
import threading
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
import yaml

from quadpend_control.experiments import spec as specs
from quadpend_control.experiments.backends import make_backend
from quadpend_sim.errors import ConfigError, make_directory, write_whole
from quadpend_sim.settings import config

#: How often a trial in flight records its heartbeat (s), and how old a RUNNING trial's heartbeat must be for
#: another invocation to fail it: far above any pause of the heartbeat thread, so a live trial is never failed.
HEARTBEAT_S = 5
HEARTBEAT_GRACE_S = 30


@dataclass(frozen=True)
class TuneResult:
    trials: int                      # complete trials in the study
    pareto: list[dict[str, Any]]     # {"number", "params", "values"} of each Pareto-optimal trial
    best_values: dict[str, float]    # objectives of the chosen trial
    overlay_path: Path
    #: numbers of the trials a killed invocation left RUNNING that this one failed (stale heartbeat)
    stale_failed: list[int] = field(default_factory=list)
    #: Ctrl-C stopped it: the outputs are those of the trials completed by then
    interrupted: bool = False


@contextlib.contextmanager
def _heartbeat_api():
    """Optuna's heartbeat API without its warnings: it is experimental (pinned in ros2_ws/constraints.txt, so its
    interface is this version's), and ``ask`` warns that heartbeats are meant for ``Study.optimize``, whose thread
    :class:`Heartbeats` replaces."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")
        yield


class CtrlC:
    """Ctrl-C (SIGINT) while a tune runs, made reliable.

    It raises KeyboardInterrupt as usual, except inside :meth:`deferred` blocks (an ask, a tell with the trial's
    removal from those in flight), which it never cuts in two: there it is held until the block ends. And it is
    remembered, so that one raised inside a finaliser, where Python prints it and drops it (sqlalchemy's session
    clean-up runs in such callbacks), still stops the tune at the next :meth:`check`. Installed only in the main
    thread, where Python runs signal handlers.
    """

    def __init__(self) -> None:
        self.seen = False
        self._deferring = 0
        self._installed = False
        self._previous = None

    def __enter__(self) -> CtrlC:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
            self._installed = True
        return self

    def __exit__(self, *exc) -> None:
        if self._installed:  # None: a handler set from C, which Python can only put back as the default
            signal.signal(signal.SIGINT, signal.SIG_DFL if self._previous is None else self._previous)

    def _handler(self, signum, frame) -> None:
        self.seen = True
        if not self._deferring:
            raise KeyboardInterrupt

    def check(self) -> None:
        if self.seen:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self, check: bool = True):
        self._deferring += 1
        try:
            yield
        finally:
            self._deferring -= 1
        if check:
            self.check()


class Heartbeats:
    """Record the heartbeat of every trial in ``pending`` (the trials in flight) every :data:`HEARTBEAT_S`, from
    a thread of its own: a batch of runs blocks the main thread for longer than the grace period may allow."""

    def __init__(self, storage: optuna.storages.RDBStorage, pending: dict[str, optuna.trial.Trial]) -> None:
        self.storage = storage
        self.pending = pending
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="tune-heartbeat", daemon=True)
        self._thread.start()

    def record(self, trial: optuna.trial.Trial) -> None:
        self.storage.record_heartbeat(trial._trial_id)  # Trial has no public id; Optuna's own thread uses this one

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            for trial in tuple(self.pending.values()):
                try:
                    self.record(trial)
                except Exception:  # a storage hiccup (a locked sqlite file): the next beat tries again
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def _overlay(layers: config.Layers, items: list[str]) -> dict[str, Any]:
    """A ROS params YAML mapping that sets exactly the keys of the ``--set`` items."""
    applied = config.apply_overrides(layers, items)
    document: dict[str, Any] = {}
    for item in items:
        name = item.partition("=")[0]
        head, dot, rest = name.partition(".")
        own_section = dot and head in layers and head != config.SHARED
        node, key = (head, rest) if own_section else (config.SHARED, name)
        value = applied[node][key]
        section = document.setdefault(node, {config.PARAMS_KEY: {}})[config.PARAMS_KEY]
        *parents, leaf = key.split(".")
        for parent in parents:
            section = section.setdefault(parent, {})
        section[leaf] = value
    return document


def knee(values: list[list[float]]) -> int:
    """Index of the point closest to the utopia point after min-max scaling each objective."""
    columns = list(zip(*values, strict=True))
    low = [min(c) for c in columns]
    span = [(max(c) - min(c)) or 1.0 for c in columns]
    return min(range(len(values)), key=lambda i: math.fsum(((v - lo) / s) ** 2 for v, lo, s in
                                                           zip(values[i], low, span, strict=True)))


def _distribution(spec_path: Path, text: str, parameter: specs.TuneParameter, integer: bool):
    """The Optuna distribution of one tuned key: integers for an integer key, whose bounds must be integers."""
    if not integer:
        return optuna.distributions.FloatDistribution(parameter.low, parameter.high, log=parameter.log)
    if not (parameter.low.is_integer() and parameter.high.is_integer()):
        raise ConfigError(f"{spec_path}: parameters: {text!r} is an integer key: low and high must be integers, "
                          f"got low={parameter.low!r} high={parameter.high!r}")
    return optuna.distributions.IntDistribution(int(parameter.low), int(parameter.high), log=parameter.log)


def _fingerprint(spec: specs.TuneSpec, base: config.Layers, distributions: dict) -> dict[str, Any]:
    """What makes two invocations the same study: the base configuration (paper.yaml + overlays + ``set``, by
    value, so machines with other paths agree), the outer loop, the tuned keys' ranges and the objectives."""
    return {"config": specs.config_hash(spec.outer, base), "outer": spec.outer,
            "parameters": {text: optuna.distributions.distribution_to_json(d) for text, d in distributions.items()},
            "objectives": list(spec.objectives)}


def _same(field: str, theirs: Any, ours: Any) -> bool:
    """One field of two fingerprints alike; the ranges compared as distributions, not as JSON text (whose key
    order is Optuna's own)."""
    if field != "parameters" or not isinstance(theirs, dict) or set(theirs) != set(ours):
        return theirs == ours
    try:
        return all(optuna.distributions.json_to_distribution(theirs[text])
                   == optuna.distributions.json_to_distribution(ours[text]) for text in ours)
    except (TypeError, ValueError, KeyError):
        return False


def _claim(study: optuna.Study, storage: str, fingerprint: dict[str, Any]) -> None:
    """Mark a new study as this spec's; refuse one that another spec (other keys, ranges, objectives or base
    configuration) began: its trials would be mixed with these, and ``best.yaml`` could pair this spec's ``set``
    with a trial flown under another configuration."""
    theirs = study.user_attrs.get("spec")
    if theirs is None and not study.trials:
        study.set_user_attr("spec", fingerprint)
        return
    if not isinstance(theirs, dict):
        differs = "has trials but no record of the spec that began them"
    else:
        field = next((name for name in fingerprint if not _same(name, theirs.get(name), fingerprint[name])), None)
        if field is None and set(theirs) <= set(fingerprint):
            return
        differs = ("was made by a spec with other "
                   + {"config": "base configuration", None: "fields"}.get(field, str(field)))
    raise ConfigError(f"study {study.study_name!r} in {storage!r} {differs}; give this spec another name "
                      "or --out")


def run_study(spec: specs.TuneSpec, spec_path: Path, out: Path, storage: str | None = None,
              trials: int | None = None, backend: str = "local", workers: int | None = None,
              address: str | None = None) -> TuneResult:
    """Add ``trials`` (default: the spec's) trials to the study and write DIR/pareto.csv and DIR/best.yaml.

    Raises
    ------
    ConfigError
        A bad spec key or value, a non-numeric parameter, a storage URL Optuna cannot open.
    """
    overlays, base = specs.base_layers(spec, spec_path)
    keys = [specs.resolve_key(base, text, f"{spec_path}: parameters") for text in spec.parameters]
    distributions = {}
    for key, parameter in zip(keys, spec.parameters.values(), strict=True):
        value = specs._value(base, key)
        if not specs.is_numeric(value):
            raise ConfigError(f"{spec_path}: parameters: {key.text!r} is not a numeric key "
                              f"(its value is {value!r})")
        distributions[key.text] = _distribution(spec_path, key.text, parameter, integer=isinstance(value, int))
    for name in spec.objectives:
        if name not in specs.METRICS:
            raise ConfigError(f"{spec_path}: objectives: unknown metric {name!r}")
    if trials is not None and trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {trials}")
    count = trials if trials is not None else spec.trials
    out = Path(out)
    make_directory(out)
    storage = storage or f"sqlite:///{(out / 'study.db').resolve()}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    from sqlalchemy.exc import SQLAlchemyError  # Optuna's RDB storage: an unknown dialect, a database it cannot open

    stale_failed: list[int] = []
    try:
        with _heartbeat_api():
            rdb = optuna.storages.RDBStorage(
                storage, heartbeat_interval=HEARTBEAT_S, grace_period=HEARTBEAT_GRACE_S,
                heartbeat_stale_trial_callback=lambda _study, trial: stale_failed.append(trial.number))
        study = optuna.create_study(study_name=spec.name, storage=rdb, load_if_exists=True,
                                    directions=["minimize"] * len(spec.objectives))
    except (ValueError, ImportError, RuntimeError, SQLAlchemyError) as error:
        raise ConfigError(f"--storage {storage!r}: {str(error).splitlines()[0]}") from None
    _claim(study, storage, _fingerprint(spec, base, distributions))
    with _heartbeat_api():
        optuna.storages.fail_stale_trials(study)
    # seeded by the spec's seed, and once the study holds trials by the number of them too: a study resumed (or
    # joined by a second machine) draws new points instead of the first invocation's again, and the same
    # sequence of invocations repeats its trials
    seed = spec.seed if not study.trials else specs.sample_seed(spec.seed, len(study.trials)) % 2**32
    study.sampler = optuna.samplers.TPESampler(seed=seed)
    runner = make_backend(backend, workers, address)
    batch_size = runner.workers
    pending: dict[str, optuna.trial.Trial] = {}
    heartbeats = Heartbeats(rdb, pending)
    interrupted = False
    with CtrlC() as ctrl_c:
        try:
            done = 0
            while done < count:
                tasks = []
                for _ in range(min(batch_size, count - done)):
                    with ctrl_c.deferred(), _heartbeat_api():  # a trial asked is in pending: the finally fails it
                        trial = study.ask(distributions)
                        pending[str(trial.number)] = trial
                        heartbeats.record(trial)  # a kill before the thread's first beat: stale, not beatless
                        items = specs.set_items(base, keys, [trial.params[key.text] for key in keys])
                        trial.set_user_attr("overrides", items)
                    layers = config.apply_overrides(base, items)
                    digest = specs.config_hash(spec.outer, layers)
                    tasks.append(specs.RunTask(str(trial.number), digest, spec.outer, trial.number, spec.seed,
                                               dict(trial.params), tuple(items), layers))
                for run_id, outcome in runner.run(tasks):
                    trial = pending[run_id]
                    objectives = [outcome.metrics.get(name) for name in spec.objectives]
                    with ctrl_c.deferred():  # told and out of pending together
                        # skip_if_finished: another invocation may have failed it (a heartbeat it saw stale)
                        if outcome.status == "ok" and all(v is not None for v in objectives):
                            study.tell(trial, objectives, skip_if_finished=True)
                        else:
                            missing = [n for n, v in zip(spec.objectives, objectives, strict=True) if v is None]
                            reason = outcome.reason if outcome.status != "ok" else f"no value of {', '.join(missing)}"
                            trial.set_user_attr("reason", reason or "no metric")
                            study.tell(trial, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)
                        del pending[run_id]
                done += len(tasks)
                with ctrl_c.deferred(), _heartbeat_api():
                    optuna.storages.fail_stale_trials(study)  # a killed invocation's trials that went stale
        except KeyboardInterrupt:
            interrupted = True
        finally:
            with ctrl_c.deferred(check=False):  # a second Ctrl-C must not leave the trials in flight RUNNING
                try:
                    heartbeats.close()
                    for trial in pending.values():
                        study.tell(trial, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)
                finally:
                    runner.close()
        interrupted = interrupted or ctrl_c.seen  # one that came during the clean-up
    if interrupted and not study.best_trials:
        raise KeyboardInterrupt
    best = study.best_trials
    if not best:
        reasons = sorted({t.user_attrs.get("reason", "?") for t in study.get_trials(
            states=(optuna.trial.TrialState.FAIL,))})
        raise ConfigError(f"no trial of study {spec.name!r} completed; the failed trials' reasons: "
                          + "; ".join(reasons[:3]) + (f" (and {len(reasons) - 3} more)" if len(reasons) > 3 else ""))
    # after Ctrl-C too: the completed trials' front, as an interrupted sweep keeps its finished runs
    pareto, best_values, overlay_path = _write_outputs(study, spec, spec_path, out, keys, overlays)
    completed = len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)))
    return TuneResult(completed, pareto, best_values, overlay_path, sorted(stale_failed), interrupted)


def _write_outputs(study: optuna.Study, spec: specs.TuneSpec, spec_path: Path, out: Path, keys: list,
                   overlays: tuple[Path, ...]) -> tuple[list[dict[str, Any]], dict[str, float], Path]:
    """DIR/pareto.csv and DIR/best.yaml from the study's completed trials (it has at least one)."""
    best = study.best_trials
    pareto = [{"number": t.number, "params": t.params,
               "values": dict(zip(spec.objectives, t.values, strict=True))} for t in best]
    rows = io.StringIO()
    writer = csv.writer(rows)
    writer.writerow(["trial", *[k.text for k in keys], *spec.objectives])
    for entry in pareto:
        writer.writerow([entry["number"], *[entry["params"][k.text] for k in keys], *entry["values"].values()])
    write_whole(out / "pareto.csv", rows.getvalue())
    chosen = best[knee([list(t.values) for t in best])]
    overlay_path = out / "best.yaml"
    header = (f"# quadpend tune {spec_path}: trial {chosen.number} of study {spec.name!r}, "
              + ", ".join(f"{n} = {v:.6g}" for n, v in zip(spec.objectives, chosen.values, strict=True))
              + f"\n# use: quadpend run --outer {spec.outer} --config {overlay_path}"
              + "".join(f" --config {p}" for p in overlays) + "\n")
    # the spec's own `set` keys and the tuned ones: the whole difference from paper.yaml + overlays
    plugins = specs.plugin_sections(spec)
    document = _overlay(config.load_config(overlays, extra_sections=plugins),
                        [*spec.overrides, *chosen.user_attrs["overrides"]])
    write_whole(overlay_path, header + yaml.safe_dump(document, default_flow_style=None, sort_keys=False))
    config.load_config([*overlays, overlay_path], extra_sections=plugins)  # it must load as quadpend run will
    return pareto, dict(zip(spec.objectives, chosen.values, strict=True)), overlay_path
