"""The worker processes of a parallel run (:class:`PiecePool`): each opens the bag itself and
computes whole pieces (:func:`~.segments.run_piece`); what a piece hands back goes through a
spool file (the worker never waits for the main process), its name through a pipe.

Workers are forks of this process where it runs a single thread (they start warm: imports,
typestores and caches are there), else fresh interpreters (``python -m
scanfusion_cli.pipeline.workers``: no inherited threads, locks or main module) whose
OMP/OpenBLAS/MKL threads are set to 1 before they import numpy (N workers use N cores, not N
times the cores). They run in a session
of their own and ignore SIGINT and SIGHUP (a terminal's Ctrl-C or hang-up must reach the main
process alone: it decides what to do), and exit when the main process closes their pipe or
dies. A worker that dies, or fails on a piece, gives the piece back: the main process computes
it itself (a bug then raises there, with its own traceback).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import select
import shutil
import signal
import struct
import tempfile
import traceback
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from scanfusion_cli.pipeline.loop import RunPlan
    from scanfusion_cli.pipeline.segments import Piece, PieceResult

#: Pieces a worker holds at once: one it computes, one waiting in its pipe (it never waits for
#: the main process, which may be computing a piece itself).
PER_WORKER = 2
#: Environment variables that cap the thread pools numpy's BLAS and OpenMP start.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


class _Worker:
    """One worker process and its two pipes (tasks in, names of spooled results out).

    Forked from this process where it holds a single thread (the worker then starts with
    this process's imports and caches: no interpreter to start, nothing to warm up), else a
    fresh interpreter (``python -m scanfusion_cli.pipeline.workers``). Either way it runs in a
    session of its own, ignores SIGINT and SIGHUP, writes nothing to the terminal, and reads
    the bag through a file of its own."""

    def __init__(self, init: bytes, others: list[_Worker]) -> None:
        task_r, task_w = os.pipe()
        res_r, res_w = os.pipe()
        try:
            self.proc: Any = (_fork(task_r, res_w, (task_w, res_r), others) if _can_fork()
                              else _spawn(task_r, res_w))
        except BaseException:
            for fd in (task_w, res_r):
                os.close(fd)
            raise
        finally:
            os.close(task_r)
            os.close(res_w)
        self.tasks = os.fdopen(task_w, "wb", buffering=0)
        self.results = FrameReader(res_r)
        self.pieces: list[Piece] = []  # sent, in order; their results come in that order
        self.alive = True
        self.send(init)

    def send(self, data: bytes) -> None:
        try:
            self.tasks.write(struct.pack("!I", len(data)) + data)
        except OSError:  # gone: its results pipe says so
            self.alive = False

    def close_pipes(self) -> None:
        with contextlib.suppress(OSError):
            self.tasks.close()
        with contextlib.suppress(OSError):
            self.results.close()


def _can_fork() -> bool:
    """Fork where it is safe: POSIX, and this process runs a single thread (a fork copies
    only the calling thread: another one's locks would stay held in the child)."""
    import threading

    return hasattr(os, "fork") and threading.active_count() == 1


def _spawn(task_r: int, res_w: int) -> Any:
    import subprocess
    import sys

    return subprocess.Popen(
        [sys.executable, "-m", "scanfusion_cli.pipeline.workers", str(task_r), str(res_w)],
        pass_fds=(task_r, res_w), env=_worker_env(), stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def _fork(task_r: int, res_w: int, mine: tuple[int, int], others: list[_Worker]) -> Any:
    """A forked worker: in the child, the worker's loop and os._exit (no cleanup of this
    process's objects runs there: its output file, its bag are left alone)."""
    pid = os.fork()
    if pid:
        return _Forked(pid)
    code = 1
    try:
        os.setsid()
        for sig in (signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        null = os.open(os.devnull, os.O_RDWR)
        for fd in (0, 1, 2):
            os.dup2(null, fd)
        for fd in mine:  # this process's ends of the child's pipes
            os.close(fd)
        for w in others:  # and of the other workers' (else they never see their pipe close)
            w.close_pipes()
        worker_main(task_r, res_w)
        code = 0
    finally:
        os._exit(code)


class _Forked:
    """What :class:`subprocess.Popen` gives for a forked child: pid, poll, wait, kill."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            with contextlib.suppress(ChildProcessError):
                done, status = os.waitpid(self.pid, os.WNOHANG)
                if done:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        import time

        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"worker {self.pid} still running")
            time.sleep(0.005)
        assert self.returncode is not None
        return self.returncode

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGKILL)


def _worker_env() -> dict[str, str]:
    """This process's environment, with THREAD_ENV = 1 and this package importable."""
    import scanfusion_cli

    env = dict(os.environ)
    env.update({k: "1" for k in THREAD_ENV})
    root = os.path.dirname(os.path.dirname(os.path.abspath(scanfusion_cli.__file__)))
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    return env


class PiecePool:
    """``workers`` worker processes for one run (0: none; the main process computes every
    piece). A context manager: leaving it stops them, and kills them when leaving by an
    exception (their work is not needed)."""

    def __init__(self, plan: RunPlan, workers: int) -> None:
        self.spool = Path(tempfile.mkdtemp(prefix="scanfusion-pieces-"))
        try:
            filters = pickle.dumps(warnings.filters)
        except Exception:  # an unpicklable filter: the workers keep Python's defaults
            filters = b""
        init = pickle.dumps((plan, str(self.spool), filters), protocol=5)
        self.workers: list[_Worker] = []
        self.lost: list[Piece] = []  # pieces a worker gave back: the main process computes
        try:
            for _ in range(workers):
                self.workers.append(_Worker(init, self.workers))
        except OSError:  # no interpreter to start, no fds left: fewer workers (maybe none)
            pass
        except BaseException:
            self.close(kill=True)
            raise

    def __enter__(self) -> PiecePool:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(kill=exc_type is not None)

    @property
    def idle(self) -> bool:
        """A worker can take a piece (it holds fewer than PER_WORKER)."""
        return any(w.alive and len(w.pieces) < PER_WORKER for w in self.workers)

    @property
    def busy(self) -> bool:
        """A worker holds a piece."""
        return any(w.pieces for w in self.workers)

    def send(self, piece: Piece) -> None:
        """To the worker that holds the fewest pieces."""
        w = min((w for w in self.workers if w.alive and len(w.pieces) < PER_WORKER),
                key=lambda w: len(w.pieces))
        w.pieces.append(piece)
        w.send(pickle.dumps(piece, protocol=5))

    def ready(self) -> bool:
        """A result has arrived (or a worker has gone)."""
        return bool(self._readable(0.0))

    def _readable(self, timeout: float | None) -> list[_Worker]:
        busy = {w.results.fileno(): w for w in self.workers if w.pieces}
        if not busy:
            return []
        r, _, _ = select.select(list(busy), [], [], timeout)
        return [busy[fd] for fd in r]

    def wait(self) -> list[PieceResult]:
        """The results that arrive next (blocks until one does; [] when no worker holds a
        piece). Pieces a worker could not compute are in :attr:`lost` then."""
        out: list[PieceResult] = []
        for w in self._readable(None):
            try:
                path, _error = pickle.loads(w.results.frame())
            except (EOFError, OSError, pickle.UnpicklingError):
                w.alive = False
                self.lost.extend(w.pieces)
                w.pieces.clear()
                continue
            piece = w.pieces.pop(0)
            if path is None:  # it raised: computed here again, where a bug says so
                self.lost.append(piece)
                continue
            with open(path, "rb") as f:
                out.append(pickle.load(f))
            os.unlink(path)
        return out

    def close(self, kill: bool = False) -> None:
        """Stop the workers: close their pipes (they exit) and reap them; kill them at once
        with ``kill`` (or a straggler)."""
        for w in self.workers:
            if kill and w.proc.poll() is None:
                w.proc.kill()
            with contextlib.suppress(OSError):
                w.tasks.close()
        for w in self.workers:
            try:
                w.proc.wait(timeout=5.0)
            except Exception:  # subprocess.TimeoutExpired
                w.proc.kill()
                w.proc.wait(timeout=5.0)
            with contextlib.suppress(OSError):
                w.results.close()
        shutil.rmtree(self.spool, ignore_errors=True)


class FrameReader:
    """Reads length-prefixed frames (a 4-byte big-endian length, then the bytes) from a
    pipe."""

    def __init__(self, fd: int) -> None:
        self._f = os.fdopen(fd, "rb", buffering=0)

    def fileno(self) -> int:
        return self._f.fileno()

    def _exactly(self, n: int) -> bytearray:
        buf = bytearray(n)
        view = memoryview(buf)
        got = 0
        while got < n:
            k = self._f.readinto(view[got:])
            if not k:
                raise EOFError
            got += k
        return buf

    def frame(self) -> bytearray:
        (n,) = struct.unpack("!I", self._exactly(4))
        return self._exactly(n)

    def close(self) -> None:
        self._f.close()


def worker_main(task_fd: int, result_fd: int) -> None:
    """A worker's loop: the run's plan, then a piece in, its result spooled and named, until
    the main process closes the pipe (or dies)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    tasks = FrameReader(task_fd)
    results = os.fdopen(result_fd, "wb", buffering=0)
    try:
        plan, spool, filters = pickle.loads(tasks.frame())
    except (EOFError, OSError):
        return
    if filters:
        try:
            warnings.filters[:] = pickle.loads(filters)  # type: ignore[index]
        except Exception:  # a category this interpreter cannot import: keep the defaults
            pass
    _serve(plan, spool, tasks, results)
    # the pipe closed: the main process has read every result, or died (then nobody else
    # removes the spool)
    shutil.rmtree(spool, ignore_errors=True)


def _serve(plan: RunPlan, spool: str, tasks: FrameReader, results: Any) -> None:
    from scanfusion_cli.io import open_bag
    from scanfusion_cli.pipeline.segments import PieceResult, run_piece

    with open_bag(plan.input, lidar_model=plan.options.lidar_model) as bag:
        while True:
            try:
                piece = pickle.loads(tasks.frame())
            except (EOFError, OSError):
                return
            try:
                res = run_piece(plan, bag, piece)
                path = os.path.join(spool, f"piece-{piece.number}.pickle")
                try:
                    data = pickle.dumps(res, protocol=5)
                except Exception as err:  # a slot that does not pickle: the serial run
                    data = pickle.dumps(PieceResult(piece.number, fallback=f"a slot of piece "
                                                    f"{piece.number} cannot be sent ({err})"))
                with open(path, "wb") as f:
                    f.write(data)
                reply = pickle.dumps((path, None))
            except Exception:  # not a bad message but a bug: the main process redoes it
                reply = pickle.dumps((None, traceback.format_exc()))
            try:
                results.write(struct.pack("!I", len(reply)) + reply)
            except OSError:
                return


if __name__ == "__main__":
    import sys

    worker_main(int(sys.argv[1]), int(sys.argv[2]))
