"""Signals held while a chunk of steps and its reports run (the run loop's guard)."""

from __future__ import annotations


class deferred_interrupts:
    """Hold SIGINT/SIGTERM while a chunk runs, so that an interruption (Ctrl-C) always
    leaves a whole step; the signal is delivered (previous handler) when the chunk ends."""

    _signals = ("SIGINT", "SIGTERM")

    def __enter__(self):
        import signal
        import threading

        self._pending = []
        self._old = {}
        if threading.current_thread() is not threading.main_thread():
            return self
        for name in self._signals:
            sig = getattr(signal, name)
            self._old[sig] = signal.signal(sig, lambda s, f: self._pending.append((s, f)))
        return self

    def __exit__(self, *exc):
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)
        for sig, frame in self._pending:
            old = self._old[sig]
            if callable(old):
                old(sig, frame)
            elif old == signal.SIG_DFL and sig == signal.SIGINT:
                raise KeyboardInterrupt
            elif old == signal.SIG_DFL:
                signal.raise_signal(sig)
        return False
