"""One executor for independent flight jobs: label flights, perception data, race flights, link audits.

A run is a list of jobs `(key, args)`, each carrying its own seed, and a module-level function `fn(args)`
that flies one of them. The executor runs them:

- on this machine: `--jobs N` worker processes (spawned; N = 1 runs them in this process), no new
  dependency;
- on Ray (`--ray [ADDRESS]`): N Ray actors, one CPU each, on a running cluster (an address, `auto`, or the
  one `ray start` made here / `ray job submit` runs under) or on a local Ray started for the run.

What travels where: each worker runs `init(payload)` once, before its first job. The payload carries the
large things (the networks' bytes: `bundle_files`), so they travel once per worker, never per job; on
Ray it is put in the object store once and every actor reads it from there. The jobs' arguments are small
(a seed and a few settings) and their results come back through the driver, which alone writes the
outputs: no folder has to be shared between the machines.

Results do not depend on where or in which order the jobs ran: each job is a pure function of its args,
and the callers assemble outputs in key order.

Resumable: with a `JobStore`, each finished job is written (atomically) as it finishes, and a run started
again over the same store skips the jobs it holds. A worker that dies (killed, out of memory, its node
lost) costs its job one retry; a job whose worker dies twice is reported (`JobsFailed`) after every other
job has finished and been stored. It is never dropped silently. A Python exception inside a job is a bug
or bad input, not bad luck: it stops the run at once, naming the job. A local worker whose driver is killed
(a signal, out of memory) ends within about a second, mid-flight; the store keeps what had finished.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import pickle
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Hashable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RAY_START_TIMEOUT_S = 300.0
JOBS_DIR = ".jobs"  # beside a run's outputs: its finished jobs, so a stopped run resumes
LOCAL_RAY = "local"  # `--ray` without an address: join the cluster `ray start` made here, or start one


class ExecutorError(RuntimeError):
    """A one-line failure of the executor itself (Ray missing, a store of another run)."""


class JobsFailed(RuntimeError):
    """Jobs whose workers died on every try; every other job has finished (and, with a store, is saved)."""

    def __init__(self, keys: Sequence[Hashable], why: str) -> None:
        self.keys = tuple(keys)
        shown = ", ".join(str(k) for k in self.keys[:8]) + (" …" if len(self.keys) > 8 else "")
        super().__init__(f"{len(self.keys)} job(s) lost their worker twice and were not done ({shown}): {why}; "
                         "the finished jobs are kept, run the same command again to retry these")


class JobError(RuntimeError):
    """A job raised: the run stops, naming the job."""


JOB_ERRORS = (ExecutorError, JobsFailed, JobError)  # one line each for the command line


@dataclass(frozen=True)
class ExecConfig:
    """Where the jobs run. jobs: worker processes, or Ray actors (None: 2 locally, on Ray the cluster's
    CPUs); ray: None for local processes, LOCAL_RAY or a cluster address for Ray."""

    jobs: int | None = None
    ray: str | None = None
    retries: int = 1  # tries after a worker's death, per job

    def __post_init__(self) -> None:
        if self.jobs is not None and self.jobs < 1:
            raise ValueError(f"--jobs must be ≥ 1, got {self.jobs}")
        if self.retries < 0:
            raise ValueError("retries must be ≥ 0")

    @property
    def local_jobs(self) -> int:
        return 2 if self.jobs is None else self.jobs

    def describe(self) -> str:
        if self.ray is None:
            return f"{self.local_jobs} local process" + ("" if self.local_jobs == 1 else "es")
        return f"Ray ({'local' if self.ray == LOCAL_RAY else self.ray}), {self.jobs or 'all CPUs as'} workers"


# ------------------------------------------------------------------------ the files every worker needs


def bundle_files(paths: dict[str, str | Path | None]) -> dict[str, bytes]:
    """The bytes of the files a job reads (name -> path; None entries are left out), read once, here."""
    return {name: Path(p).read_bytes() for name, p in paths.items() if p is not None}


def files_sha256(files: dict[str, bytes]) -> dict[str, str]:
    """Each file's sha256, by name: what a bundle holds, for a store's settings and the bundle's folder."""
    return {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())}


