"""An output directory written all at once: files go to a staging directory inside it and are
moved in when every one is written.

Failures leave nothing behind: an `--out` that cannot be created or written (a read-only file
system, a full disk, a file in the way) ends the program with one line and exit code 2 after
removing the staging directory and every directory it created itself; so does SIGTERM (exit
code 143, 128 + the signal's number) or Ctrl-C (130) while the program runs.
"""

from __future__ import annotations

import shutil
import signal
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from vmpc_ros.tools.cli import fail


class _Terminated(BaseException):
    """SIGTERM arrived: unwind (run every finally) and exit."""


def _raise_terminated(signum, frame) -> None:
    raise _Terminated()


def _missing_dirs(out: Path) -> list[Path]:
    """`out` and those of its parents that do not exist yet, outermost first."""
    missing = []
    p = out.absolute()
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    return missing[::-1]


def _remove_created(created: list[Path]) -> None:
    for d in reversed(created):
        try:
            d.rmdir()          # only if empty: never a file the program did not write
        except OSError:
            break


@contextmanager
def staged_output(prog: str, out: Path) -> Iterator[Path]:
    """Yield a staging directory inside `out`; on a clean exit move its files into `out`."""
    created = _missing_dirs(out)
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    staging, done = None, False
    try:
        try:
            out.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(prefix=f".{prog}-", dir=out))
        except OSError as exc:
            fail(prog, f"--out {out}: cannot create it ({exc.strerror or exc})")
        try:
            yield staging
            for f in sorted(staging.iterdir()):
                f.replace(out / f.name)
            done = True
        except OSError as exc:
            fail(prog, f"cannot write {exc.filename or out}: {exc.strerror or exc} "
                       f"(nothing written to {out})")
        except _Terminated:
            raise SystemExit(128 + signal.SIGTERM) from None
        except KeyboardInterrupt:
            raise SystemExit(128 + signal.SIGINT) from None
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        if not done:
            _remove_created(created)
        signal.signal(signal.SIGTERM, previous)
