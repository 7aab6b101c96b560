"""Every run in a fresh process forked from a warmed-up one: isolated, killable, cheap.

The simulator registry, cflib's driver list, the numba dispatchers and the event loop are
process-global, so two runs in one process would share them. A fresh interpreter per run costs
~5 s of CPU (imports and loading the compiled vision loops), a quarter of a run. So each worker
keeps one *template* process (``python -m groundstation.campaign.isolation``) that imports
everything and compiles the vision hot loops once, never flies, and forks a child per run: the
child starts from the template's pristine state (checked: :func:`process_state`), flies, writes
its row to a pipe and exits; nothing it did survives it. The template holds the per-run time
limit: a child that does not answer within the limit plus a grace is killed and recorded as a
timeout; one that dies (a signal) is recorded as failed.

The template must stay single-threaded so that forking it is safe; it checks that before each
fork (``threads`` in its state) and refuses to fork otherwise.
"""

from __future__ import annotations

import gc
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from groundstation.campaign.status import RunStatus

#: Past the run's own limit, how long the template waits for the child's safe exit and row.
GRACE_S = 30.0
#: A child checks this often that its template is alive (it exits when orphaned).
ORPHAN_CHECK_S = 1.0
#: How much of a child's own output (logging, warnings) comes back with its row.
OUTPUT_TAIL_BYTES = 8192
#: How long a worker waits for a template to import and warm up.
START_TIMEOUT_S = 600.0
#: Environment of a template: one BLAS thread (runs are side by side already) and no threads
#: started at import, so the template can fork.
TEMPLATE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Dask's nanny sets this for its workers; a fixed trim threshold also switches off glibc's
#: dynamic mmap threshold, so every frame-sized array became a fresh mmap (page faults on every
#: frame): dry runs in Dask workers ran ~1.5x slower than the same runs outside. Not for runs.
TEMPLATE_UNSET = ("MALLOC_TRIM_THRESHOLD_",)


def process_state() -> dict[str, Any]:
    """The process-global state a run leaves behind, as plain values to compare."""
    # Deferred: loaded in the forked template process only (warm start before the first run).
    import asyncio

    import cflib.crtp

    from groundstation.sim import registry

    policy = asyncio.get_event_loop_policy()
    local = getattr(policy, "_local", None)
    loop = getattr(local, "_loop", None)
    return {
        "sim_worlds": registry.registered_uris(),
        "cflib_drivers": [cls.__name__ for cls in cflib.crtp.CLASSES],
        "event_loop": loop is not None,
        "threads": threading.active_count(),
        "os_threads": _os_threads(),
    }


def _os_threads() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


# ---- the child --------------------------------------------------------------------------------


def _exit_when_orphaned(parent: int) -> None:
    def watch() -> None:
        while True:
            time.sleep(ORPHAN_CHECK_S)
            if os.getppid() != parent:
                os._exit(3)

    threading.Thread(target=watch, name="orphan-watch", daemon=True).start()


