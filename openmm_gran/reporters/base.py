"""The reporter contract of :mod:`openmm_gran.reporters`."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable

    from openmm_gran.engine.simulation import Simulation


class Reporter:
    """An output of a run. ``interval``: steps between reports, counted from the step
    ``anchor`` (default 0, the absolute step count); None: report after every chunk
    without shortening it. Subclasses define :meth:`report` and, when they hold a
    resource, :meth:`close`."""

    def __init__(self, interval: int | None = None, anchor: int = 0):
        if interval is not None and int(interval) < 1:
            raise ValueError(f"a reporter's interval must be >= 1 step, got {interval}")
        self.interval = None if interval is None else int(interval)
        self.anchor = int(anchor)

    def steps_to_next(self, step: int) -> int | None:
        """Steps from ``step`` to this reporter's next report (None: no step of its own)."""
        if self.interval is None:
            return None
        return self.interval - (step - self.anchor) % self.interval

    def is_due(self, step: int) -> bool:
        return self.interval is None or (step - self.anchor) % self.interval == 0

    def report(self, sim: Simulation) -> None:  # pragma: no cover - the contract
        raise NotImplementedError

    def close(self) -> None:
        """Release what the reporter holds (files, bars); called by its owner."""


class CallbackReporter(Reporter):
    """``callback(sim)`` every ``interval`` steps (``Simulation.run(every=, callback=)``)."""

    def __init__(self, interval: int, callback: Callable[..., object], anchor: int = 0):
        super().__init__(interval, anchor)
        self.callback = callback

    def report(self, sim: Simulation) -> None:
        self.callback(sim)
