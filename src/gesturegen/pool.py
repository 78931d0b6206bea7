"""Worker processes that stop at once: SIGINT/SIGTERM handling, cleanup, parent-death exit."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import signal
import sys
import threading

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
    """Worker processes fed from one queue. Unlike concurrent.futures, it can stop at once
    (queued files are dropped, running ones cut short and cleaned up) and it says which file
    a crashed worker held, then replaces the worker."""

    def __init__(self, jobs: int):
        # spawn: workers start clean (no onnxruntime thread pools inherited through fork)
        self.ctx = multiprocessing.get_context("spawn")
        self.jobs = jobs
        self.workers: dict = {}  # pid -> process
        self.held: dict = {}  # pid -> relative path of the file that worker is on

    def _start(self) -> None:
        p = self.ctx.Process(target=_worker, daemon=True,
                             args=(self.work, self.tasks, self.results, os.getpid()))
        p.start()
        self.workers[p.pid] = p

    def run(self, work, tasks):
        """Yield (key, work(task)) for every (key, task) in tasks, in completion order; a task
        whose worker died yields (key, message). `work` must be a module-level function
        (workers are spawned) that returns its outcome rather than raise."""
        self.work = work
        self.tasks, self.results = self.ctx.Queue(), self.ctx.Queue()
        self.tasks.cancel_join_thread()  # never wait to flush files no one will take
        for item in tasks:
            self.tasks.put(item)
        for _ in range(self.jobs):
            self.tasks.put(None)
        try:
            for _ in range(self.jobs):
                self._start()
            pending = len(tasks)
            while pending:
                for done in self._next():
                    pending -= 1
                    yield done
            for p in self.workers.values():
                p.join(STOP_SECONDS)  # each has taken its stop sign and is exiting
        finally:
            self._stop()

    def _next(self) -> list:
        try:
            kind, pid, rel, outcome = self.results.get(timeout=POLL_SECONDS)
        except queue.Empty:
            return self._reap()
        if kind == "start":
            self.held[pid] = rel
            return []
        if self.held.get(pid) != rel:
            return []  # already reported as lost with its worker
        del self.held[pid]
        return [(rel, outcome)]

    def _reap(self) -> list:
        lost = []
        for pid, p in list(self.workers.items()):
            if p.exitcode is None or p.exitcode == 0:
                continue
            del self.workers[pid]
            if pid in self.held:
                lost.append((self.held.pop(pid), f"the worker processing it stopped (exit "
                                                  f"status {p.exitcode}: killed or crashed)"))
            self._start()
        return lost

    def _stop(self) -> None:
        for p in self.workers.values():
            if p.is_alive():
                p.terminate()  # SIGTERM: the worker removes its temporaries and exits
        for p in self.workers.values():
            p.join(STOP_SECONDS)
            if p.is_alive():
                p.kill()
                p.join(STOP_SECONDS)
        self.results.close()
        self.tasks.close()


def _worker(work, tasks, results, parent: int) -> None:
    """One job: take tasks until the queue says stop; exits when its parent dies."""
    _worker_init(parent)
    try:
        while True:
            item = tasks.get()
            if item is None:
                signal.signal(signal.SIGTERM, signal.SIG_DFL)  # done: exit quietly if stopped
                return
            key, task = item
            results.put(("start", os.getpid(), key, None))
            results.put(("done", os.getpid(), key, work(task)))
    except KeyboardInterrupt:  # SIGTERM from the parent, after the temporaries are removed
        sys.exit(EXIT_CODES[signal.SIGTERM])


def _worker_init(parent: int) -> None:
    # Each worker is one job on one core: keep numpy's BLAS from starting its own threads.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which stops us

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int) -> None:
    """A worker whose parent died (even by SIGKILL) stops, cleaning up as on SIGTERM."""
    import _thread
    import time

    while os.getppid() == parent:
        time.sleep(POLL_SECONDS)
    _thread.interrupt_main(signal.SIGTERM)
    time.sleep(STOP_SECONDS)
    os._exit(EXIT_CODES[signal.SIGTERM])  # the main thread is stuck in native code
