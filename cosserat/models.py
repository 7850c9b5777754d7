"""The rod models by name: ``build_model(name, robot, **discretisation)`` -> an immutable model object.

A model is a :class:`~cosserat.robot.TendonRobot` and a discretisation: ``"cosserat"`` (the Cosserat rod by
shooting, ``n_steps`` RK4 steps), ``"pcc"`` (piecewise constant curvature, ``n_segments`` arcs) and
``"prbm"`` (pseudo-rigid-body chain, ``n_joints`` joints, ``torsion``, ``routing_gap``). Every model

* solves forward statics: ``model.solve(tensions, tip_force, tip_moment, *, warm_start, tol, max_iterations)``
  -> :class:`~cosserat.solution.Shape` (what ``cosserat.solve_forward(model, ...)`` calls);
* estimates the tip force: ``model.estimate(tensions, points, *, warm_start, **options)``
  -> :class:`~cosserat.solution.ForceEstimate` (what ``cosserat.estimate_tip_force(model, ...)`` calls);
* is the estimator's model side (:class:`cosserat.estimation.ModelSide`: ``rest``, ``evaluate``,
  ``linearise``, ``equilibrium``, ``shape``), so any code written for a side takes it.

A model never changes after construction (its attributes cannot be set, equal models compare and hash
equal); what changes from solve to solve — tensions, loads, observed points, warm starts — is passed to
each call. :func:`register_model` adds a model class of one's own under a new name.
"""
from __future__ import annotations

import numpy as np

from .robot import TendonRobot
from .solution import Shape
from .validation import as_points, as_tensions

MODEL_NAMES = ("cosserat", "pcc", "prbm")
BASE_TOLERANCE_FRACTION = 0.2   # the first observed point must lie within 0.2 L of the base

# name -> (module, class name) of the built-in models (imported on first use), or a registered class
_REGISTRY: dict = {"cosserat": ("cosserat.forward", "CosseratModel"), "pcc": ("cosserat.pcc", "PCCModel"),
                   "prbm": ("cosserat.prbm", "PRBModel")}


class RodModel:
    """Base class of a rod model: a TendonRobot and its discretisation, immutable after construction.

    A subclass sets ``name`` and ``options`` (the names of its discretisation arguments, stored as
    attributes of the same names), validates them in ``__init__`` and ends it with ``self._freeze()``; it
    implements :meth:`solve` and the model side (``s_nodes``, ``n_internal``, ``rest``, ``evaluate``,
    ``linearise``, ``equilibrium``, ``shape``, optionally ``internal_from_shape``).
    """

    name = ""
    options: tuple = ()

    def __init__(self, robot: TendonRobot):
        if not isinstance(robot, TendonRobot):
            raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
        self.robot = robot

    def _freeze(self) -> None:
        object.__setattr__(self, "_frozen", True)

    def __setattr__(self, key, value):
        if getattr(self, "_frozen", False):
            raise AttributeError(f"a {type(self).__name__} is immutable (cannot set {key!r}): build another model "
                                 f"with cosserat.build_model")
        object.__setattr__(self, key, value)

    @property
    def discretisation(self) -> dict:
        """The discretisation options {name: value} this model was built with."""
        return {k: getattr(self, k) for k in self.options}

    def _key(self) -> tuple:
        return (type(self), self.robot, tuple(self.discretisation.items()))

    def __eq__(self, other) -> bool:
        return isinstance(other, RodModel) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        opts = "".join(f", {k}={v!r}" for k, v in self.discretisation.items())
        return f"build_model({self.name!r}, {self.robot!r}{opts})"

    # --- forward statics ------------------------------------------------------------------------------
    def solve(self, tensions, tip_force=(0.0, 0.0, 0.0), tip_moment=None, *, warm_start=None, tol=None,
              max_iterations: int = 60) -> Shape:
        """Equilibrium Shape under tensions (n,) N, tip force (3,) N and tip moment (3,) N m in B."""
        raise NotImplementedError(f"{type(self).__name__} does not implement solve")

    # --- tip-force estimation -------------------------------------------------------------------------
    def estimate(self, tensions, points, *, warm_start=None, **options):
        """Tip force (3,) N in B (a ForceEstimate) matching ordered points (M, 3) m under tensions (n,) N.

        ``warm_start`` takes the previous frame's estimate or Shape of this model; ``options`` are those of
        :func:`cosserat.estimation.estimate` (noise model, priors, plate, contact probability, ...).
        """
        from .estimation import estimate
        tau, pts = self.checked_inputs(tensions, points, warm_start)
        return estimate(self, tau, pts, warm_start=self.estimate_warm_start(warm_start, tau), **options)

    def checked_inputs(self, tensions, points, warm_start):
        """The validated (tensions (n,) N, points (M, 3) m) of an estimate; ValueError naming bad tensions,
        points or warm start."""
        tau = as_tensions(tensions, self.robot.n_tendons)
        pts = as_points(points, BASE_TOLERANCE_FRACTION * self.robot.length)
        if not isinstance(warm_start, np.ndarray):
            check_warm_start(warm_start, self.name)
        return tau, pts

    def estimate_warm_start(self, warm_start, tensions):
        """What the estimator starts from for a validated warm start (the warm start itself by default)."""
        return warm_start

    def internal_from_shape(self, shape: Shape):
        """The internal unknowns of a previous Shape of this model and discretisation (None: not one)."""
        return None


