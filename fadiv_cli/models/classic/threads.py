"""Worker threads of the classical renderer: plane chunks dealt to threads, each running
single-threaded torch and cv2 ops on its own buffers.

Coarse tasks instead of many small ops each split across threads: the latter measured up to 5x
slower on a busy 2-core machine. The threads are kept for the process (`_Pools`), not started
anew for each step of each frame (14 starts a frame cost about 10 ms of a 100 ms fern frame);
they hold no renderer state: each job is given all it works on.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import torch


def chunk_planes(chunk: int, h: int, w: int) -> int:
    """Planes a worker takes at a time: `chunk`, fewer for large planes of (h, w), so that a chunk
    spans at most about 2^19 pixels (e.g. 1 plane for the 960x540 costs of a 1920x1080 frame, 8
    for the 252x189 ones of 504x378): fewer, larger ops against buffers that grow with the chunk
    (some 30 maps of 2^19 floats, 2 MiB each, per worker: more than a 16 MiB L3 cache holds; a
    1080p plane's passes run about 40 % slower per pixel than fern's, docs/classic.md)."""
    return max(1, min(int(chunk), (1 << 19) // max(1, h * w)))


def plane_groups(D: int, chunk: int, threads: int | None, needed: torch.Tensor | None = None) -> list:
    """Chunks of `chunk` planes of D, dealt round-robin to the worker threads (`threads`, default
    torch's thread count): [[(d0, d1), ...], ...]. With `needed` (D,) bool, the chunks with no
    needed plane are left out of their worker's list (a worker may get none): each worker folds
    the rest in the same order as without it, so the sums are the same bit for bit (a left-out
    chunk would have added nothing)."""
    C = min(chunk, D)
    chunks = [(d0, min(D, d0 + C)) for d0 in range(0, D, C)]
    workers = max(1, min(threads or torch.get_num_threads(), len(chunks)))
    if needed is not None:
        keep = [bool(needed[d0:d1].any()) for d0, d1 in chunks]
        return [[c for c, k in zip(chunks[i::workers], keep[i::workers]) if k] for i in range(workers)]
    return [chunks[i::workers] for i in range(workers)]


class single_threaded_ops:
    """Within: torch ops single-threaded (the worker threads over plane chunks use the cores), and
    cv2's own pool off when there are several workers (nested pools only contend)."""

    def __init__(self, several_workers: bool):
        self.several = several_workers

    def __enter__(self):
        import cv2

        self.prev, self.prev_cv = torch.get_num_threads(), cv2.getNumThreads()
        torch.set_num_threads(1)
        if self.several:
            cv2.setNumThreads(1)
        return self

    def __exit__(self, *exc):
        import cv2

        torch.set_num_threads(self.prev)
        cv2.setNumThreads(self.prev_cv)
        return False


def _as_worker(fn):
    """fn wrapped to run on a worker thread as the calling thread would: inference mode is per
    thread (workers must share the caller's, or in-place writes into tensors made under it fail),
    and so is OpenMP's thread count (one: the workers use the cores)."""
    inference = torch.is_inference_mode_enabled()

    def run(*args):
        torch.set_num_threads(1)
        with torch.inference_mode(inference):
            return fn(*args)

    return run


class _Pools:
    """The process's worker threads, started on first use: `workers(n)` a pool of at least n
    threads for the plane chunks and bands, `background()` two threads for work beside them (the
    plane bounds, the sampler's set-up). A forked child starts its own (the parent's threads do
    not exist there). A job that itself asks for workers gets a pool of its own, as before: a
    job waiting on jobs queued behind it in the same pool would wait for ever."""

    def __init__(self):
        self.lock, self.pid = threading.Lock(), None
        self.main: ThreadPoolExecutor | None = None
        self.side: ThreadPoolExecutor | None = None
        self.inside = threading.local()

    def _fresh(self) -> None:
        if self.pid != os.getpid():
            self.pid, self.main, self.side = os.getpid(), None, None

    def workers(self, n: int) -> ThreadPoolExecutor | None:
        """The shared pool of at least n threads; None on one of its own threads."""
        if getattr(self.inside, "job", False):
            return None
        with self.lock:
            self._fresh()
            if self.main is None or self.main._max_workers < n:
                old, self.main = self.main, ThreadPoolExecutor(n, thread_name_prefix="fadiv-classic")
                if old is not None:
                    old.shutdown(wait=False)
            return self.main

    def background(self) -> ThreadPoolExecutor:
        with self.lock:
            self._fresh()
            if self.side is None:
                self.side = ThreadPoolExecutor(2, thread_name_prefix="fadiv-classic-side")
            return self.side


_POOLS = _Pools()


def _pooled(fn):
    """fn marked, while it runs, as a job of the shared pool (`_Pools.workers`)."""

    def run(*args):
        _POOLS.inside.job = True
        try:
            return fn(*args)
        finally:
            _POOLS.inside.job = False

    return run


def _map(fn, items: list, n: int) -> list:
    """[fn(x) for x in items] on n worker threads (`_as_worker`), the results in order."""
    pool = _POOLS.workers(n)
    if pool is None:  # called from a job: threads of its own
        with ThreadPoolExecutor(n) as own:
            return list(own.map(_as_worker(fn), items))
    if n < pool._max_workers:  # exactly n at once, as a pool of n would
        sem = threading.Semaphore(n)

        def one(x, _fn=fn):
            with sem:
                return _fn(x)

        return list(pool.map(_pooled(_as_worker(one)), items))
    return list(pool.map(_pooled(_as_worker(fn)), items))


def run_groups(fn, groups: list) -> list:
    """fn(group) for every group of plane chunks, on worker threads when there are several."""
    if len(groups) == 1:
        return [fn(groups[0])]
    return _map(fn, groups, len(groups))


def run_jobs(jobs: list, workers: int) -> list:
    """[job() for job in jobs] on up to `workers` worker threads, each taking the next job as it
    gets free (work of uneven jobs evens out); the results in the jobs' order. For jobs whose
    results do not depend on the thread that runs them (not for folds into a worker's sums)."""
    if workers <= 1 or len(jobs) <= 1:
        return [job() for job in jobs]
    return _map(lambda job: job(), jobs, min(workers, len(jobs)))


def in_background(fn, *args):
    """fn(*args) on a thread beside the workers (one torch thread, the caller's inference mode),
    for work that can run beside them; the returned future's `result()` waits for it (and raises
    what it raised)."""
    return _POOLS.background().submit(_as_worker(fn), *args)
