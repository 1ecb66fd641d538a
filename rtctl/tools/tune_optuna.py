"""``rtctl tune --engine optuna``: the search as an Optuna study that processes and machines share.

Why Optuna: a well-kept library for what a search spread over processes and
machines needs, and what our own code would only approximate: a study kept in
a database that every worker joins (SQLite on one machine, any database
SQLAlchemy reaches, PostgreSQL say, across many), samplers that learn from
every trial in it (TPE, CMA-ES), and pruners.  It is an optional dependency
(``pip install 'rtctl[tune]'``), imported here only, when this engine is chosen;
the daemon never loads it.

The space, the scenarios and the score are the built-in engine's
(:mod:`rtctl.tools.tune`: ``load_space``, ``run_scenario``, ``score_summaries``),
and so is the written profile (``write_profile``).  What this engine adds:

- The study: ``--storage URL`` (default ``sqlite:///<out>.study.db``, beside
  the profile) and ``--study NAME`` (default ``tune-<space>-<run file>-<digest>``,
  the digest of the search's definition: the texts of the space, its base
  profile and the run file, and the ``--set`` overrides; so the same command
  names the same study on every machine, and a changed search never mixes
  its scores into an old study).  A study made for another definition is
  refused.  Whoever creates the study enqueues the base profile as its
  first trial, as the built-in search starts from it.
- The budget counts the trials in storage that are complete, pruned or
  running, not the failed ones (an interrupted trial is done again): the same
  command run again resumes a study up to its budget, and the commands of
  several machines share one budget.  A worker counts before it asks for a
  trial, and again after, among the trials numbered before its own: a trial
  past the budget (two workers raced for the last one) is given back
  unevaluated (failed, user attribute ``surplus``), so the budget is never
  overshot.
- Pruning: a candidate's scenarios run one by one, in the space's order;
  after each but the last the score of those so far is reported, and Optuna's
  MedianPruner stops the candidate if that is worse than the median of the
  complete trials' at the same scenario (once :func:`prune_after` trials are
  complete).  A pruned trial counts in the budget.
- ``--workers N``: N processes on this machine join the study, each with its
  own connection, sampler and seed, started together; this process watches the
  study and prints every trial that ends (any machine's), as the built-in
  search prints its candidates, then waits for the other machines' running
  trials, and writes the profile of the study's best.
- Seeds: worker i samples with the seed sequence (``--seed``, i, this host,
  the trials in the study when it joined): one worker on one machine is
  reproducible, and machines, workers and resumed runs do not repeat each
  other's draws.
- Interruption (SIGINT, SIGTERM): each worker fails its trial at the end of the
  scenario it is running (a run the signal stopped early is not scored) and
  exits; this process exits 130 saying how far the study got.  A worker killed
  outright leaves its trial running: Optuna's heartbeat (every
  :data:`HEARTBEAT` s) lets the next worker fail it :data:`GRACE` s later.
"""
from __future__ import annotations

import hashlib
import math
import os
import signal
import socket
import sys
import threading
import time
import traceback
import warnings
import zlib
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime.jsonfile import json_safe
from rtctl.runtime.progress import Counter
from rtctl.tools.tune import Range, Space, base_candidate, load_space, rounded, run_scenario, score_summaries

MISSING_OPTUNA = "optuna is not installed: pip install 'rtctl[tune]'"
SAMPLERS = ("tpe", "cmaes")
HEARTBEAT = 10          # s between a running trial's heartbeats in storage
GRACE = 60              # s without one after which a running trial is failed (its worker is gone)
POLL = 0.5              # s between looks at the study while workers run
STOP_WAIT = 60.0        # s a worker gets to end its trial once told to stop, then it is killed
OPEN_ATTEMPTS = 3       # tries at opening the storage, a second apart


@dataclass(frozen=True)
class Job:
    """What every worker needs to join the study and evaluate candidates (pickled to each)."""
    run_file: Path
    base_sets: list[str]
    space: Space
    storage: str            # the URL
    study: str
    budget: int
    sampler: str
    seed: int
    base: dict              # the base profile's values of the searched keys


class Surplus(Exception):
    """The trial this worker got is past the budget: given back unevaluated."""


