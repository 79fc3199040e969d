"""DIR/batch.lock: one batch at a time writes to an output folder."""
from __future__ import annotations

import json
import os
import socket
import sys
import time
import uuid
from pathlib import Path

from .. import __version__
from ..cache import read_json
from ..errors import InputError
from .outputs import LOCK


class BatchLock:
    """DIR/batch.lock: one batch at a time writes to an output folder. The file (created whole, by
    a hard link of a written file, so it is never seen half-written) holds the pid and the host
    of the batch that owns it. A second batch is refused (InputError: exit status 2); a lock
    whose process is gone (same host, pid not running: a batch killed with SIGKILL) is taken
    over with a warning. A lock from another host is never guessed about: the message says how
    to remove it."""

    def __init__(self, out: Path, run_id: str):
        self.path, self.run_id = Path(out) / LOCK, run_id
        self.held = False

    def _mine(self) -> dict:
        return {"pid": os.getpid(), "host": socket.gethostname(), "run_id": self.run_id,
                "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "egoloc_version": __version__}

    def acquire(self) -> None:
        tmp = self.path.with_name(f".{LOCK}.{uuid.uuid4().hex[:12]}.tmp")
        tmp.write_text(json.dumps(self._mine()) + "\n", encoding="utf-8")
        try:
            for _ in range(20):
                try:
                    os.link(tmp, self.path)
                    self.held = True
                    return
                except FileExistsError:
                    pass
                except OSError:          # a file system without hard links: exclusive create
                    try:
                        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
                    except FileExistsError:
                        pass
                    else:
                        with os.fdopen(fd, "w", encoding="utf-8") as f:
                            f.write(tmp.read_text(encoding="utf-8"))
                        self.held = True
                        return
                self._take_over_if_stale()
            raise InputError(f"{self.path}: cannot take the batch lock (it keeps changing)")
        finally:
            tmp.unlink(missing_ok=True)

    def _holder(self) -> dict | None:
        try:
            d = read_json(self.path)
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}
        return d if isinstance(d, dict) else {}

    def _take_over_if_stale(self) -> None:
        holder = self._holder()
        if holder is None:               # released meanwhile: try again
            return
        pid, host = holder.get("pid"), holder.get("host")
        if not isinstance(pid, int) or isinstance(pid, bool):
            why = "it names no process"
        elif host != socket.gethostname():
            raise InputError(f"{self.path.parent}: another batch (pid {pid} on host {host}) is writing to this "
                             f"folder; wait for it, use another --out, or delete {self.path} if no batch runs there")
        elif _alive(pid):
            raise InputError(f"{self.path.parent}: another batch (pid {pid}, started {holder.get('started', '?')}) "
                             "is writing to this folder; wait for it to end or use another --out")
        else:
            why = f"pid {pid} on host {host} is no longer running"
        aside = self.path.with_name(f".{LOCK}.{uuid.uuid4().hex[:12]}.stale")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return
        try:
            moved = read_json(aside)
        except (OSError, ValueError):
            moved = {}
        if moved != holder and moved:    # a live batch's lock, taken in between: put it back
            try:
                os.link(aside, self.path)
            except OSError:
                pass
            aside.unlink(missing_ok=True)
            return
        aside.unlink(missing_ok=True)
        print(f"egoloc: warning: {self.path}: taking over a stale batch lock ({why})", file=sys.stderr, flush=True)

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        holder = self._holder()
        if holder and holder.get("run_id") == self.run_id and holder.get("pid") == os.getpid():
            self.path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:          # another user's process: running
        return True
    except OSError:
        return True
    if sys.platform.startswith("linux"):   # a zombie (dead, not yet reaped) is not running
        try:
            with open(f"/proc/{pid}/stat", "rb") as f:
                return f.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
        except (OSError, IndexError):
            pass
    return True
