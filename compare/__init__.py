"""compare: run every force-estimation method on the same test split and write what a paper needs.

    python -m compare.run --methods cosserat,pcc,tmcalexpwmnet [--data DIR] [--quick] [--out DIR]

Library entry points: ``compare.available_methods()``, ``compare.create_method(name, config)``,
``compare.register_method`` (decorator for a new method class, see docs/adding_a_method.md),
``compare.force_metrics`` and ``compare.metrics_from_predictions``.
"""
import os

# The physics inverses solve many small dense systems; on a shared 2-core machine a multi-threaded BLAS
# makes them orders of magnitude slower (docs/prbm.md). Only takes effect if NumPy is not yet imported;
# set OPENBLAS_NUM_THREADS yourself to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .method import InputTypes, Method, Prediction, RunConfig
from .metrics import force_metrics, metrics_from_predictions
from .registry import UnknownMethodError, available_methods, create_method, register_method

__all__ = ["Method", "Prediction", "RunConfig", "InputTypes", "register_method", "available_methods",
           "create_method", "UnknownMethodError", "force_metrics", "metrics_from_predictions"]