def fork_and_run(
    target: Callable[[dict[str, Any]], dict[str, Any]],
    task: dict[str, Any],
    limit_s: float,
    pristine: dict[str, Any] | None = None,
    abort_fd: int | None = None,
) -> dict[str, Any]:
    """Run ``target(task)`` in a forked child; its row, or a timeout / failed row.

    The child's start state is compared with ``pristine`` (the row's ``isolated``), and its
    state after the run is returned under ``state_after`` (what a shared process would have
    handed to the next run). ``abort_fd`` becoming readable (the worker closed our stdin: it is
    gone or interrupted) kills the child at once: nobody would read its row.
    """
    read_fd, write_fd = os.pipe()
    parent = os.getpid()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 0
        try:
            os.close(read_fd)
            output = _capture_output()
            _exit_when_orphaned(parent)
            start = process_state()
            row = target(task)
            row["isolated"] = pristine is not None and _same_start(start, pristine)
            row["state_after"] = process_state()
            row["output_tail"] = _tail(output)
            data = json.dumps(row, default=str).encode("utf-8")
        except BaseException as exc:  # noqa: BLE001 - the parent must get a row whatever happens
            data = json.dumps(
                {"status": RunStatus.FAILED, "error": f"{type(exc).__name__}: {exc}"}
            ).encode("utf-8")
            code = 1
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(write_fd, view) :]
        finally:
            os._exit(code)
    os.close(write_fd)
    chunks: list[bytes] = []
    timed_out = aborted = False
    deadline = t0 + limit_s + GRACE_S
    watch = [read_fd] if abort_fd is None else [read_fd, abort_fd]
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                timed_out = True
                break
            ready, _, _ = select.select(watch, [], [], left)
            if abort_fd is not None and abort_fd in ready:
                aborted = True
                break
            if not ready:
                continue
            chunk = os.read(read_fd, 1 << 16)
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(read_fd)
        if timed_out or aborted:
            _kill(pid)
        _, status = os.waitpid(pid, 0)
    base = {"key": task.get("key"), "seed": task.get("seed")}
    wall_s = round(time.monotonic() - t0, 3)
    if aborted:
        error = "aborted: the worker went away"
        return {**base, "status": RunStatus.FAILED, "error": error, "reason": error}
    if timed_out:
        reason = f"killed: no answer within the time limit {limit_s:g} s + {GRACE_S:g} s grace"
        return {**base, "status": RunStatus.TIMEOUT, "reason": reason, "wall_s": wall_s}
    try:
        row = json.loads(b"".join(chunks).decode("utf-8"))
    except ValueError:
        how = _describe_status(status)
        error = f"the run's process died ({how}) before it reported"
        return {
            **base,
            "status": RunStatus.FAILED,
            "error": error,
            "reason": error,
            "wall_s": wall_s,
        }
    return {**base, **row}


def _capture_output() -> Any:
    """Send the child's stdout and stderr (log lines, warnings) to a file of its own."""
    import tempfile

    sys.stdout.flush()
    sys.stderr.flush()
    fh = tempfile.TemporaryFile()  # noqa: SIM115 - open for the whole life of the child
    os.dup2(fh.fileno(), 1)
    os.dup2(fh.fileno(), 2)
    return fh


def _tail(fh: Any) -> str:
    sys.stdout.flush()
    sys.stderr.flush()
    size = fh.seek(0, os.SEEK_END)
    fh.seek(max(0, size - OUTPUT_TAIL_BYTES))
    data: bytes = fh.read()
    return data.decode("utf-8", errors="replace")


def _same_start(start: dict[str, Any], pristine: dict[str, Any]) -> bool:
    """The child starts as the template was: no worlds, no drivers, no loop. Its own
    orphan-watch thread is the one thread it may add."""
    keys = ("sim_worlds", "cflib_drivers", "event_loop")
    return (
        all(start[k] == pristine[k] for k in keys) and start["threads"] == pristine["threads"] + 1
    )


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _describe_status(status: int) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            return f"signal {signal.Signals(sig).name}"
        except ValueError:
            return f"signal {sig}"
    return f"exit status {os.WEXITSTATUS(status)}"


# ---- the template process -----------------------------------------------------------------------


def warm_up() -> None:
    """Import what a run imports and compile the vision hot loops, flying nothing."""
    # Deferred: loaded in the forked template process only (warm start before the first run).
    import cv2

    cv2.setNumThreads(1)
    import cflib.crazyflie
    import cflib.crtp  # noqa: F401

    import groundstation.estimation.estimator
    import groundstation.pipeline
    import groundstation.planner.machine
    import groundstation.radio.radio
    import groundstation.sim.camera
    import groundstation.sim.driver
    import groundstation.sim.world  # noqa: F401
    from groundstation.assembly.parts import build_perception
    from groundstation.profile import load_profile

    build_perception(load_profile()).warm_up()


