"""The dance as a child process: start it, watch its progress, end it, say why it failed.

Part of the Blender add-on (see ``__init__.py``); plain Python, no ``bpy``, so that it can
be tried outside Blender. The child is ``PYTHON -u -m dancejax.apps.blender dance ...``, run
with the interpreter from the add-on's preferences, in a folder of its own (its output
goes to files there, never to a pipe that could fill up). On POSIX it leads a process
group of its own, so that ending it ends whatever it started too.
"""

import os
import signal
import subprocess
import time

PROGRESS = "progress"  # dancejax.apps.blender's progress lines: "progress 0.35 dancing salsa"
_WHERE = "Edit > Preferences > Add-ons > dancejax: Dance"


class JobError(Exception):
    """The child could not start, or failed: one line a person understands."""


class Job:
    """A running (or finished) child: ``folder`` holds ``out.txt`` and ``err.txt``."""

    def __init__(self, proc, folder, python):
        self.proc = proc
        self.folder = folder
        self.python = python
        self.out_path = os.path.join(folder, "out.txt")
        self.err_path = os.path.join(folder, "err.txt")
        self.stopped_in = None  # seconds stop() took to end it (None: not stopped)

    def poll(self):
        """The exit code, or None while it runs."""
        return self.proc.poll()

    def wait(self):
        return self.proc.wait()

    def progress(self):
        """``(fraction, text)`` of the child's last progress line (0 and "starting dancejax"
        before the first)."""
        fraction, text = 0.02, "starting dancejax"
        for line in _read(self.out_path).splitlines():
            parts = line.split(" ", 2)
            if len(parts) >= 2 and parts[0] == PROGRESS:
                try:
                    fraction = min(max(float(parts[1]), 0.0), 1.0)
                except ValueError:
                    continue
                text = parts[2] if len(parts) > 2 else ""
        return fraction, text

    def log(self):
        """The child's other output lines (``heard: ...``, ``wrote ...``)."""
        return [line for line in _read(self.out_path).splitlines()
                if line.strip() and not line.startswith(PROGRESS + " ")]

    def stop(self, grace=3.0):
        """End the child (and its group): SIGTERM, then SIGKILL after ``grace`` seconds.
        ``stopped_in`` says how long that took."""
        if self.proc.poll() is not None:
            return
        began = time.monotonic()
        try:
            if os.name == "posix":
                os.killpg(self.proc.pid, signal.SIGTERM)
            else:
                self.proc.terminate()
            self.proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            if os.name == "posix":
                os.killpg(self.proc.pid, signal.SIGKILL)
            else:
                self.proc.kill()
            self.proc.wait()
        except ProcessLookupError:
            self.proc.wait()
        self.stopped_in = time.monotonic() - began

    def failure(self):
        """None after a clean exit, else one line: the child's own ``error:`` line where it
        wrote one (a song that does not open, a rig without legs), else what broke the
        interpreter (dancejax not installed there, a crash)."""
        code = self.proc.poll()
        if code == 0:
            return None
        lines = [line.strip() for line in _read(self.err_path).splitlines() if line.strip()]
        errors = [line for line in lines if line.startswith("error: ")]
        if errors:
            return errors[-1][len("error: "):]
        if code is not None and code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            return f"the dancejax Python {self.python} was ended by {name}"
        last = lines[-1] if lines else f"exit code {code}"
        return (f"the dancejax Python {self.python} failed: {last[:300]} (is dancejax "
                f"installed there? {_WHERE})")


def _read(path):
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except OSError:
        return ""


def child_env(pythonpath=""):
    """The child's environment: Blender's, without a PYTHONHOME (which would point another
    interpreter at Blender's library), with ``pythonpath`` first on PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONHOME"}
    if pythonpath:
        rest = env.get("PYTHONPATH", "")
        env["PYTHONPATH"] = pythonpath + (os.pathsep + rest if rest else "")
    return env


def start(python, args, folder, pythonpath=""):
    """Start ``python -u -m dancejax.apps.blender *args`` in ``folder``; JobError (one line)
    when there is no such interpreter or it cannot be run."""
    if not python:
        raise JobError(f"no dancejax Python is set ({_WHERE})")
    if not os.path.isfile(python):
        raise JobError(f"the dancejax Python {python} does not exist ({_WHERE})")
    out = open(os.path.join(folder, "out.txt"), "wb")
    err = open(os.path.join(folder, "err.txt"), "wb")
    try:
        proc = subprocess.Popen([python, "-u", "-m", "dancejax", "blender", *args],
                                stdin=subprocess.DEVNULL, stdout=out, stderr=err, cwd=folder,
                                env=child_env(pythonpath),
                                start_new_session=(os.name == "posix"))
    except OSError as e:
        raise JobError(f"cannot run the dancejax Python {python}: "
                       f"{e.strerror or e} ({_WHERE})") from None
    finally:
        out.close()
        err.close()
    return Job(proc, folder, python)