class Interrupted(Exception):
    """A stop was requested (SIGINT, SIGTERM): the trial is failed, to be done again on resume."""


def optuna_module():
    """optuna, or the one-line ConfigError that says how to install it."""
    try:
        import optuna
    except ImportError:
        raise ConfigError(MISSING_OPTUNA) from None
    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
    optuna.logging.set_verbosity(optuna.logging.ERROR)     # the trials' lines are ours (_Watch)
    return optuna


# ---------------------------------------------------------------- the study's names
def default_storage(out: Path) -> str:
    """A SQLite file beside the profile: ``pid_tuned.yaml`` -> ``pid_tuned.study.db``."""
    return f"sqlite:///{out.resolve().with_suffix('.study.db')}"


def definition(space_file: Path, space: Space, run_file: Path, base_sets: list[str]) -> str:
    """A digest of what decides a trial's score: the texts of the space, its base profile and the run
    file, and the overrides (texts, not paths, so that checkouts on several machines agree)."""
    h = hashlib.sha256()
    for text in (space_file.read_text(), Path(space.profile).read_text(), run_file.read_text(), *base_sets):
        h.update(text.encode("utf-8", "surrogatepass") + b"\0")
    return h.hexdigest()


def default_study_name(space_file: Path, run_file: Path, digest: str) -> str:
    return f"tune-{space_file.stem}-{run_file.stem}-{digest[:10]}"


def shown_storage(url: str) -> str:
    """The storage URL without its password, as messages and the profile's header show it."""
    try:
        from sqlalchemy.engine import make_url
        return make_url(url).render_as_string(hide_password=True)
    except Exception:               # not a URL SQLAlchemy parses: hide all that comes before the host
        scheme, sep, rest = url.partition("://")
        return f"{scheme}{sep}***@{rest.rpartition('@')[2]}" if "@" in rest else url


def _open_storage(optuna, url: str):
    from sqlalchemy.exc import SQLAlchemyError  # optuna's own dependency

    # SQLite: wait for another worker's write instead of failing on a locked database
    engine = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {"pool_pre_ping": True}
    for attempt in range(OPEN_ATTEMPTS):
        try:
            storage = optuna.storages.RDBStorage(url, engine_kwargs=engine, heartbeat_interval=HEARTBEAT,
                                                 grace_period=GRACE)
            break
        except Exception as exc:    # a bad URL, a missing driver, a server that does not answer, or ...
            if attempt == OPEN_ATTEMPTS - 1 or not isinstance(exc, SQLAlchemyError):
                raise ConfigError(f"--storage {shown_storage(url)}: cannot open the study's storage: "
                                  f"{_one_line(exc)}") from None
            time.sleep(1.0)         # ... another command creating the same new storage's tables just now
    if storage.engine.name == "sqlite":
        _lock_at_begin(storage.engine)
    return storage


def _lock_at_begin(engine) -> None:
    """Every SQLite transaction takes the write lock as it begins (SQLAlchemy's recipe for pysqlite).

    Optuna hands a waiting trial (the enqueued base profile) to one worker by reading it with SELECT
    ... FOR UPDATE, which SQLite ignores: two workers starting together both took it (and one failed
    telling it).  Holding the lock from the read on, the second sees it taken and gets a new trial."""
    from sqlalchemy import event

    def connect(dbapi_connection, record) -> None:
        dbapi_connection.isolation_level = None          # the driver begins no transaction of its own ...

    def begin(connection) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE")    # ... this does, holding the write lock

    event.listen(engine, "connect", connect)
    event.listen(engine, "begin", begin)
    engine.dispose()            # the connections opened so far began theirs the driver's way


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def _join(optuna, job: Job, digest: str, about: dict):
    """The study, created (with the base profile enqueued) if it does not exist yet."""
    storage = _open_storage(optuna, job.storage)
    try:
        study = optuna.create_study(storage=storage, study_name=job.study, direction="minimize")
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(study_name=job.study, storage=storage)
        theirs = study.user_attrs.get("definition")
        if theirs is not None and theirs != digest:     # None: its creator has not written it yet
            raise ConfigError(f"--study {job.study}: the study in {shown_storage(job.storage)} was made for "
                              f"another search (space {study.user_attrs.get('space')}, run "
                              f"{study.user_attrs.get('run')}): name another --study") from None
        return study
    for key, value in {"definition": digest, **about}.items():
        study.set_user_attr(key, value)
    study.enqueue_trial(job.base, user_attrs={"base": True})
    return study


