"""``plan_many(..., workers=N)``: the problems shared among N worker processes, each planning its rows in batches.

Why: one process plans on one core. Its batches keep that core busy, but the
per-token work of a small model is many small array operations and the simulator's
Python, which a second BLAS thread barely speeds up (1.1x in
``bench/results/plan_many/lite_rows``). Worker processes use the other cores.

Each worker is ``python -m gideon_cd.lm.workers``, one thread for torch and BLAS, and
runs :func:`~gideon_cd.lm.batch.stream_plan_many` over the problems it is handed.
A worker asks for its next problem when a row frees up, so the problems are read
lazily and the faster worker gets more of them. Parent and workers exchange pickled
messages over the workers' standard input and output. The worker's events come back
under the problem's index in the caller's input, each problem's in order. Each worker
loads the model itself from a path or hub id (``None``: the bundled model), except a
folder the lite runtime plans with, which is loaded here and sent pickled, as a loaded
model is. On the lite runtime the calling process is one of the workers (a thread,
:class:`_LocalWorker`): it has its imports and the model already, so it starts at once.
Greedy plans are the ones a single process makes. An error that is not returned in
place (``return_exceptions``) ends the run and is raised here. ``stop_event`` is passed
on to every worker. A worker that dies is reported as an :class:`~gideon_cd.errors.InternalError`.

``plan_many``'s default (``workers=None``) is :func:`default_workers`: for a model folder
(``None``: the bundled model) that plans on the lite runtime, a worker a core this process
may run on, at most :data:`MAX_DEFAULT_WORKERS` and one for every :data:`PROBLEMS_PER_WORKER`
problems; else one process (no workers). A model on transformers would have every worker
import torch and load its own copy (on a GPU, side by side on one device), and a model the
caller loaded is the caller's object, used in this process (``workers=N`` sends it pickled).
"""

from __future__ import annotations

import contextlib
import functools
import os
import pickle
import queue
import subprocess
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Sized
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

from gideon_cd.errors import GideonError, InternalError

if TYPE_CHECKING:
    from gideon_cd.decoding.modes import Mode
    from gideon_cd.lm.options import PlanOptions

MAX_DEFAULT_WORKERS = 8  # the most default_workers chooses: each is a process with its own model and Python
PROBLEMS_PER_WORKER = 16  # a worker's start-up (imports, its model: about 0.85 CPU s) is worth 7 batched joint-bar
# plans (bench/results/plan_many/default/notes.md): with fewer problems a worker, it costs more than it saves
STOP_POLL_S = 0.1  # how often the parent checks its stop_event while it waits for the workers
ONE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # a worker's BLAS/OpenMP


def default_workers(problems: Iterable[Any], model: Any, mode: Mode | str, options: PlanOptions) -> int:
    """``plan_many``'s worker count where the caller gives none (see the module docstring)."""
    from gideon_cd.lm.loading import runs_on_lite

    if not isinstance(model, str | os.PathLike | None) or not runs_on_lite(model, mode, options):
        return 1
    count = usable_cores()
    if isinstance(problems, Sized):
        count = min(count, len(problems) // PROBLEMS_PER_WORKER)
    return max(1, min(count, MAX_DEFAULT_WORKERS))


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system tells it, else the machine's)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def stream_in_workers(
    problems: Iterable[Any],
    model: Any,
    workers: int,
    stop_event: threading.Event | None,
    options: dict[str, Any],
) -> Iterator[tuple[int, Any]]:
    """``stream_plan_many``'s events for ``problems``, planned by ``workers`` processes with ``options``."""
    pool = _Pool(problems, {"model": _model_to_send(model, options), "options": options}, workers)
    try:
        while pool.running:
            if stop_event is not None and stop_event.is_set():
                pool.stop()
            yield from pool.next_events()
    finally:
        pool.close()


def _model_to_send(model: Any, options: dict[str, Any]) -> Any:
    """``model`` as the workers get it: a folder the lite runtime plans with is loaded here once (and kept, as
    ``plan()`` keeps it) and sent loaded, which a worker unpickles in a fifth of the time it reads the weights."""
    from gideon_cd.lm.loading import planning_model, runs_on_lite

    mode, chosen = options.get("mode"), options.get("options")
    if mode is None or not isinstance(model, str | os.PathLike | None) or not runs_on_lite(model, mode, chosen):
        return model
    return planning_model(model, mode, chosen)