_MATERIALISED: dict[str, Path] = {}


def materialise(files: dict[str, bytes]) -> Path:
    """Write a bundle to a folder of this worker (once per worker and bundle) and return the folder."""
    digest = hashlib.sha256(json.dumps(files_sha256(files)).encode()).hexdigest()[:16]
    if digest not in _MATERIALISED:
        # one folder per bundle, shared by every worker and run on this machine: written aside, then renamed
        folder = Path(tempfile.gettempdir()) / f"uds-bundle-{digest}"
        if not folder.is_dir():
            tmp = Path(tempfile.mkdtemp(prefix=f"uds-bundle-{digest}-"))
            for name, data in files.items():
                (tmp / name).write_bytes(data)
            try:
                os.rename(tmp, folder)
            except OSError:  # another worker was first
                shutil.rmtree(tmp, ignore_errors=True)
        _MATERIALISED[digest] = folder
    return _MATERIALISED[digest]


# ------------------------------------------------------------------------ the store of finished jobs


class JobStore:
    """A folder of finished jobs: `run.json` (the settings they were made with) and one pickle per job,
    written atomically. A store made with other settings is refused, so a resumed run never mixes two."""

    def __init__(self, folder: str | Path, settings: dict[str, Any]) -> None:
        self.folder = Path(folder)
        self.settings = json.loads(json.dumps(settings, sort_keys=True, default=str))
        self.folder.mkdir(parents=True, exist_ok=True)
        run = self.folder / "run.json"
        if run.is_file():
            try:
                held = json.loads(run.read_text())
            except json.JSONDecodeError:
                held = None
            if held != self.settings:
                raise ExecutorError(f"{self.folder}: holds jobs made with other settings; remove the folder to "
                                    "start over, or run with the settings of run.json to resume")
        else:
            tmp = run.with_name("run.json.tmp")
            tmp.write_text(json.dumps(self.settings, indent=1, sort_keys=True) + "\n")
            os.replace(tmp, run)

    @staticmethod
    def _name(key: Hashable) -> str:
        text = str(key)
        if not text or not all(c.isalnum() or c in "-_.=," for c in text):
            raise ValueError(f"job key {key!r}: use letters, digits and - _ . = , only")
        return text + ".pkl"

    def has(self, key: Hashable) -> bool:
        return (self.folder / self._name(key)).is_file()

    def load(self, key: Hashable) -> Any:
        path = self.folder / self._name(key)
        try:
            with path.open("rb") as f:
                return pickle.load(f)
        except (pickle.UnpicklingError, EOFError, AttributeError, ValueError) as exc:
            raise ExecutorError(f"{path}: corrupt ({exc}); delete it and run again") from None

    def save(self, key: Hashable, result: Any) -> None:
        path = self.folder / self._name(key)
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("wb") as f:
            pickle.dump(result, f, protocol=pickle.HIGHEST_PROTOCOL)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)


# ------------------------------------------------------------------------ running


