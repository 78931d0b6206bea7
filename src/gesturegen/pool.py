"""Worker processes that stop at once: SIGINT/SIGTERM handling, cleanup, parent-death exit."""

from __future__ import annotations

import _thread
import collections
import contextlib
import multiprocessing
import multiprocessing.connection as mp_connection
import os
import signal
import sys
import threading
import time

POLL_SECONDS = 0.2  # how often the parent looks at its workers and workers at their parent
STOP_SECONDS = 3.0  # a stopped worker gets this long to clean up before it is killed
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + signal number, as shells do

__all__ = ["Interrupted", "Pool", "signals_raise", "EXIT_CODES"]


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived; `code` is the exit status (130 or 143)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.code = EXIT_CODES.get(signum, 128 + signum)


@contextlib.contextmanager
def signals_raise():
    """SIGINT and SIGTERM raise Interrupted in the main thread while the batch runs."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return

    def handler(signum, frame):
        raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in EXIT_CODES}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


class Pool:
    """Worker processes, each fed one task at a time over its own pipe. Unlike
    concurrent.futures, it can stop at once (queued tasks are dropped, running ones cut
    short and cleaned up), and a worker that dies fails only the task it held: the parent
    always knows which one, as it hands them out itself."""

    def __init__(self, jobs: int):
        # spawn: workers start clean (no onnxruntime thread pools inherited through fork)
        self.ctx = multiprocessing.get_context("spawn")
        self.jobs = jobs
        self.workers: dict = {}  # process sentinel -> (process, connection)
        self.held: dict = {}  # process sentinel -> key of the task that worker is on
        self.idle_deaths = 0

    def _start(self, work) -> None:
        mine, theirs = self.ctx.Pipe()
        p = self.ctx.Process(target=_worker, args=(work, theirs, os.getpid()), daemon=True)
        p.start()
        theirs.close()
        self.workers[p.sentinel] = (p, mine)

    def run(self, work, tasks):
        """Yield (key, work(task)) for every (key, task) in tasks, in completion order; a task
        whose worker died yields (key, message). `work` must be a module-level function
        (workers are spawned) that returns its outcome rather than raise."""
        todo = collections.deque(tasks)
        pending = len(todo)
        try:
            for _ in range(min(self.jobs, pending)):
                self._start(work)
            while pending:
                self._feed(todo)
                for done in self._wait(work, todo):
                    pending -= 1
                    yield done
            for _, conn in self.workers.values():
                conn.send(None)  # stop sign: exit normally
        finally:
            self._stop()

    def _feed(self, todo) -> None:
        for sentinel, (_, conn) in self.workers.items():
            if todo and sentinel not in self.held:
                key, task = todo.popleft()
                self.held[sentinel] = key
                conn.send(task)

    def _wait(self, work, todo) -> list:
        busy = {self.workers[s][1]: s for s in self.held}
        ready = set(mp_connection.wait(list(busy) + list(self.workers), POLL_SECONDS))
        done = []
        for conn in ready & set(busy):
            with contextlib.suppress(EOFError, OSError):  # a dead worker: its sentinel says so
                outcome = conn.recv()
                done.append((self.held.pop(busy[conn]), outcome))
        for sentinel in ready & set(self.workers):
            p, conn = self.workers.pop(sentinel)
            p.join()
            conn.close()
            if sentinel in self.held:
                done.append((self.held.pop(sentinel), f"the worker processing it stopped "
                                                      f"(exit status {p.exitcode}: killed or "
                                                      f"crashed)"))
            elif todo:  # died between tasks or while starting: do not respawn it forever
                self.idle_deaths += 1
                if self.idle_deaths > 2 * self.jobs:
                    raise RuntimeError(f"worker processes keep dying outside any task (exit "
                                       f"status {p.exitcode}); run with --jobs 1 to see why")
            if todo or self.held:
                self._start(work)
        return done

    def _stop(self) -> None:
        for sentinel, (p, conn) in self.workers.items():
            conn.close()  # an idle worker reads EOF and exits
            if p.is_alive() and sentinel in self.held:
                p.terminate()  # SIGTERM: the worker removes its temporaries and exits
        for p, _ in self.workers.values():
            p.join(STOP_SECONDS)
            if p.is_alive():
                p.kill()
                p.join(STOP_SECONDS)


def _worker(work, conn, parent: int) -> None:
    """One job: run the tasks the parent sends until it sends None or goes away."""
    _worker_init(parent)
    try:
        while True:
            try:
                task = conn.recv()
            except EOFError:
                return  # the parent closed its end
            if task is None:
                return
            conn.send(work(task))
    except (BrokenPipeError, ConnectionResetError):
        return  # the parent stopped while we worked
    except KeyboardInterrupt:  # SIGTERM from the parent, after the temporaries are removed
        sys.exit(EXIT_CODES[signal.SIGTERM])
    finally:  # leaving, however: a stop from now on changes nothing (and prints no traceback)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _worker_init(parent: int) -> None:
    # Each worker is one job on one core: keep numpy's BLAS from starting its own threads.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which stops us

    def on_term(signum, frame):
        # One stop per worker: a second one (the parent-watch thread's, once a stopping
        # parent has exited) would raise again in the middle of the clean exit.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int) -> None:
    """A worker whose parent died (even by SIGKILL) stops, cleaning up as on SIGTERM."""
    while os.getppid() == parent:
        time.sleep(POLL_SECONDS)
    _thread.interrupt_main(signal.SIGTERM)
    time.sleep(STOP_SECONDS)
    os._exit(EXIT_CODES[signal.SIGTERM])  # the main thread is stuck in native code
