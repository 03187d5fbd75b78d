"""The one background worker of the nodes: adaptation_node's and learning_node's thread.

A node's callbacks submit jobs; one thread runs them, so a long job (an adaptation, a checked
update) never stalls the executor. The thread is stopped and joined in ``destroy_node``: a
thread still inside OSQP or PyBullet (C++) when Python exits aborts the process.
"""

import collections
import threading
import traceback


class Abandoned(Exception):
    """Raised inside a running job once its worker stops: the job is dropped whole."""


class Worker:
    """One thread running submitted jobs in order, or only the latest one.

    Parameters
    ----------
    name : str
        Thread name.
    run : callable
        ``run(job)`` on the thread; returns the job's outcome.
    finish : callable
        ``finish(job, outcome, waiting)`` after each job, with its outcome (what ``run``
        returned or the exception it raised) and how many jobs wait. :meth:`pending` never
        sees a job between its end and its ``finish``.
    limit : int, optional
        Most jobs that may wait; one more is refused with a ValueError (``full_reason``).
    latest_only : bool
        A new job replaces the waiting one (which goes to ``superseded``) instead of queueing.
    superseded : callable, optional
        ``superseded(job)`` for a job replaced before it started (latest_only).
    full_reason : str
        Why a job is refused, after its count ahead; ``{limit}`` is filled in.
    on_error : callable, optional
        ``on_error(error)`` when ``finish`` raises (not while stopping); else the traceback is
        printed. The thread outlives both.
    """

    def __init__(self, name, run, finish, limit=None, latest_only=False, superseded=None,
                 full_reason='jobs are already running or waiting (at most {limit} wait)',
                 on_error=None):
        self._run = run
        self._finish = finish
        self._limit = limit
        self._latest_only = latest_only
        self._superseded = superseded
        self._full_reason = full_reason
        self._on_error = on_error
        self._cv = threading.Condition()
        # held from the end of a job until it is finished: pending() sees it running or
        # finished, never ended yet unfinished
        self._finishing = threading.Lock()
        self._jobs = collections.deque()
        self._running = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, job, taken=None):
        """Queue ``job``; return how many jobs come before it (ValueError if full).

        ``taken(ahead)``, if given, runs before the job can finish (its word comes first).
        """
        replaced = None
        with self._finishing:
            with self._cv:
                ahead = len(self._jobs) + self._running
                if self._latest_only and self._jobs:
                    replaced = self._jobs.popleft()
                elif self._limit is not None and len(self._jobs) >= self._limit:
                    raise ValueError(f'{ahead} ' + self._full_reason.format(limit=self._limit))
                self._jobs.append(job)
                self._cv.notify()
            if taken is not None:
                taken(ahead)
        if replaced is not None and self._superseded is not None:
            self._superseded(replaced)
        return ahead

    def pending(self):
        """Return how many jobs are running or waiting (not yet finished)."""
        with self._finishing, self._cv:
            return len(self._jobs) + self._running

    @property
    def stopping(self):
        """Whether :meth:`stop` was called (the running job ends at its next check)."""
        return self._stop.is_set()

    def check_not_abandoned(self):
        """Raise :class:`Abandoned` once :meth:`stop` was called (a running job's exit points)."""
        if self._stop.is_set():
            raise Abandoned('the node is shutting down: this update is dropped whole')

    def stop(self, timeout):
        """Drop the waiting jobs, stop after the running one; return whether the thread ended.

        Parameters
        ----------
        timeout : float
            Seconds to wait for the thread.
        """
        with self._cv:
            self._stop.set()
            self._jobs.clear()
            self._cv.notify()
        self._thread.join(timeout=timeout)
        return not self._thread.is_alive()

    def _loop(self):
        while True:
            with self._cv:
                while not self._jobs and not self._stop.is_set():
                    self._cv.wait()
                if self._stop.is_set():
                    return
                job = self._jobs.popleft()
                self._running = True
            try:
                outcome = self._run(job)
            except Exception as error:  # noqa: B902 - finished: the thread outlives it
                outcome = error
            with self._finishing:
                with self._cv:
                    self._running = False
                    waiting = len(self._jobs)
                    self._cv.notify_all()
                try:
                    self._finish(job, outcome, waiting)
                except Exception as error:  # noqa: B902 - the thread must outlive a failure
                    if self._stop.is_set():
                        continue
                    if self._on_error is not None:
                        self._on_error(error)
                    else:
                        traceback.print_exc()
