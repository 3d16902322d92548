"""The storage of ``ehs-rt tune``'s study, and the thread that keeps it off the search's path.

The study lives in Optuna's storage: an SQLite file next to the output by default, so a
second ``tune`` continues it; any RDB URL or ``journal:FILE`` (Optuna's journal storage)
lets workers on several machines share one study. A storage failure is one line naming
the storage and the cause (:class:`StorageFault`, exit 2). :class:`Mirror` writes a run's
finished trials to the storage and brings in the other processes'; the trials a killed
process left RUNNING are failed at the next start (:func:`fail_stale`).
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

from ehs_rt.commission.objective import INFEASIBLE
from ehs_rt.config import ConfigError

#: SQLite: how long a worker waits for another one's lock [s] before it gives up (exit 2)
SQLITE_TIMEOUT_S = 60.0


class StorageFault(ConfigError):
    """The study's storage failed (a corrupt file, a lock held too long, a lost server):
    one line naming the storage and the cause (exit 2)."""


def _cause(exc: BaseException) -> str:
    """The innermost cause's first line (the driver's own words)."""
    while exc.__cause__ is not None or exc.__context__ is not None:
        nxt = exc.__cause__ or exc.__context__
        if nxt is None or nxt is exc:
            break
        exc = nxt
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if text.startswith("(") and ") " in text:  # SQLAlchemy's "(sqlite3.X) words"
        text = text.split(") ", 1)[1]
    return text


def storage_fault(url: str, exc: BaseException) -> StorageFault:
    """The one-line error of a storage failure (``database is locked`` says how long it
    waited)."""
    why = _cause(exc)
    if "locked" in why:
        why += f" (another process held it for more than {SQLITE_TIMEOUT_S:g} s)"
    return StorageFault(f"study storage {url!r}: {why}")


def storage_errors() -> tuple[type[BaseException], ...]:
    import optuna

    kinds: list[type[BaseException]] = [optuna.exceptions.StorageInternalError]
    try:
        import sqlalchemy.exc

        kinds.append(sqlalchemy.exc.SQLAlchemyError)
    except ImportError:  # pragma: no cover - optuna needs it
        pass
    import sqlite3

    kinds += [sqlite3.Error, OSError, json.JSONDecodeError]
    return tuple(kinds)


def storage_url(url: str | None, default_path: Path) -> str:
    """The storage URL: ``url`` as given, or the SQLite file ``default_path``."""
    return url or f"sqlite:///{default_path}"


def open_storage(url: str | None, default_path: Path | None) -> Any:
    """Optuna storage: ``journal:FILE`` (journal storage on a file), an RDB URL
    (``sqlite:///...``, ``postgresql://...``), or the SQLite file ``default_path``.

    :raises ConfigError: the storage cannot be opened (names the URL and why).
    """
    import optuna

    url = storage_url(url, default_path)  # type: ignore[arg-type]
    try:
        if url.startswith("journal:"):
            from optuna.storages.journal import JournalFileBackend

            path = url[len("journal:"):]
            if not path:
                raise ValueError("journal: needs a file name, e.g. journal:study.log")
            return optuna.storages.JournalStorage(JournalFileBackend(path))
        storage = _rdb_storage(url)
        if url.startswith("sqlite"):
            _fast_sqlite(storage.engine)
        return storage
    except Exception as exc:  # noqa: BLE001 - any driver's error: one line, exit 2
        msg = _cause(exc)
        raise ConfigError(f"--storage {url!r} cannot be opened: {msg}") from None


#: what the loser of two processes creating one new database at once is told while the
#: winner writes the schema (Optuna's alembic_version row, its tables)
_SCHEMA_RACE = ("UNIQUE constraint failed", "already exists")


def _rdb_storage(url: str, attempts: int = 5) -> Any:
    """Optuna's RDB storage of ``url``; opened again (after 0.2, 0.4, ... s) when another
    process was creating the same new database's schema at that moment."""
    import optuna

    for attempt in range(attempts):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=(
                {"connect_args": {"timeout": SQLITE_TIMEOUT_S}} if url.startswith("sqlite")
                else None))
        except Exception as exc:  # noqa: BLE001 - any driver's words for the race
            if attempt == attempts - 1 or not any(w in str(exc) for w in _SCHEMA_RACE):
                raise
            time.sleep(0.2 * (attempt + 1))
    raise AssertionError("unreachable")  # pragma: no cover


