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
from concurrent.futures import ThreadPoolExecutor, wait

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


class _Pools:
    """The process's worker threads, started on first use: `workers(n)` a pool of at least n
    threads for the plane chunks and bands, `background()` two threads for work beside them (the
    plane bounds, the sampler's set-up). A forked child starts its own (the parent's threads do
    not exist there). Work asked for on a worker thread (of these pools or of any other) gets
    threads of its own, as before: a job waiting on jobs queued behind it in the same pool would
    wait for ever."""

    def __init__(self):
        self.lock = threading.Lock()
        self.main: ThreadPoolExecutor | None = None
        self.side: ThreadPoolExecutor | None = None
        self.inside = threading.local()

    def after_fork(self) -> None:
        """In a forked child: a new lock (the parent's may have been held) and no pools."""
        self.lock, self.main, self.side = threading.Lock(), None, None

    def workers(self, n: int) -> ThreadPoolExecutor | None:
        """The shared pool of at least n threads; None on a worker thread. A smaller pool is
        replaced, not shut down: a caller that holds it still submits to it, and its threads end
        when it is dropped."""
        if getattr(self.inside, "job", False):
            return None
        with self.lock:
            if self.main is None or self.main._max_workers < n:
                self.main = ThreadPoolExecutor(n, thread_name_prefix="fadiv-classic")
            return self.main

    def background(self) -> ThreadPoolExecutor:
        with self.lock:
            if self.side is None:
                self.side = ThreadPoolExecutor(2, thread_name_prefix="fadiv-classic-side")
            return self.side


_POOLS = _Pools()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_POOLS.after_fork)


def _as_worker(fn):
    """fn wrapped to run on a worker thread as the calling thread would: inference mode is per
    thread (workers must share the caller's, or in-place writes into tensors made under it fail),
    and so is OpenMP's thread count (one: the workers use the cores); marked as a worker's job
    while it runs (work it asks for gets threads of its own: `_Pools`)."""
    inference = torch.is_inference_mode_enabled()

    def run(*args):
        torch.set_num_threads(1)
        inside = getattr(_POOLS.inside, "job", False)
        _POOLS.inside.job = True
        try:
            with torch.inference_mode(inference):
                return fn(*args)
        finally:
            _POOLS.inside.job = inside

    return run


def _map(fn, items: list, n: int) -> list:
    """[fn(x) for x in items] on n worker threads (`_as_worker`), the results in order. If one
    raises (or the caller is interrupted), the jobs not started are cancelled and the started
    ones finished before the exception goes on, as when each call had threads of its own."""
    pool = _POOLS.workers(n)
    if pool is None:  # on a worker thread: threads of its own
        with ThreadPoolExecutor(n) as own:
            return list(own.map(_as_worker(fn), items))
    run = _as_worker(fn)
    if n < pool._max_workers:  # exactly n at once, as a pool of n would
        sem, inner = threading.Semaphore(n), run

        def run(x):
            with sem:
                return inner(x)

    futures = [pool.submit(run, x) for x in items]
    try:
        return [f.result() for f in futures]
    except BaseException:
        for f in futures:
            f.cancel()
        wait(futures)
        raise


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
