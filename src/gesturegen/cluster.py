"""Batch on a Ray cluster: the local batch's per-file work in one actor per worker process."""

from __future__ import annotations

import collections
import logging
import os
import socket
from pathlib import Path

from gesturegen.resume import remove_stale_temporaries
from gesturegen.runtime import load_model

LOCAL = "local"  # --cluster value that starts a cluster on this machine
LOCAL_STARTS = 2  # Ray gives its daemons a fixed 30 s to come up; a busy machine may need two
MIN_OBJECT_STORE = 100 * 1024 ** 2  # bytes; tasks and results are a few hundred bytes each
EXTRA_HINT = "pip install 'gesturegen[cluster]'"
PROBE_SECONDS = 5.0  # a head node that does not accept a TCP connection in this long is not up

__all__ = ["LOCAL", "require_ray", "run_on_cluster"]


def require_ray():
    """The ray module, or a RuntimeError saying which extra installs it."""
    try:
        import ray  # optional: only `batch --cluster` needs it
    except ImportError as e:
        raise RuntimeError(f"--cluster needs Ray, which is not installed; install it with "
                           f"`{EXTRA_HINT}`") from e
    return ray


class FileWorker:
    """One worker process: holds the loaded model (one onnxruntime session, one thread) and
    runs the local batch's per-file function `work` (given by the batch, so this module never
    imports it back) on each task it is given."""

    def __init__(self, model_dir: str, work):
        # Ray gives a one-CPU actor OMP_NUM_THREADS=1 already; keep it so outside Ray too.
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        self.work = work
        try:
            load_model(model_dir, threads=1)  # the cache `work` reads: loaded once per worker
        except Exception:  # noqa: BLE001 - each file then reports the error as its failure
            pass

    def run(self, task: tuple) -> str | None:
        return self.work(task)


def _unreachable(address: str) -> str | None:
    """Why HOST:PORT (or ray://HOST:PORT) takes no TCP connection, or None if it does (or the
    address is another of Ray's forms, such as `auto`). Ray itself retries a dead address for
    about ten minutes before it gives up; a refused or silent port is known at once."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return None
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_SECONDS).close()
    except OSError as e:
        return e.strerror or type(e).__name__
    return None


def _connect(ray, address: str, jobs: int) -> bool:
    """Start or join a cluster; True when this call connected (so it also disconnects)."""
    if ray.is_initialized():
        return False  # the caller's script connected already: use its cluster as it is
    quiet = {"logging_level": logging.WARNING, "log_to_driver": False}
    if address == LOCAL:
        how = {"num_cpus": jobs if jobs > 1 else (os.cpu_count() or 1),
               "include_dashboard": False, "object_store_memory": MIN_OBJECT_STORE}
        what, tries = "cannot start a local Ray cluster", LOCAL_STARTS
    else:
        how, what, tries = {"address": address}, "cannot connect to a Ray cluster there", 1
    hint = "start one with `ray start --head` and pass the address it prints, or use " \
           "--cluster local"
    why = None if address == LOCAL else _unreachable(address)
    if why is not None:
        raise RuntimeError(f"--cluster {address}: {what} ({why}); {hint}")
    for attempt in range(1, tries + 1):
        try:
            ray.init(**how, **quiet)
            return True
        except Exception as e:  # noqa: BLE001 - Ray raises plain Exception on a failed start
            ray.shutdown()  # what the failed start left running
            if attempt == tries:
                raise RuntimeError(f"--cluster {address}: {what} "
                                   f"({' '.join(str(e).split())}); {hint}") from e
    return True


def _absolute(task: tuple) -> tuple:
    # Workers on other nodes (or in another working folder) see only absolute paths.
    model_dir, src, dst, *rest = task
    return (str(Path(model_dir).absolute()), str(Path(src).absolute()),
            str(Path(dst).absolute()), *rest)


def run_on_cluster(tasks, address: str, jobs: int, out_dir, work):
    """Connect to the cluster now (so a bad address is an error before any progress shows) and
    return an iterator of (key, outcome) for each batch task as its worker finishes it, in
    completion order.

    `jobs` > 1 caps the workers (and sizes a local cluster); otherwise every CPU the cluster
    has gets one. Each worker holds one task at a time, so stopping loses little work; a
    worker that dies fails only its file. On any exit the workers are killed and what they
    left half-written in out_dir removed (the batch holds out_dir's lock throughout).
    `work(task) -> error message or None` is the batch's per-file function."""
    ray = require_ray()
    connected = _connect(ray, address, jobs)
    return _outcomes(ray, connected, collections.deque(_absolute(t) for t in tasks), jobs,
                     out_dir, work)


def _outcomes(ray, connected: bool, todo, jobs: int, out_dir, work):
    pool = None
    try:
        pool = _Workers(ray, todo[0][0] if todo else "", jobs, work)
        while todo or pool.held:
            pool.feed(todo)
            yield from pool.wait(todo)
    finally:
        try:
            if pool is not None:
                pool.stop()
        finally:
            if connected:
                ray.shutdown()
            if out_dir is not None:
                remove_stale_temporaries(out_dir)


class _Workers:
    """The actors, and which task each one is on."""

    def __init__(self, ray, model_dir: str, jobs: int, work):
        self.ray, self.work = ray, work
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.size = max(1, min(jobs, cpus) if jobs > 1 else cpus)
        self.actor_class = ray.remote(num_cpus=1)(FileWorker)
        self.model_dir = model_dir
        self.idle: list = [self._start() for _ in range(self.size)]
        self.held: dict = {}  # object ref -> (actor, task key)
        self.deaths = 0

    def _start(self):
        return self.actor_class.remote(self.model_dir, self.work)

    def feed(self, todo) -> None:
        while todo and self.idle:
            actor, task = self.idle.pop(), todo.popleft()
            self.held[actor.run.remote(task)] = (actor, task[3])

    def wait(self, todo):
        ready, _ = self.ray.wait(list(self.held), num_returns=1, timeout=0.5)
        for ref in ready:
            actor, key = self.held.pop(ref)
            try:
                outcome = self.ray.get(ref)
            except self.ray.exceptions.RayActorError as e:
                outcome = (f"the worker processing it stopped (killed or crashed: "
                           f"{' '.join(str(e).split())[:200]})")
                actor = self._replace(todo)
            if actor is not None:
                self.idle.append(actor)
            yield key, outcome

    def _replace(self, todo):
        self.deaths += 1
        if self.deaths > 2 * self.size and todo:
            raise RuntimeError(f"cluster workers keep dying ({self.deaths} so far); run with "
                               f"--jobs 1 on one machine to see why")
        return self._start()

    def stop(self) -> None:
        actors = {id(a): a for a in self.idle} | {id(a): a for a, _ in self.held.values()}
        for actor in actors.values():
            self.ray.kill(actor)
        if self.held:  # wait until the killed ones are gone before sweeping their temporaries
            self.ray.wait(list(self.held), num_returns=len(self.held), timeout=10)
        self.held.clear()
        self.idle.clear()