def template_main() -> int:
    """The template's loop: one JSON task per line in, one JSON row per line out."""
    # Deferred: loaded in the forked template process only (warm start before the first run).
    from groundstation.campaign.execute import execute_run

    out = os.fdopen(os.dup(sys.stdout.fileno()), "w", encoding="utf-8", buffering=1)
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # stray prints must not break the protocol
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the worker decides; Ctrl+C reaches us too
    warm_up()
    gc.collect()
    gc.freeze()  # the children's collector leaves the template's objects (and pages) alone
    pristine = process_state()
    out.write(json.dumps({"ready": pristine}) + "\n")
    for line in sys.stdin:
        task = json.loads(line)
        state = process_state()
        if state["threads"] != 1 or state["os_threads"] != 1:
            row = {
                "key": task.get("key"),
                "seed": task.get("seed"),
                "status": RunStatus.FAILED,
                "error": f"template process not single-threaded ({state}): not forking",
            }
        else:
            limit_s = float(task["time_limit_s"])
            row = fork_and_run(execute_run, task, limit_s, pristine, abort_fd=sys.stdin.fileno())
        try:
            out.write(json.dumps(row, default=str) + "\n")
        except BrokenPipeError:  # the worker is gone: nobody to answer
            return 0
    return 0


def template_env(environ: Mapping[str, str]) -> dict[str, str]:
    """The environment a template (and so every run) gets from its worker's."""
    env = {k: v for k, v in environ.items() if k not in TEMPLATE_UNSET}
    env.update(TEMPLATE_ENV)
    return env


class TemplateDied(RuntimeError):
    pass


class Template:
    """A worker's handle on one template process (one run at a time)."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "groundstation.campaign.isolation"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=template_env(os.environ),
            text=True,
            bufsize=1,
        )
        self.ready = False
        with _templates_lock:
            _templates.add(self)
        ready = self._read(START_TIMEOUT_S)
        if "ready" not in ready:
            raise TemplateDied(f"template process did not start: {ready}")
        self.pristine: dict[str, Any] = ready["ready"]
        self.ready = True

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _read(self, timeout_s: float) -> dict[str, Any]:
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        if not line:
            self.close()
            raise TemplateDied("no answer" if not ready else "template process exited")
        answer: dict[str, Any] = json.loads(line)
        return answer

    def run(self, task: dict[str, Any]) -> dict[str, Any]:
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(json.dumps(task) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            self.close()
            raise TemplateDied(str(exc)) from exc
        return self._read(float(task["time_limit_s"]) + 2 * GRACE_S)

    def abort(self) -> None:
        """End the run in flight now (the template kills it when its stdin closes)."""
        if not self.ready:  # still importing: nothing of value to wait for
            self.proc.kill()
            return
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        except OSError:
            pass

    def close(self) -> None:
        with _templates_lock:
            _templates.discard(self)
        if self.proc.poll() is None:
            try:
                if self.proc.stdin is not None:
                    self.proc.stdin.close()  # the template's loop ends
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


_local = threading.local()
_templates_lock = threading.Lock()
_templates: set[Template] = set()


def abort_all() -> None:
    """Ctrl+C in a campaign with local workers: end every run of this process now."""
    with _templates_lock:
        templates = list(_templates)
    for template in templates:
        template.abort()


def run_isolated(task: dict[str, Any]) -> dict[str, Any]:
    """The Dask task: one run in a child of this worker thread's template process."""
    template: Template | None = getattr(_local, "template", None)
    try:
        if template is None or not template.alive():
            template = _local.template = Template()
        row = template.run(task)
    except TemplateDied as exc:
        _local.template = None
        error = f"worker's template process failed: {exc}"
        row = {"key": task["key"], "seed": task["seed"], "status": RunStatus.FAILED}
        row.update(error=error, reason=error)
    row["worker"] = _worker_name()
    return row


def _worker_name() -> str:
    """The Dask worker's address (local workers are threads of one process), else host:pid."""
    import socket

    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}:{threading.get_ident()}"


if __name__ == "__main__":
    sys.exit(template_main())
