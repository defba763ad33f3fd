"""Heavy work off the event loop: fits, controller designs and their margins, the report.

Over a real link the loop must answer every 30 ms tick and PX4 declares offboard lost after
COM_OF_LOSS_T (1.0 s); on a companion computer a fit or a design takes seconds of pure Python,
and in a thread it holds the GIL the loop needs (measured: a 7.9 s report in a thread, a 1.2 s
MPC design on the loop, and the link declared lost). So over a real link every such call runs in
one spawned worker process, started (its imports done, at a lower priority than the loop) when
the mission starts. In lockstep vehicle time stands still while the companion computes, and the
call runs in a thread of this process. Both give the same results: the calls are deterministic
and their arguments and results cross by pickle, which keeps floats exactly.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time

WORKER_NICE = 10  # below the loop's priority (and SCHED_IDLE where there is one): the worker takes what the loop leaves
PARENT_CHECK_S = 1.0  # how often the worker looks for its parent (where the kernel cannot be asked to tell it)
PR_SET_PDEATHSIG = 1  # linux/prctl.h
WARM_IMPORTS = ("swingdamp.fit.pipeline", "swingdamp.design.factory", "swingdamp.design.margins",
                "swingdamp.report.html", "swingdamp.report.run")


def _worker_init(parent: int) -> None:
    """In the worker: a lower priority than the loop, deaf to the pilot's Ctrl-C (the mission
    hears it and lands; a worker killed by it would lose the fit), gone with its parent (a
    companion killed outright would otherwise leave it behind: a spawned worker holds both ends
    of its own call pipe and never sees it close), the heavy imports done. ``parent`` is the pid
    of the companion that started it, given by the companion itself: a companion killed while
    this process was still starting has left it to another parent already, which
    ``os.getppid()`` here would take for its own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    if os.getppid() != parent:  # it died before that took hold (or before this process ran at all)
        os._exit(0)

    def orphaned() -> None:  # where the kernel cannot be asked (not Linux)
        while os.getppid() == parent:
            time.sleep(PARENT_CHECK_S)
        os._exit(0)

    threading.Thread(target=orphaned, name="parent-watch", daemon=True).start()
    try:  # Linux: runs only when the loop (on its core) has nothing to do
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.nice(WORKER_NICE)
    except OSError:
        pass
    import importlib

    for name in WARM_IMPORTS:
        importlib.import_module(name)


def _die_with_parent() -> None:
    """Linux: the kernel kills this process (SIGKILL) when its parent dies (prctl
    PR_SET_PDEATHSIG). The worker runs SCHED_IDLE: on a machine whose cores are busy it may not
    get the CPU for seconds, and its own watch (``orphaned``) would linger that long or longer;
    the kernel's signal needs nothing of it. The parent is the thread that started the pool: the
    event loop's, which lives as long as the companion."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _ready() -> int:
    return os.getpid()


class Offloader:
    """``await offload.run(fn, *args)``: ``fn(*args)`` in the worker process (``process=True``)
    or in a thread. ``fn`` and its arguments must be picklable (module-level functions)."""

    def __init__(self, process: bool):
        self.process = process
        self._pool: cf.Executor | None = None

    def start(self) -> "Offloader":
        """Start the worker now, so that its start-up and imports overlap the flight before."""
        if self.process and self._pool is None:
            self._pool = cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_worker_init, initargs=(os.getpid(),))
            self._started = self._pool.submit(_ready)  # starts the process (and its imports) at once
        return self

    def worker_pid(self, timeout_s: float = 120.0) -> int | None:
        """The worker process's pid once it is up (None without one)."""
        return self._started.result(timeout_s) if self.process and self._pool is not None else None

    async def ready(self) -> None:
        """Wait until the worker is up with its imports done (at once without one): its start-up
        then competes with nothing of the flight's (on a one-core share it would take the loop's
        CPU quota whatever its priority)."""
        if self.process and self._pool is not None:
            try:
                await asyncio.wrap_future(self._started)
            except cf.process.BrokenProcessPool:
                self._pool = None
                raise RuntimeError("the worker process for the fits and designs did not start") from None

    async def run(self, fn, *args):
        loop = asyncio.get_running_loop()
        if not self.process:
            return await loop.run_in_executor(None, fn, *args)
        self.start()
        try:
            return await loop.run_in_executor(self._pool, fn, *args)
        except cf.process.BrokenProcessPool:
            self._pool = None
            raise RuntimeError(f"the worker process died while running {getattr(fn, '__name__', fn)}") from None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> "Offloader":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