def read_only(a) -> np.ndarray:
    """A read-only view of array ``a`` (what a model exposes of its arrays)."""
    view = np.asarray(a).view()
    view.flags.writeable = False
    return view


def check_warm_start(warm_start, model: str) -> None:
    """Raise ValueError unless warm_start is None or a ForceEstimate / Shape of ``model``."""
    if warm_start is None:
        return
    shape = getattr(warm_start, "shape", warm_start)
    if not isinstance(shape, Shape) or shape.model != model:
        raise ValueError(f"warm_start must be a previous {model} ForceEstimate or Shape, got "
                         f"{type(warm_start).__name__}")


def model_class(name: str) -> type:
    """The RodModel class registered as ``name``; ValueError naming the known names otherwise."""
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"model must be one of {tuple(_REGISTRY)}, got {name!r}")
    entry = _REGISTRY[name]
    if isinstance(entry, tuple):
        import importlib
        entry = getattr(importlib.import_module(entry[0]), entry[1])
    return entry


def build_model(name: str, robot: TendonRobot, **discretisation) -> RodModel:
    """The rod model ``name`` ("cosserat" | "pcc" | "prbm" | a registered name) of ``robot`` with its
    discretisation options (cosserat: n_steps; pcc: n_segments; prbm: n_joints, torsion, routing_gap).

    Example
    -------
    >>> model = build_model("pcc", TendonRobot(), n_segments=4)
    >>> shape = model.solve([1.0, 0.0, 0.0, 0.0])
    >>> shape.model, bool(shape.converged and shape.tip_position[0] > 0)
    ('pcc', True)
    """
    cls = model_class(name)
    unknown = sorted(set(discretisation) - set(cls.options))
    if unknown:
        raise ValueError(f"the {name} model has no option {', '.join(unknown)}; its options are "
                         f"{', '.join(cls.options) or 'none'}")
    return cls(robot, **discretisation)


def register_model(cls: type) -> type:
    """Add a RodModel subclass to the registry under ``cls.name`` (usable as a class decorator; returns it)."""
    if not (isinstance(cls, type) and issubclass(cls, RodModel)):
        raise ValueError(f"register_model takes a RodModel subclass, got {cls!r}")
    name = cls.name
    if not isinstance(name, str) or not name or name != name.strip().lower():
        raise ValueError(f"model class {cls.__name__} needs a lower-case name, got {name!r}")
    if name in _REGISTRY and model_class(name) is not cls:
        raise ValueError(f"model name {name!r} is already registered")
    _REGISTRY[name] = cls
    return cls


def available_models() -> tuple:
    """The names build_model takes: the built-in models first, then the registered ones."""
    return tuple(_REGISTRY)


def as_model(model, name: str | None = None, **discretisation) -> RodModel:
    """``model`` itself if it is a RodModel (of kind ``name`` when given, with no discretisation option
    given), else the model ``name`` (default "cosserat") of the TendonRobot ``model`` with the options that
    are not None; ValueError otherwise."""
    given = {k: v for k, v in discretisation.items() if v is not None}
    if isinstance(model, RodModel):
        if name is not None and model.name != name:
            raise ValueError(f"expected a TendonRobot or a {name} model, got the {model.name} model (pass it to "
                             f"cosserat.solve_forward / cosserat.estimate_tip_force, which take any model)")
        if given:
            raise ValueError(f"{', '.join(given)} belong(s) to the model: build_model({model.name!r}, robot, "
                             f"{', '.join(f'{k}=...' for k in given)}) instead of passing them with a model")
        return model
    if not isinstance(model, TendonRobot):
        raise ValueError(f"model must be a robot (TendonRobot) or a model of cosserat.build_model, got "
                         f"{type(model).__name__}")
    return build_model(name or "cosserat", model, **given)


def estimator_of(name: str):
    """The tip-force estimator of a model name: ``f(robot, tensions, points, *, warm_start=None, **options)``
    -> ForceEstimate of :func:`cosserat.estimate_tip_force` with ``build_model(name, robot)``."""
    model_class(name)

    def estimate_tip_force(robot, tensions, points, *, warm_start=None, **options):
        return as_model(robot, name).estimate(tensions, points, warm_start=warm_start, **options)

    estimate_tip_force.__qualname__ = f"estimator_of({name!r})"
    return estimate_tip_force


def model_side(model, robot=None) -> RodModel:
    """The model ``model`` itself (a RodModel or any estimator side, which has ``equilibrium``), or
    ``build_model(model, robot)`` for a model name."""
    if hasattr(model, "equilibrium"):
        return model
    model_class(model)
    if not isinstance(robot, TendonRobot):
        raise ValueError(f"robot must be a TendonRobot when model is a name, got {type(robot).__name__}")
    return build_model(model, robot)
