"""The calibrated pipeline of a dataset for the benchmarks: a softforce.Sensor, calibrated as compare.run does."""
from __future__ import annotations

import softforce


def calibrated(ds, quick: bool = False, model: str = "cosserat", frames: dict | None = None) -> softforce.Sensor:
    """Dataset -> its Sensor for ``model``, calibrated on the training split seen through compare.run's default
    views (``frames`` {"free", "contact", "check"} counts instead of the mode's)."""
    return softforce.calibrate(ds, model=model, quick=quick, frames=frames)