class _Pool:
    """The workers, the problems not handed out yet, and the parent's side of the exchange."""

    def __init__(self, problems: Iterable[Any], setup: dict[str, Any], workers: int) -> None:
        self._messages: queue.Queue[tuple[_Worker, tuple]] = queue.Queue()
        try:  # before any process starts
            payload = pickle.dumps(setup, protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            raise GideonError(
                f"workers > 1 sends the model and options to each worker pickled, and these cannot be ({exc}): "
                "pass the model's folder or hub id instead"
            ) from None
        self._workers: list[_Worker | _LocalWorker] = []
        try:
            if _plans_here(setup["model"]):  # the calling process is worker 0: no start-up, its model is loaded
                self._workers.append(_LocalWorker(0, setup, self._messages))
            for number in range(len(self._workers), workers):
                self._workers.append(_Worker(number, payload, self._messages))
        except BaseException:
            self.close()
            raise
        self._source = enumerate(problems)
        # before every worker is up, each is served at most its share: the first up would take every row
        self._early_share = len(problems) // workers if isinstance(problems, Sized) else 0
        self._stopped = False
        self.running = workers

    def stop(self) -> None:
        if not self._stopped:
            self._stopped = True
            for worker in self._workers:
                worker.send(("stop",))

    def next_events(self) -> Iterator[tuple[int, Any]]:
        """Handle the next message from a worker (if one comes within :data:`STOP_POLL_S`); yield its event."""
        try:
            worker, message = self._messages.get(timeout=STOP_POLL_S)
        except queue.Empty:
            return
        kind = message[0]
        if kind == "event":
            yield message[1], message[2]
        elif kind == "want":  # ("want", n): n more rows of the worker's are free
            worker.started = True
            worker.wanted += message[1]
            self._serve()
        elif kind == "error":
            raise message[1]
        elif kind == "done":
            worker.done = True
            self.running -= 1
        elif not worker.done:  # "exit": its output closed before it said it was done
            raise InternalError(f"plan_many worker {worker.number} exited with code {worker.process.wait()}")

    def _serve(self) -> None:
        """Hand out problems one at a time, each to the asking worker with the fewest so far.

        Until every worker is up, each is served at most its early share: the first up would take every row.
        A worker asks for all its free rows at once, so one that comes up late is seen wanting them all and is
        served before the rows of one that started earlier, which keeps the workers' shares even.
        """
        all_up = all(w.started for w in self._workers)
        while ready := [w for w in self._workers if w.wanted and (all_up or w.taken < self._early_share)]:
            asking = min(ready, key=lambda w: w.taken)
            taken = next(self._source, None)  # also once stopped: each problem gets its cancelled result
            if taken is None:
                asking.send(("end",))
                asking.wanted = 0
            else:
                asking.send(("problem", *taken))
                asking.taken += 1
                asking.wanted -= 1

    def close(self) -> None:
        for worker in self._workers:  # all told first, then waited for: they wind down side by side
            worker.hang_up()
        for worker in self._workers:
            worker.close()


def _plans_here(model: Any) -> bool:
    """Whether the calling process plans as one of the workers: a model on the lite runtime, loaded here."""
    from gideon_cd.lm.loading import LoadedModel, is_lite

    return isinstance(model, LoadedModel) and is_lite(model)


class _LocalWorker:
    """The calling process as a worker: a thread planning what it is handed as a worker process does, its messages
    on the parent's queue. It starts at once (the process has its imports and the model already), which saves a
    process's start-up (imports: about 0.5 CPU s) and its memory."""

    def __init__(self, number: int, setup: dict[str, Any], messages: queue.Queue) -> None:
        self.number, self.done, self.started, self.taken, self.wanted = number, False, False, 0, 0
        self._incoming: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(setup, messages), daemon=True, name=f"plan-worker-{number}"
        )
        self._thread.start()

    def send(self, message: tuple) -> None:
        if message[0] == "problem":
            self._incoming.put(message[1:])
        elif message[0] == "end":
            self._incoming.put(None)
        else:
            self._stop.set()

    def _run(self, setup: dict[str, Any], messages: queue.Queue) -> None:
        def post(message: tuple) -> None:
            messages.put((self, message))

        try:
            for index, item in _plan_handed_over(post, self._incoming, setup, self._stop):
                post(("event", index, item))
            post(("done",))
        except Exception as exc:  # noqa: BLE001 -- handed to the parent's thread, which raises it
            post(("error", exc))

    def hang_up(self) -> None:
        self._stop.set()
        self._incoming.put(None)

    def close(self) -> None:
        self.hang_up()
        self._thread.join(timeout=10)


