"""Progress bars and log lines: the one place of the project that builds a progress bar."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING

from openmm_gran.reporters.base import Reporter

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable
    from typing import Any, TextIO

    from tqdm import tqdm

    from openmm_gran.engine.simulation import Simulation


def progress_bar(
    total: int | None = None,
    desc: str = "steps",
    unit: str = "step",
    initial: int = 0,
    file: TextIO | None = None,
    **options: Any,
) -> tqdm:
    """A tqdm bar with the project's settings (rate smoothed, redrawn at most twice a
    second). ``total`` None: no ETA (an equilibration has none); ``file`` default stderr."""
    from tqdm.auto import tqdm

    opts = dict(total=total, desc=desc, unit=unit, initial=initial, smoothing=0.1, mininterval=0.5)
    if file is not None:
        opts["file"] = file
    opts.update(options)
    return tqdm(**opts)


class ProgressReporter(Reporter):
    """A bar of the steps run, updated after every chunk. ``total`` steps (None: no ETA),
    ``initial`` steps already done (a resumed run); ``postfix(sim)`` optionally returns a
    short text shown beside the bar."""

    def __init__(
        self,
        total: int | None = None,
        desc: str = "steps",
        initial: int = 0,
        postfix: Callable[..., str] | None = None,
        file: TextIO | None = None,
        **options: Any,
    ):
        super().__init__(None)
        self.bar = progress_bar(total, desc=desc, initial=initial, file=file, **options)
        self.postfix = postfix
        self._last = None

    def report(self, sim: Simulation) -> None:
        step = sim.step_count
        if self._last is not None:
            self.bar.update(step - self._last)
        self._last = step
        if self.postfix is not None:
            self.bar.set_postfix_str(self.postfix(sim), refresh=False)

    def start(self, sim: Simulation) -> ProgressReporter:
        """Count steps from the current one (call before the run)."""
        self._last = sim.step_count
        return self

    def update(self, steps: int) -> None:
        self.bar.update(steps)

    def close(self) -> None:
        self.bar.close()


class LogReporter(Reporter):
    """One line of measures (step, time, P, Φ, coordination, kinetic energy) every
    ``interval`` steps or at most every ``seconds`` of wall time (whichever is given),
    to ``stream`` (default stderr): the non-interactive twin of the progress bar."""

    def __init__(
        self,
        interval: int | None = None,
        seconds: float | None = None,
        stream: TextIO | None = None,
        prefix: str = "",
    ):
        if interval is None and seconds is None:
            raise ValueError("LogReporter needs an interval (steps) or seconds")
        super().__init__(interval)
        self.seconds = seconds
        self.stream = stream
        self.prefix = prefix
        self._last = -float("inf")

    def report(self, sim: Simulation) -> None:
        now = time.monotonic()
        if self.seconds is not None and now - self._last < self.seconds:
            return
        self._last = now
        unit = "N/m" if sim.dimension == 2 else "Pa"
        n = len(sim.static.radius)
        z = 2.0 * len(sim.contacts()) / n
        print(
            f"{self.prefix}step {sim.step_count}  t={sim.time:.6g} s  "
            f"P={sim.pressure():.6g} {unit}  Φ={sim.state_solid_fraction():.5f}  "
            f"z={z:.4f}  Ek={sim.kinetic_energy():.4g} J",
            file=self.stream or sys.stderr,
        )
