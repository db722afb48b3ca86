"""One progress mechanism for every long phase of a study, compilation included.

A study opens a ``Phase`` for each long thing it does: ``phase(label, total, unit)`` for a
countable one (a sweep's chunks, a tuning run's iterations, the stages of ``reproduce``), with
its rate and ETA, ``compiling(label)`` around an XLA compilation and ``busy(label, doing,
done)`` around any other single long call (their length is not known ahead: the elapsed time
is shown). How it is shown is the *mode*:

- ``bar``: a tqdm bar on stderr, with ETA (tqdm is the ``progress`` extra:
  ``pip install jaxuvms[progress]``); a compilation's bar counts its seconds;
- ``log``: plain lines on stderr, one per update (``sweep DL: 3/8 chunks, 41 s, ETA 55 s,
  ...``), for files, CI logs and cluster jobs;
- ``off``: nothing.

The mode is ``set_mode(...)`` (the CLI's ``--progress``), else the ``JAXUVMS_PROGRESS``
environment variable, else ``auto``: ``bar`` when tqdm is installed and stderr is a terminal,
``log`` otherwise. Studies never print progress themselves; one-off lines go through ``note``,
which keeps a bar on screen intact.
"""

from __future__ import annotations

import os
import sys
import threading
import time

MODES = ("auto", "bar", "log", "off")
ENV = "JAXUVMS_PROGRESS"
TICK_S = 0.5  # how often a compilation's bar redraws its elapsed time

_mode: str | None = None


def set_mode(mode: str | None) -> None:
    """Choose the mode for this process (one of ``MODES``; None: back to the environment)."""
    if mode is not None and mode not in MODES:
        raise ValueError(f"progress: must be one of {', '.join(MODES)}, got {mode!r}")
    global _mode
    _mode = mode


def _tqdm():
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm


def resolved_mode(stream=None) -> str:
    """The mode in force: ``bar``, ``log`` or ``off`` (``auto`` and ``bar`` without tqdm resolve
    to ``log``)."""
    mode = _mode or os.environ.get(ENV) or "auto"
    if mode not in MODES:
        raise ValueError(f"{ENV}: must be one of {', '.join(MODES)}, got {mode!r}")
    stream = sys.stderr if stream is None else stream
    if mode == "auto":
        mode = "bar" if hasattr(stream, "isatty") and stream.isatty() else "log"
    if mode == "bar" and _tqdm() is None:
        mode = "log"
    return mode


def _seconds(s: float) -> str:
    return f"{s:.0f} s" if s < 3600 else f"{s / 3600:.1f} h"


class Phase:
    """One long phase: ``total`` steps of ``unit`` (None: not known ahead, e.g. a compilation),
    ``initial`` of them already done (a resumed run). Use it as a context manager; call
    ``update(n, info)`` after each step (``info``: a short status, e.g. the current loss).

    ``busy``: ``(doing, done)`` for one long call of unknown length (a compilation:
    ``("compiling", "compiled in")``), shown with its elapsed time, then its seconds.
    ``enabled`` False (a study's ``log=False``) shows nothing, whatever the mode.
    """

    def __init__(self, label: str, total: int | None = None, unit: str = "steps",
                 initial: int = 0, enabled: bool = True, stream=None,
                 busy: tuple[str, str] | None = None):
        self.label, self.total, self.unit = label, total, unit
        self.done = self.initial = initial
        self.stream = sys.stderr if stream is None else stream
        self.mode = resolved_mode(self.stream) if enabled else "off"
        self.busy = busy
        self.start = time.perf_counter()
        self._bar = self._ticker = None
        self._stop = threading.Event()
        self._closed = False
        if self.mode == "bar":
            self._open_bar()
        elif self.mode == "log" and busy:
            self._line(f"{label}: {busy[0]}")
        elif self.mode == "log" and initial:
            of = "" if total is None else f"/{total}"
            self._line(f"{label}: {initial}{of} {unit} done before (resumed)")

    def _open_bar(self):
        tqdm = _tqdm()
        if self.busy:
            self._bar = tqdm(desc=f"{self.label}: {self.busy[0]}", file=self.stream,
                             bar_format="{desc} {elapsed}", leave=True)
            self._ticker = threading.Thread(target=self._tick, daemon=True)
            self._ticker.start()
        else:
            self._bar = tqdm(desc=self.label, total=self.total, initial=self.initial,
                             unit=f" {self.unit}", file=self.stream, dynamic_ncols=True,
                             leave=True)

    def _tick(self):
        while not self._stop.wait(TICK_S):
            self._bar.refresh()

    def _line(self, text: str):
        print(text, file=self.stream, flush=True)

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def eta(self) -> float | None:
        """Seconds left at this phase's average rate so far (None: no total or no step yet)."""
        ran = self.done - self.initial
        if self.total is None or ran <= 0:
            return None
        return self.elapsed / ran * (self.total - self.done)

    def rebase(self):
        """Measure the rate (and so the ETA) from now on: after steps that are not like the
        rest (a sweep's first chunk, run alone before the others run together)."""
        self.start, self.initial = time.perf_counter(), self.done

    def update(self, n: int = 1, info: str = ""):
        """``n`` more steps done; ``info`` a short status shown beside the count."""
        self.done += n
        if self.mode == "bar":
            if info:
                self._bar.set_postfix_str(info, refresh=False)
            self._bar.update(n)
        elif self.mode == "log":
            count = f"{self.done}" if self.total is None else f"{self.done}/{self.total}"
            eta = self.eta()
            text = f"{self.label}: {count} {self.unit}, {_seconds(self.elapsed)}"
            if eta is not None:
                text += f", ETA {_seconds(eta)}"
            self._line(text + (f", {info}" if info else ""))

    def close(self, info: str = ""):
        """End the phase (a busy one reports its seconds); once, later calls do nothing."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        if self.mode == "bar":
            if self.busy:
                self._bar.set_description_str(f"{self.label}: {self.busy[1]}", refresh=False)
            if info:
                self._bar.set_postfix_str(info, refresh=False)
            self._bar.close()
        elif self.mode == "log" and self.busy:
            self._line(f"{self.label}: {self.busy[1]} {self.elapsed:.1f} s"
                       + (f", {info}" if info else ""))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def phase(label: str, total: int | None = None, unit: str = "steps", initial: int = 0,
          enabled: bool = True) -> Phase:
    """A countable phase (see ``Phase``)."""
    return Phase(label, total, unit, initial=initial, enabled=enabled)


def busy(label: str, doing: str, done: str, enabled: bool = True) -> Phase:
    """One long call of unknown length: ``label: doing`` with its elapsed time while it runs,
    ``label: done <seconds> s`` when it ends."""
    return Phase(label, enabled=enabled, busy=(doing, done))


def compiling(label: str, enabled: bool = True) -> Phase:
    """A compilation: its elapsed time while it runs, its seconds when it ends."""
    return busy(label, "compiling", "compiled in", enabled)


def note(text: str, enabled: bool = True, stream=None) -> None:
    """A one-off line (a measured cost, a resumed state) that leaves any open bar intact."""
    stream = sys.stderr if stream is None else stream
    mode = resolved_mode(stream) if enabled else "off"
    if mode == "bar":
        _tqdm().write(text, file=stream)
    elif mode == "log":
        print(text, file=stream, flush=True)