def _fast_sqlite(engine: Any) -> None:
    """SQLite in write-ahead-log mode, synced at checkpoints: about 4x less time per trial
    than the default journal (each trial is a dozen small transactions); several worker
    processes on one machine still share the file safely."""
    from sqlalchemy import event

    @event.listens_for(engine, "connect")
    def _pragmas(dbapi_connection: Any, record: Any) -> None:
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    engine.dispose()  # the connection Optuna opened to create the tables: without the pragmas


def owner_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fail_stale(study: Any) -> int:
    """Fail the trials left RUNNING by a ``tune`` process of this machine that is gone
    (killed: its trials can never be told); those of live processes, or of other
    machines, stay. Returns how many were failed."""
    import optuna

    host = socket.gethostname()
    n = 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        owner = str(t.user_attrs.get("owner", ""))
        h, _, pid = owner.rpartition(":")
        if h == host and pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            study._storage.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
            n += 1
    return n


class Mirror(threading.Thread):
    """The persistent storage's side of a run, in a thread of its own: it adds each
    finished trial of the in-memory study to the storage (one transaction a trial) and
    reads back the trials other processes added, so neither the storage's commits nor its
    reads are on the sampler's or the simulation's path. A storage error is kept and
    raised in the run's thread (:meth:`check`)."""

    def __init__(self, study: Any, owner: str) -> None:
        super().__init__(name="tune-storage", daemon=True)
        import queue

        self.study = study
        self.owner = owner
        self.todo: Any = queue.Queue()
        self.incoming: list[Any] = []
        self.seen: set[int] = set()
        self.total = 0
        self.error: BaseException | None = None
        self._lock = threading.Lock()

    def run(self) -> None:
        while True:
            item = self.todo.get()
            if item is None:
                return
            if self.error is not None:
                continue
            try:
                for frozen in item:
                    self.study.add_trial(frozen)
                self.pull()
            except BaseException as exc:  # noqa: BLE001 - raised in the run's thread
                self.error = exc

    def pull(self) -> None:
        """The storage's finished trials not seen yet and not this process's own."""
        import optuna

        states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
                  optuna.trial.TrialState.FAIL)
        trials = self.study.get_trials(deepcopy=False, states=states)
        new = [t for t in trials if t.number not in self.seen]
        with self._lock:
            for t in new:
                self.seen.add(t.number)
                if t.user_attrs.get("owner") != self.owner:
                    self.incoming.append(t)
            self.total = len(trials)

    def take(self) -> list[Any]:
        with self._lock:
            out, self.incoming = self.incoming, []
        return out

    def check(self) -> None:
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Write what is queued and stop."""
        self.todo.put(None)
        self.join()
        self.check()


def copy_trial(trial: Any, owner: str) -> Any:
    """A finished in-memory trial as a new trial of another storage (its owner marked)."""
    import optuna

    return optuna.trial.create_trial(
        state=trial.state, value=trial.value if trial.state.name == "COMPLETE" else None,
        params=trial.params, distributions=trial.distributions,
        user_attrs={**trial.user_attrs, "owner": owner}, system_attrs=trial.system_attrs,
        intermediate_values=trial.intermediate_values)


def finished_trials(study: Any) -> int:
    import optuna

    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
              optuna.trial.TrialState.FAIL)
    return len(study.get_trials(deepcopy=False, states=states))


def feasible_trials(study: Any) -> list[Any]:
    import optuna

    return [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
            if t.value is not None and math.isfinite(t.value)
            and all(v <= 0.0 for v in t.constraints.values())]


def best_trial(study: Any) -> Any:
    done = feasible_trials(study)
    return min(done, key=lambda t: (t.value, t.number)) if done else None


def best_value(study: Any) -> float:
    best = best_trial(study)
    return best.value if best is not None else INFEASIBLE


def best_params(study: Any) -> dict[str, float] | None:
    best = best_trial(study)
    return dict(best.params) if best is not None else None
