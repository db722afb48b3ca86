"""Command-line argument types and output checks, shared by every ``jaxuvms`` command.

Every number an option takes goes through :func:`number`: it must parse, be finite, and lie in
the stated range, else argparse prints one line naming the option, the allowed range and what
was given, and exits with status 2. Output folders are checked with :func:`writable_folder`
before any work starts, so a run never computes for minutes and then fails to save; the arrays
a run will keep are sized from its options and held to :func:`memory_limit` with
:func:`check_memory`, so a run that cannot fit is refused at once instead of failing later.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path


class UsageError(ValueError):
    """A bad option value found after parsing; ``jaxuvms`` prints it and exits with status 2."""


def _show(value) -> str:
    """``value`` written exactly and short: ``%g`` where that is exact, else in full (a very
    long integer by its first digits and its length)."""
    if isinstance(value, int):
        digits = str(value)
        return digits if len(digits) <= 20 else f"{digits[:12]}... ({len(digits)} digits)"
    short = f"{value:g}"
    return short if not math.isfinite(value) or float(short) == value else repr(value)


def _bound_text(low, high, low_open, high_open, unit) -> str:
    if low is not None and high is not None:
        text = (f"in {'(' if low_open else '['}{_show(low)}, {_show(high)}"
                f"{')' if high_open else ']'}")
    elif low is not None:
        text = f"{'>' if low_open else '>='} {_show(low)}"
    elif high is not None:
        text = f"{'<' if high_open else '<='} {_show(high)}"
    else:
        text = "finite"
    return f"{text} {unit}".rstrip()


def check_number(value, low=None, high=None, *, low_open=False, high_open=False,
                 integer=False, unit="") -> str | None:
    """Why ``value`` is out of range (the allowed range stated), or None when it is fine."""
    kind = "an integer" if integer else "a number"
    allowed = _bound_text(low, high, low_open, high_open, unit)
    if not isinstance(value, int) and not math.isfinite(value):  # an int is always finite
        return f"must be {kind} {allowed}, got {value}"
    if low is not None and (value <= low if low_open else value < low):
        return f"must be {allowed}, got {_show(value)}"
    if high is not None and (value >= high if high_open else value > high):
        return f"must be {allowed}, got {_show(value)}"
    return None


def number(low=None, high=None, *, low_open=False, high_open=False, integer=False, unit=""):
    """An argparse ``type=``: a finite number (an integer if ``integer``) in the given range.

    ``number(0, 3600, low_open=True, unit="s")`` accepts (0, 3600] seconds and rejects ``inf``,
    ``nan``, ``abc`` and ``-1`` with a message that states that range.
    """
    kind = "an integer" if integer else "a number"
    allowed = _bound_text(low, high, low_open, high_open, unit)

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {kind} {allowed}, got {text!r}") from None
        why = check_number(value, low, high, low_open=low_open, high_open=high_open,
                           integer=integer, unit=unit)
        if why is not None:
            raise argparse.ArgumentTypeError(why)
        return value

    parse.__name__ = "integer" if integer else "number"  # argparse names the type in errors
    return parse


def writable_folder(path, option: str = "--out") -> Path:
    """Create ``path`` (and parents) and prove a file can be written there, or raise UsageError.

    Called before any computation: an unwritable, non-directory or read-only output is refused
    at once, naming the option and the path, instead of after the work is done.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option}: {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-check-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{option}: cannot write to {path} ({exc.strerror or exc})") from None
    return path


MEMORY_FRACTION = 0.5  # of the machine's physical memory a run's stored arrays may take
FALLBACK_MEMORY = 8 * 2**30  # bytes assumed where the platform does not report its memory


def memory_limit() -> int:
    """Bytes a run's stored arrays may take: ``MEMORY_FRACTION`` of this machine's physical
    memory (``os.sysconf``), or of ``FALLBACK_MEMORY`` where the platform does not report it."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        total = FALLBACK_MEMORY
    return int(total * MEMORY_FRACTION)


def check_memory(nbytes: float, what: str) -> None:
    """Raise UsageError when ``nbytes`` (an estimate made from the options before any work) is
    more than :func:`memory_limit`; ``what`` names the options, e.g. ``"--members 1e6
    --duration 60"``, and the message states both sizes."""
    limit = memory_limit()
    if nbytes > limit:
        raise UsageError(f"{what} needs ~{nbytes / 2**30:.3g} GiB of memory, more than the "
                         f"{limit / 2**30:.3g} GiB allowed ({MEMORY_FRACTION:.0%} of this "
                         f"machine's memory)")
