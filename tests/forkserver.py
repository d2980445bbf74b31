"""Scripts run as fresh processes without paying the heavy imports each time: a fork server.

A test that runs a recipe as a user would (``python recipes/mmdil.py ...``) spends most of its time importing torch,
torchrl, scikit-learn and hydra. :class:`ForkServer` starts one process that imports those third-party libraries
once, then forks a child per script: the child changes directory, sets ``sys.argv``, the environment and its
stdout/stderr files, and runs the script with ``runpy`` as ``__main__``, so the script itself, this project's
packages and every import they make still run afresh in each child, as in a new process (the server imports none of
this project's modules: a script that forgets an import of ours still fails). The child's exit status is the
script's (a ``SystemExit`` code, 1 for an exception, minus the signal that killed it); it runs in its own process
group, which a timeout kills whole. What differs from a new process: ``env`` is merged into the server's
environment (not a replacement), variables read when torch is imported (``OMP_NUM_THREADS``) were read by the
server, and the child ends with ``os._exit`` after flushing (no ``atexit`` handlers).

Used by ``tests/test_recipes.py`` and ``tests/fault_injection.py``; a few tests keep real subprocesses where the
process itself is the point (the command-line check before torch is imported, a real Ctrl-C).
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

#: third-party libraries only (see the module docstring)
PRELOAD = (
    "torch",
    "tensordict",
    "torchrl.envs",
    "torchrl.collectors",
    "sklearn.tree",
    "gymnasium",
    "hydra",
    "omegaconf",
)


@dataclass
class Completed:
    """What ``subprocess.run(..., capture_output=True, text=True)`` returns, for a forked script."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str


def _serve(preload: list[str]) -> None:
    """The server: import ``preload``, then for every request line fork a child that runs the script."""
    import importlib
    import runpy

    for name in preload:
        importlib.import_module(name)
    out = sys.stdout
    for line in sys.stdin:
        req = json.loads(line)
        pid = os.fork()
        if pid == 0:  # the child: a fresh run of the script
            code = 1
            try:
                os.setpgid(0, 0)  # its own process group: a timeout stops its workers too
                os.chdir(req["cwd"])
                os.environ.update(req["env"])
                for fd, path in ((1, req["stdout"]), (2, req["stderr"])):
                    f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
                    os.dup2(f, fd)
                    os.close(f)
                null = os.open(os.devnull, os.O_RDONLY)
                os.dup2(null, 0)  # not the server's request pipe
                os.close(null)
                sys.stdin = open(0, closefd=False)
                sys.argv = list(req["argv"])
                sys.path[0] = os.path.dirname(os.path.abspath(req["argv"][0]))  # as python <script> sets it
                try:
                    runpy.run_path(req["argv"][0], run_name="__main__")
                    code = 0
                except SystemExit as e:
                    code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                    if not isinstance(e.code, (int, type(None))):
                        print(e.code, file=sys.stderr)
                except BaseException:
                    import traceback

                    traceback.print_exc()
                    code = 1
            finally:
                try:
                    sys.stdout.flush()
                    sys.stderr.flush()
                finally:
                    os._exit(code)
        out.write(json.dumps({"pid": pid}) + "\n")
        out.flush()
        _, status = os.waitpid(pid, 0)
        rc = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        out.write(json.dumps({"returncode": rc}) + "\n")
        out.flush()


class ForkServer:
    """One server process (started at the first :meth:`run`); :meth:`run` is ``subprocess.run(capture_output=True,
    text=True)`` for ``[sys.executable, script, *args]``."""

    def __init__(self, preload: tuple[str, ...] = PRELOAD) -> None:
        self.preload = preload
        self.proc: subprocess.Popen | None = None
        self.count = 0
        self.files: Path | None = None  # the children's stdout / stderr (made with the server)
        self._buffer = b""

    def _start(self) -> None:
        self.files = Path(tempfile.mkdtemp(prefix="forkserver_"))
        self._buffer = b""
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--serve", ",".join(self.preload)], stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )

    def _read(self, timeout: float) -> dict:
        """The server's next line, read from the raw pipe (a buffered reader could hold a line that select() does
        not see)."""
        fd = self.proc.stdout.fileno()
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buffer:
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise TimeoutError
            chunk = os.read(fd, 65536)
            if not chunk:
                raise RuntimeError(f"the fork server ended (exit {self.proc.poll()})")
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return json.loads(line)

    def run(self, cmd: list[str], cwd: str | Path, timeout: float = 600, env: dict | None = None) -> Completed:
        if cmd[0] == sys.executable:
            cmd = cmd[1:]
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.count += 1
        base = self.files / str(self.count)
        req = {
            "argv": [str(c) for c in cmd],
            "cwd": str(cwd),
            "env": {k: str(v) for k, v in (env or {}).items()},
            "stdout": f"{base}.out",
            "stderr": f"{base}.err",
        }
        self.proc.stdin.write((json.dumps(req) + "\n").encode())
        self.proc.stdin.flush()
        pid = self._read(120)["pid"]
        try:
            rc = self._read(timeout)["returncode"]
        except TimeoutError:
            with contextlib.suppress(ProcessLookupError):  # not reaped yet: the server waits for it
                os.killpg(pid, signal.SIGKILL)
            self._read(60)
            raise subprocess.TimeoutExpired(cmd, timeout) from None
        texts = []
        for suffix in (".out", ".err"):
            f = Path(f"{base}{suffix}")
            texts.append(f.read_text(errors="replace"))
            f.unlink()
        return Completed([sys.executable, *req["argv"]], rc, *texts)

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        if self.files is not None:
            shutil.rmtree(self.files, ignore_errors=True)
            self.files = None


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "--serve":
    _serve([m for m in sys.argv[2].split(",") if m])
