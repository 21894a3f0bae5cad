"""Progress reporting through a callback: ``progress(fraction, message)``.

The library never prints. Callers pass a callable; the CLI draws a bar, the
QGIS plugin feeds ``QgsProcessingFeedback`` and raises
:class:`~lsgis.errors.CancelledError` from it to stop a run.
"""

from __future__ import annotations

from typing import Callable, Optional

ProgressCallback = Optional[Callable[[float, str], None]]


class Stages:
    """Split one 0..1 progress range into weighted stages.

    Examples
    --------
    >>> seen = []
    >>> stages = Stages(lambda f, m: seen.append((round(f, 2), m)), {"warp": 3, "cog": 1})
    >>> stages.report("warp", 0.5)
    >>> stages.report("cog", 1.0)
    >>> seen
    [(0.38, 'warp'), (1.0, 'cog')]
    """

    def __init__(self, callback: ProgressCallback, weights: dict):
        self.callback = callback
        total = float(sum(weights.values()))
        self.start, self.span, acc = {}, {}, 0.0
        for name, weight in weights.items():
            self.start[name], self.span[name] = acc / total, weight / total
            acc += weight

    def report(self, stage: str, fraction: float, message: str | None = None):
        """Report ``fraction`` (0..1) of ``stage`` done."""
        if self.callback is not None:
            fraction = min(max(fraction, 0.0), 1.0)
            self.callback(self.start[stage] + self.span[stage] * fraction, message or stage)

    def stage(self, name: str) -> Callable[[float, str], None]:
        """A callback for one stage, for passing to a sub-step."""
        return lambda fraction, message=None: self.report(name, fraction, message or name)