Job = tuple[Hashable, Any]


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Job], *, init: Callable[[Any], None] | None = None,
             payload: Any = None, cfg: ExecConfig = ExecConfig(), store: JobStore | None = None,
             ordered: bool = False, on_done: Callable[[int, int], None] | None = None
             ) -> Iterator[tuple[Hashable, Any]]:
    """Yield (key, fn(args)) for every job: as they finish, or in the jobs' order with `ordered` (then at
    most a few jobs run ahead of the one awaited, so a caller that stops early wastes little). Jobs in
    `store` are yielded from it without running. `on_done(done, total)` follows progress (jobs, all workers).
    Closing the iterator early cancels the jobs not started."""
    keys = [k for k, _ in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError("job keys must be unique")
    todo = [(k, a) for k, a in jobs if store is None or not store.has(k)]
    done_count = [len(jobs) - len(todo)]

    def finished(key: Hashable, result: Any) -> None:
        if store is not None:
            store.save(key, result)
        done_count[0] += 1
        if on_done is not None:
            on_done(done_count[0], len(jobs))

    if on_done is not None and done_count[0]:
        on_done(done_count[0], len(jobs))
    # In order, a job starts only when it is at most two per worker past the one awaited, so the results
    # held back (perception flights carry their images) stay a few.
    position = {k: i for i, (k, _) in enumerate(todo)}
    awaited = [0]

    def may_start(key: Hashable, workers: int) -> bool:
        return not ordered or position[key] < awaited[0] + 2 * workers

    if cfg.ray is not None:
        source: Iterator[tuple[Hashable, Any]] = _run_ray(fn, todo, init, payload, cfg, finished, may_start)
    elif cfg.local_jobs == 1:
        source = _run_inline(fn, todo, init, payload, finished)
    else:
        source = _run_processes(fn, todo, init, payload, cfg, finished, may_start)
    pending = {k for k, _ in todo}
    if not ordered:
        for k in keys:
            if k not in pending:
                assert store is not None
                yield k, store.load(k)
        yield from source
        return
    # ordered: walk the jobs; a stored one comes from the store, the others from the source, buffered
    early: dict[Hashable, Any] = {}
    try:
        for k in keys:
            if k not in pending:
                assert store is not None
                yield k, store.load(k)
                continue
            awaited[0] = position[k]
            while k not in early:
                got, res = next(source)
                early[got] = res
            yield k, early.pop(k)
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()


def _run_inline(fn: Callable[[Any], Any], todo: list[Job], init: Callable[[Any], None] | None, payload: Any,
                finished: Callable[[Hashable, Any], None]) -> Iterator[tuple[Hashable, Any]]:
    if init is not None and todo:
        init(payload)
    for k, a in todo:
        try:
            r = fn(a)
        except Exception as exc:
            raise JobError(f"job {k}: {type(exc).__name__}: {exc}") from exc
        finished(k, r)
        yield k, r


_INIT_ERROR: list[str] = []  # in a worker process: why its init failed


class WorkerInitError(RuntimeError):
    """Raised by a job in a worker whose init failed (bad weights): not a death, nothing to retry."""


PARENT_POLL_S = 1.0  # how often a worker checks that the driver that started it is still alive


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker once the driver is gone. A driver killed by a signal runs no `finally` and never shuts
    its pool down; a spawned worker would fly its flight to the end, then wait for the next one forever."""
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent_pid:  # re-parented: the driver has died
            os._exit(1)


def _call_init(init: Callable[[Any], None] | None, payload: Any) -> None:
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), name="parent-watch", daemon=True).start()
    # An exception here would break the pool, as a death does; kept, it fails each job with its reason.
    try:
        if init is not None:
            init(payload)
    except Exception as exc:
        _INIT_ERROR.append(f"{type(exc).__name__}: {exc}")


def _call(fn: Callable[[Any], Any], args: Any) -> Any:
    if _INIT_ERROR:
        raise WorkerInitError(_INIT_ERROR[0])
    return fn(args)


def _run_processes(fn: Callable[[Any], Any], todo: list[Job], init: Callable[[Any], None] | None, payload: Any,
                   cfg: ExecConfig, finished: Callable[[Hashable, Any], None],
                   may_start: Callable[[Hashable, int], bool]) -> Iterator[tuple[Hashable, Any]]:
    """One job in flight per worker, so that when a worker dies the jobs it may have held are known (those
    in flight). Each of them is tried again alone in a fresh pool, so a second death is its own."""
    if not todo:
        return
    ctx = mp.get_context("spawn")  # the driver may hold torch's or onnxruntime's threads: never fork
    n = min(cfg.local_jobs, len(todo))
    queue = list(reversed(todo))  # pop() from the end takes the first job
    solo: list[Job] = []  # jobs in flight when a worker died: each is run again with nothing beside it
    attempts: dict[Hashable, int] = {}
    lost: list[Hashable] = []
    why = ""
    while queue or solo:
        pool = ProcessPoolExecutor(n, mp_context=ctx, initializer=_call_init, initargs=(init, payload))
        inflight: dict[Future[Any], Job] = {}
        broken = False
        try:
            while queue or solo or inflight:
                try:
                    source = solo if solo else queue
                    while source and len(inflight) < (1 if source is solo else n) and may_start(source[-1][0], n):
                        fut = pool.submit(_call, fn, source[-1][1])  # popped once submitted: a refusal keeps it
                        inflight[fut] = source.pop()
                except BrokenProcessPool as exc:  # a worker died since the last wait: that job never started
                    broken, why = True, f"a worker process died ({exc})"
                    break
                if not inflight:  # in order, the job awaited is lost: the rest cannot come
                    raise JobsFailed(lost, why)
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                # the jobs that finished before any break first: a death only costs the jobs it interrupted
                for fut in sorted(done, key=lambda f: f.exception() is not None):
                    job = inflight[fut]
                    try:
                        r = fut.result()
                    except BrokenProcessPool as exc:
                        broken, why = True, f"a worker process died ({exc})"
                        break
                    except WorkerInitError as exc:
                        raise ExecutorError(f"a worker failed to start: {exc}") from None
                    except Exception as exc:
                        raise JobError(f"job {job[0]}: {type(exc).__name__}: {exc}") from exc
                    del inflight[fut]
                    finished(job[0], r)
                    yield job[0], r
                if broken:
                    for fut in [f for f in inflight if f.done() and f.exception() is None]:
                        job = inflight.pop(fut)
                        finished(job[0], fut.result())
                        yield job[0], fut.result()
                    break
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)
        if broken:
            for job in inflight.values():  # their worker may be the one that died
                attempts[job[0]] = attempts.get(job[0], 0) + 1
                if attempts[job[0]] > cfg.retries:
                    lost.append(job[0])
                else:
                    solo.append(job)
    if lost:
        raise JobsFailed(lost, why)


# ------------------------------------------------------------------------ Ray


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ExecutorError("--ray needs Ray, which is not installed: pip install 'uds[cluster]'") from None
    return ray


class _Worker:
    """One Ray actor: `init(payload)` once, then jobs. (Made a Ray actor class in `_run_ray`.)"""

    def __init__(self, init: Callable[[Any], None] | None, payload: Any) -> None:
        # Ray starts its workers at niceness 15, so that any other work on the node starves them (a flight
        # ran 20x slower beside one other busy process). They are the work here: back to the driver's
        # priority, where this user may raise it.
        try:
            os.nice(-os.nice(0))
        except OSError:
            pass
        if init is not None:
            init(payload)

    def run(self, fn: Callable[[Any], Any], args: Any) -> Any:
        return fn(args)

    def ready(self) -> bool:
        return True


def ray_session(address: str, jobs: int | None, join: bool = True) -> tuple[Any, bool]:
    """(the ray module, whether this call started Ray and so must shut it down). LOCAL_RAY joins the
    cluster named by RAY_ADDRESS or made by `ray start` on this machine (unless `join` is false), else
    starts one with `jobs` CPUs."""
    ray = _import_ray()
    if ray.is_initialized():
        return ray, False
    kw: dict[str, Any] = {"logging_level": "ERROR", "log_to_driver": True}
    if address != LOCAL_RAY:
        ray.init(address=address, **kw)
        return ray, True
    if os.environ.get("RAY_ADDRESS"):  # named: join it or fail, never a private Ray instead
        ray.init(**kw)
        return ray, True
    try:
        if not join:
            raise ConnectionError("a Ray of its own")
        ray.init(address="auto", **kw)
    except (ConnectionError, RuntimeError, ValueError):
        # no cluster to join: a local one, small (the object store only holds the payload and results),
        # whose workers run at normal priority (Ray's default, niceness 15, starves them beside other work)
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(num_cpus=jobs or os.cpu_count() or 1, include_dashboard=False,
                 object_store_memory=256 * 1024 * 1024, **kw)
    return ray, True


def _run_ray(fn: Callable[[Any], Any], todo: list[Job], init: Callable[[Any], None] | None, payload: Any,
             cfg: ExecConfig, finished: Callable[[Hashable, Any], None],
             may_start: Callable[[Hashable, int], bool]) -> Iterator[tuple[Hashable, Any]]:
    assert cfg.ray is not None
    if not todo:
        return
    ray, started = ray_session(cfg.ray, cfg.jobs)
    from ray.exceptions import RayActorError, RayError, RayTaskError

    actors: list[Any] = []
    try:
        # no more workers than the cluster has CPUs free: an actor that cannot be placed would wait forever
        free = max(1, int(ray.available_resources().get("CPU", 1)))
        n = min(cfg.jobs or free, free, len(todo))
        actor_cls = ray.remote(num_cpus=1, max_restarts=0)(_Worker)
        payload_ref = ray.put(payload)  # once: every actor reads it from the object store
        actors += [actor_cls.remote(init, payload_ref) for _ in range(n)]
        try:
            ray.get([a.ready.remote() for a in actors], timeout=RAY_START_TIMEOUT_S)  # a failing init says so
        except (RayActorError, RayTaskError) as exc:
            raise ExecutorError(f"a Ray worker failed to start: {exc}") from None
        except ray.exceptions.GetTimeoutError:
            raise ExecutorError(f"Ray could not start {n} workers in {RAY_START_TIMEOUT_S:g} s (CPUs taken by "
                                "other work?); try a smaller --jobs") from None
        queue = list(reversed(todo))
        attempts: dict[Hashable, int] = {}
        lost: list[Hashable] = []
        why = ""
        inflight: dict[Any, tuple[Job, Any]] = {}  # ref -> (job, the actor running it); one job per actor
        idle = list(actors)
        while queue or inflight:
            while queue and idle and may_start(queue[-1][0], n):
                actor = idle.pop()
                job = queue.pop()
                inflight[actor.run.remote(fn, job[1])] = (job, actor)
            if not inflight:  # in order, the job awaited is lost: the rest cannot come
                raise JobsFailed(lost, why)
            ready, _ = ray.wait(list(inflight), num_returns=1)
            job, actor = inflight.pop(ready[0])
            try:
                r = ray.get(ready[0])
            except RayTaskError as exc:
                raise JobError(f"job {job[0]}: {exc.cause if exc.cause is not None else exc}") from exc
            except RayError as exc:  # the actor, its process or its node died (or ran out of memory)
                why = f"a Ray worker died ({type(exc).__name__})"
                attempts[job[0]] = attempts.get(job[0], 0) + 1
                if attempts[job[0]] > cfg.retries:
                    lost.append(job[0])
                else:
                    queue.append(job)
                actors.remove(actor)
                try:
                    ray.kill(actor)  # a worker that is unreachable, not dead, would keep its CPU
                except Exception:  # already gone
                    pass
                fresh = actor_cls.remote(init, payload_ref)
                actors.append(fresh)
                idle.append(fresh)
                continue
            idle.append(actor)
            finished(job[0], r)
            yield job[0], r
        if lost:
            raise JobsFailed(lost, why)
    finally:
        for a in actors:
            try:
                ray.kill(a)
            except Exception:  # already gone
                pass
        if started:
            ray.shutdown()


# ------------------------------------------------------------------------ outputs that are the same bytes


def save_npz(path: str | Path, **arrays: Any) -> Path:
    """`np.savez`, but the same arrays give the same bytes (numpy stamps each member with the clock), and
    the file appears whole or not at all."""
    import zipfile

    import numpy as np

    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)
    os.replace(tmp, p)
    return p
