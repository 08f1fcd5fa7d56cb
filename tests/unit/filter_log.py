"""A filter that logs its state after every step's compass update: the batched engine against filterpy."""

from __future__ import annotations

import numpy as np

from gateway.evaluation import monte_carlo as mc
from gateway.nav.batched import BatchedNavFilter
from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray


class Logged:
    """Records the filter's float64 state at the end of every step (after the compass)."""

    def __init__(self) -> None:
        self.states: list[FloatArray] = []

    def wrap(self, base: type[mc.FilterpyRuns] | type[BatchedNavFilter]) -> mc.FilterFactory:
        log = self.states

        class Logged(base):  # type: ignore[valid-type, misc]
            def update_compass(self, heading: FloatArray, mask: FloatArray | None = None) -> object:
                out = super().update_compass(heading, mask)
                log.append(np.array(self.x))
                return out

        def factory(x0: FloatArray, p0: FloatArray, params: FilterParams) -> mc.RunsFilter:
            return Logged(x0, p0, params)  # type: ignore[no-any-return]

        return factory