# ---------------------------------------------------------------- the budget
def _states(optuna, *names: str) -> tuple:
    return tuple(getattr(optuna.trial.TrialState, n) for n in names)


def counted(optuna, study) -> int:
    """The trials the budget counts: complete, pruned and running ones (not failed, not waiting)."""
    return len(study.get_trials(deepcopy=False, states=_states(optuna, "COMPLETE", "PRUNED", "RUNNING")))


def _counted_before(optuna, study, number: int) -> int:
    failed = optuna.trial.TrialState.FAIL
    return sum(1 for t in study.get_trials(deepcopy=False) if t.number < number and t.state != failed)


def prune_after(budget: int) -> int:
    """Complete trials before the pruner prunes (Optuna's default 5, fewer in a small budget)."""
    return max(1, min(5, budget // 4))


def _sampler(optuna, job: Job, seed: int):
    if job.sampler == "cmaes":      # from the space's centre (Optuna 4.9 deprecates a given start, x0)
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(10, max(1, job.budget // 4)))


def _worker_seed(seed: int, index: int, joined_at: int) -> int:
    host = zlib.crc32(socket.gethostname().encode())
    return int(np.random.SeedSequence([seed, index, host, joined_at]).generate_state(1)[0])


# ---------------------------------------------------------------- a worker process
_stop_requested = False


def _request_stop(signum, frame) -> None:
    global _stop_requested
    _stop_requested = True


def _stopped_on_request(summary: dict) -> bool:
    stop = summary.get("stop")
    return bool(stop) and stop.get("reason") == "stop_requested"


def _suggest(trial, name: str, r: Range) -> float:
    if r.integer:
        return float(trial.suggest_int(name, math.ceil(r.low), math.floor(r.high), log=r.log))
    return trial.suggest_float(name, r.low, r.high, log=r.log)


def _objective(optuna, job: Job, index: int):
    names = list(job.space.scenarios)
    who = {"worker": index, "pid": os.getpid(), "host": socket.gethostname()}

    def objective(trial) -> float:
        if _counted_before(optuna, trial.study, trial.number) >= job.budget:
            trial.set_user_attr("surplus", True)
            raise Surplus(f"trial {trial.number} is past the budget of {job.budget}")
        candidate = {name: rounded(r, _suggest(trial, name, r)) for name, r in job.space.ranges.items()}
        for key, value in {**who, "values": candidate}.items():
            trial.set_user_attr(key, value)
        summaries = {}
        for step, name in enumerate(names):
            s = run_scenario(job.run_file, job.base_sets, job.space, candidate, job.space.scenarios[name])
            if _stop_requested or _stopped_on_request(s):
                trial.set_user_attr("interrupted", True)
                raise Interrupted(f"trial {trial.number} interrupted")
            summaries[name] = {"faults": s["faults"], "joints": s["joints"]}
            if step < len(names) - 1:
                trial.report(score_summaries(summaries), step)
                if trial.should_prune():
                    trial.set_user_attr("scenarios", json_safe(summaries))
                    raise optuna.TrialPruned(f"after {step + 1} of {len(names)} scenarios")
        trial.set_user_attr("scenarios", json_safe(summaries))
        return score_summaries(summaries)

    return objective


def work(job: Job, index: int, barrier, errors) -> None:
    """A worker process: join the study, then evaluate trials until the budget is counted in storage.
    Exit 0 at the budget, 130 when stopped by a signal, 2 (the message in ``errors``) on an error."""
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)
    try:
        optuna = optuna_module()
        storage = _open_storage(optuna, job.storage)
        joined_at = counted(optuna, optuna.load_study(study_name=job.study, storage=storage))
        study = optuna.load_study(study_name=job.study, storage=storage,
                                  sampler=_sampler(optuna, job, _worker_seed(job.seed, index, joined_at)),
                                  pruner=optuna.pruners.MedianPruner(n_startup_trials=prune_after(job.budget)))
        objective = _objective(optuna, job, index)
        try:
            barrier.wait(timeout=STOP_WAIT)     # together: the first one up would otherwise take every trial
        except threading.BrokenBarrierError:    # the watcher gave up on the start: the budget decides alone
            pass
        watcher = os.getppid()
        while not _stop_requested and os.getppid() == watcher and counted(optuna, study) < job.budget:
            study.optimize(objective, n_trials=1)       # (a watcher killed outright: its workers stop too)
    except Surplus:
        pass
    except Interrupted:
        sys.exit(130)
    except RtctlError as exc:
        errors.put(f"worker {index}: {exc}")
        sys.exit(2)
    except Exception as exc:        # a storage failure, a bug: its traceback on stderr, one line to the watcher
        traceback.print_exc()
        errors.put(f"worker {index}: {_one_line(exc)}")
        sys.exit(1)
    if _stop_requested:
        sys.exit(130)


# ---------------------------------------------------------------- the watching process
class _Watch:
    """The lines of the trials that ended, in the order they are seen, with the count below them."""

    def __init__(self, optuna, study, counter: Counter, budget: int, n_scenarios: int):
        self.optuna, self.study, self.counter, self.budget, self.n_scenarios = \
            optuna, study, counter, budget, n_scenarios
        self.seen: set[int] = set()
        self.best: float | None = None
        self.started = time.monotonic()

    def skip_earlier(self) -> int:
        """Mark the trials that ended before this command (a resumed study); their count."""
        done = self._ended()
        self.seen.update(t.number for t in done)
        self.best = min((t.value for t in done if _complete(t)), default=None)
        self.counter.step(len(done))
        return len(done)

    def poll(self) -> None:
        for t in sorted((t for t in self._ended() if t.number not in self.seen), key=lambda t: t.number):
            self.seen.add(t.number)
            self.counter.step()
            if _complete(t) and (self.best is None or t.value < self.best):
                self.best = t.value
            self.counter.write(self._line(t))

    def _ended(self) -> list:
        return self.study.get_trials(deepcopy=False, states=_states(self.optuna, "COMPLETE", "PRUNED"))

    def _line(self, t) -> str:
        values = " ".join(f"{k}={v:.4g}" for k, v in t.user_attrs.get("values", t.params).items())
        head = f"[{len(self.seen):>3}/{self.budget}] {time.monotonic() - self.started:6.1f}s trial {t.number:>3} " \
               f"w{t.user_attrs.get('worker', '?')}"
        best = f"best {self.best:8.3f}" if self.best is not None else "best      -  "
        if not _complete(t):        # pruned: its value is the last score reported
            return f"{head} pruned {t.value:8.3f} after {len(t.intermediate_values)}/{self.n_scenarios} " \
                   f"{best}  {values}\n"
        mark = "*" if t.value == self.best else " "
        return f"{head} score  {t.value:8.3f}{mark} {best}  {values}\n"


@contextmanager
def _sigterm_interrupts():
    """SIGTERM ends the watcher as Ctrl-C does (KeyboardInterrupt), so that it stops its workers first."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _stop(procs: list) -> None:
    """Tell every worker still running to stop (it fails its trial and exits), kill it if it does not."""
    for p in procs:
        if p.is_alive():
            os.kill(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + STOP_WAIT
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join()


def _run_workers(job: Job, workers: int, watch: _Watch) -> None:
    """Start the workers, print the trials as they end, until every worker exits; raise a worker's error
    (after stopping the others), KeyboardInterrupt if one was stopped by a signal."""
    ctx = get_context("spawn")
    errors, barrier = ctx.SimpleQueue(), ctx.Barrier(workers)
    procs = [ctx.Process(target=work, args=(job, i, barrier, errors), name=f"rtctl-tune-{i}")
             for i in range(workers)]
    try:
        for p in procs:
            p.start()
        while any(p.is_alive() for p in procs):
            next(p for p in procs if p.is_alive()).join(POLL)
            watch.poll()
            if any(p.exitcode not in (None, 0) for p in procs):
                break
    except BaseException:
        barrier.abort()
        _stop(procs)
        watch.poll()                # the trials that ended while the workers stopped
        raise
    barrier.abort()
    _stop(procs)
    watch.poll()
    codes = [p.exitcode for p in procs]
    if any(code not in (0, 130) for code in codes):
        message = errors.get() if not errors.empty() else \
            f"a worker ended with exit code {next(c for c in codes if c not in (0, 130))}"
        raise RtctlError(message)
    if 130 in codes:
        raise KeyboardInterrupt


def tune(run_file: Path, space_file: Path, base_sets: list[str], out: Path, seed: int = 0, workers: int = 1,
         budget: int | None = None, sampler: str = "tpe", storage: str | None = None, study: str | None = None,
         command: str = "", progress=sys.stderr) -> dict:
    """Run (or resume, or join) the study up to its budget; the result as :func:`rtctl.tools.tune.search`
    gives it (``best``, ``tried``), with the study's figures and the header lines (``made``)."""
    optuna = optuna_module()
    if sampler not in SAMPLERS:
        raise ConfigError(f"--sampler {sampler}: expected one of {', '.join(SAMPLERS)}")
    space = load_space(space_file)
    digest = definition(space_file, space, run_file, base_sets)
    job = Job(run_file, list(base_sets), space, storage or default_storage(out),
              study or default_study_name(space_file, run_file, digest), budget or space.budget, sampler, seed,
              base_candidate(space, run_file, base_sets))
    about = {"space": str(space_file), "run": str(run_file), "overrides": list(base_sets), "made_by": command}
    handle = _join(optuna, job, digest, about)
    with Counter(job.budget, "trials", progress) as counter, _sigterm_interrupts():
        watch = _Watch(optuna, handle, counter, job.budget, len(space.scenarios))
        earlier = watch.skip_earlier()
        if earlier:
            counter.write(f"study {job.study}: {earlier} of {job.budget} trials already done\n")
        try:
            while True:
                optuna.storages.fail_stale_trials(handle)
                if counted(optuna, handle) < job.budget:
                    _run_workers(job, workers, watch)
                elif handle.get_trials(deepcopy=False, states=_states(optuna, "RUNNING")):
                    time.sleep(POLL)        # another machine's trials: the best may be among them
                    watch.poll()
                else:
                    break
        except KeyboardInterrupt:
            counter.write(f"interrupted: {len(watch.seen)} of {job.budget} trials done in study {job.study} "
                          f"({shown_storage(job.storage)}): the same command resumes it\n")
            raise
    return _result(optuna, handle, job, space_file)


def _complete(t) -> bool:
    """A pruned trial has a value too in Optuna (its last reported one): only a complete one is a score."""
    return t.state.name == "COMPLETE"


def _entry(t) -> dict:
    return {"number": t.number, "state": t.state.name.lower(), "values": t.user_attrs.get("values", t.params),
            "score": t.value, "scenarios": t.user_attrs.get("scenarios", {}),
            **{k: t.user_attrs.get(k) for k in ("worker", "pid", "host")}}


def _result(optuna, study, job: Job, space_file: Path) -> dict:
    trials = study.get_trials(deepcopy=False, states=_states(optuna, "COMPLETE", "PRUNED"))
    complete = [t for t in trials if _complete(t)]
    if not complete:
        raise RtctlError(f"study {job.study}: no trial is complete: no profile to write")
    best = min(complete, key=lambda t: t.value)
    pruned = len(trials) - len(complete)
    made = [f"From {Path(job.space.profile).name} by Optuna: sampler {job.sampler}, pruner median, seed {job.seed}, "
            f"{len(trials)} trials ({pruned} pruned), best trial {best.number}, score {best.value:.3f}",
            f"Study {job.study} in {shown_storage(job.storage)}"]
    return {"engine": "optuna", "space": str(space_file), "profile": job.space.profile, "seed": job.seed,
            "budget": job.budget, "scenarios": job.space.scenarios, "sampler": job.sampler, "pruner": "median",
            "study": job.study, "storage": shown_storage(job.storage), "best": _entry(best),
            "tried": [_entry(t) for t in sorted(trials, key=lambda t: t.number)], "made": made}