class _Worker:
    """One worker process, and the thread that reads its messages into the parent's queue."""

    def __init__(self, number: int, setup: bytes, messages: queue.Queue) -> None:
        self.number, self.done, self.started, self.taken, self.wanted = number, False, False, 0, 0
        package_root = str(Path(__file__).resolve().parents[2])  # the gideon_cd this process runs, not another one
        path = os.pathsep.join(p for p in (package_root, os.environ.get("PYTHONPATH", "")) if p)
        self.process = subprocess.Popen(
            [sys.executable, "-m", "gideon_cd.lm.workers"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env={**os.environ, **ONE_THREAD_ENV, "PYTHONPATH": path},
        )
        self._lock = threading.Lock()
        self._setup_written = threading.Event()  # set once the setup went (or could not go): it goes first
        self._reader = threading.Thread(
            target=self._read, args=(setup, messages), daemon=True, name=f"plan-worker-{number}"
        )
        self._reader.start()

    def send(self, message: Any) -> None:
        self._setup_written.wait()  # a stop sent at once must not reach the worker before its setup
        with self._lock, contextlib.suppress(BrokenPipeError, OSError, ValueError):  # a worker gone is seen on read
            _write(self.process.stdin, message)

    def _read(self, setup: bytes, messages: queue.Queue) -> None:
        """Hand the worker its setup, then put its messages on the parent's queue.

        The setup is written here, not in ``__init__``: the write blocks until the
        worker has started and read it, and the workers start side by side.
        """
        try:
            with self._lock, contextlib.suppress(BrokenPipeError, OSError):  # the setup, already pickled
                self.process.stdin.write(setup)
                self.process.stdin.flush()
        finally:
            self._setup_written.set()
        try:
            while True:
                messages.put((self, pickle.load(self.process.stdout)))
        except (EOFError, OSError, pickle.UnpicklingError):
            messages.put((self, ("exit",)))
        except Exception as exc:  # noqa: BLE001 -- e.g. a class this process lacks: say so, or the parent waits forever
            unreadable = f"plan_many worker {self.number} sent what this process cannot read ({type(exc).__name__})"
            unreadable += f": {exc}"
            messages.put((self, ("error", InternalError(unreadable))))

    def hang_up(self) -> None:
        """Tell the worker to stop and close its input, without waiting for it to exit."""
        self.send(("stop",))
        with self._lock, contextlib.suppress(OSError):
            self.process.stdin.close()

    def close(self) -> None:
        self.hang_up()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def _write(stream: BinaryIO, message: Any) -> None:
    pickle.dump(message, stream, protocol=pickle.HIGHEST_PROTOCOL)
    stream.flush()


def _worker_main() -> None:
    """The worker's side: plan what the parent hands over, send back every event."""
    channel = os.fdopen(os.dup(1), "wb")  # messages only: anything else printed to stdout goes to stderr
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    incoming, stop = queue.Queue(), threading.Event()
    try:
        setup = pickle.load(sys.stdin.buffer)
    except EOFError:  # the parent went away before it sent anything
        return
    except Exception as exc:  # noqa: BLE001 -- e.g. a model whose class this process cannot import
        _write(channel, ("error", InternalError(f"plan_many worker: cannot load the model sent to it: {exc}")))
        return
    reader = threading.Thread(target=_read_parent, args=(incoming, stop), daemon=True)
    reader.start()
    try:
        for index, item in _plan_handed_over(functools.partial(_write, channel), incoming, setup, stop):
            _write(channel, ("event", index, item))
        _write(channel, ("done",))
    except BrokenPipeError:  # the parent is gone: nobody to tell
        return
    except Exception as exc:  # noqa: BLE001 -- every failure goes back to the parent, which raises it
        _write(channel, ("error", exc if _picklable(exc) else InternalError(f"{type(exc).__name__}: {exc}")))
    reader.join()  # until the parent closes our input: a reader still blocked on it would abort the exit


def _plan_handed_over(send: Callable[[tuple], None], incoming: queue.Queue, setup: dict, stop: threading.Event):
    """``stream_plan_many`` over the problems the parent hands over one by one, as rows free up; parent's indices.
    ``send`` gives the parent a message (the process's output, or the parent's queue for the calling process)."""
    from gideon_cd.lm.batch import DEFAULT_BATCH_SIZE, stream_plan_many

    indices: list[int] = []  # the parent's index of each problem taken, in the order taken
    rows = setup["options"].get("batch_size", DEFAULT_BATCH_SIZE)

    def handed_over() -> Iterator[Any]:
        send(("want", rows))  # every row is free at first: asked for at once, so the parent sees how many
        while True:
            taken = incoming.get()
            if taken is None:
                return
            if isinstance(taken, Exception):  # what the parent sent could not be read here
                raise InternalError(f"plan_many worker: cannot read the problem sent to it: {taken}")
            indices.append(taken[0])
            yield taken[1]
            if len(indices) >= rows:  # past the first rows, the next one asked for is the one a freed row wants
                send(("want", 1))

    events = stream_plan_many(handed_over(), setup["model"], stop_event=stop, workers=1, **setup["options"])
    for local, item in events:  # workers=1: this process plans what it is handed, it starts no workers of its own
        yield indices[local], item


def _read_parent(incoming: queue.Queue, stop: threading.Event) -> None:
    """Problems into ``incoming`` (``None`` once there are no more), ``stop`` set when asked or when the parent goes."""
    try:
        while True:
            message = pickle.load(sys.stdin.buffer)
            if message[0] == "problem":
                incoming.put(message[1:])
            elif message[0] == "end":
                incoming.put(None)
            else:
                stop.set()
    except (EOFError, OSError, pickle.UnpicklingError):
        stop.set()
        incoming.put(None)
    except Exception as exc:  # noqa: BLE001 -- e.g. a problem whose class this process lacks: the planner raises it
        incoming.put(exc)


def _picklable(exc: BaseException) -> bool:
    try:
        return isinstance(pickle.loads(pickle.dumps(exc)), type(exc))
    except Exception:  # noqa: BLE001 -- whatever fails to pickle is sent as text
        return False


if __name__ == "__main__":
    _worker_main()
