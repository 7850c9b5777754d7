"""Method registry: name -> Method class, filled by importing every module of compare.methods."""
from __future__ import annotations

import importlib
import pkgutil

from .method import Method

_REGISTRY: dict[str, type] = {}
_LOADED = False


class UnknownMethodError(ValueError):
    """Raised for a method name that is not registered; the message lists the known names."""


def register_method(cls):
    """Add a Method subclass to the registry under ``cls.name`` (a class decorator: returns the class).

    The name must be lower case without commas and not taken by another class; ValueError otherwise. Every
    module of compare/methods registers its classes on import; a class registered from anywhere else is
    available to :func:`create_method` and ``compare.harness.run_comparison`` in the same process.
    """
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise ValueError(f"register_method takes a compare.Method subclass, got {cls!r}")
    name = getattr(cls, "name", "")
    if not isinstance(name, str) or not name or name != name.strip().lower() or "," in name:
        raise ValueError(f"method class {cls.__name__} needs a lower-case name without commas, got {name!r}")
    if name in _REGISTRY and _REGISTRY[name] is not cls:
        raise ValueError(f"method name {name!r} is registered twice ({_REGISTRY[name].__name__}, {cls.__name__})")
    _REGISTRY[name] = cls
    return cls


register = register_method      # the decorator's short name, as the modules of compare/methods use it


def _load_all() -> None:
    """Import every module in compare/methods once (each registers its classes on import)."""
    global _LOADED
    if _LOADED:
        return
    from . import methods
    for info in sorted(pkgutil.iter_modules(methods.__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            importlib.import_module(f"{methods.__name__}.{info.name}")
    _LOADED = True


def available_methods() -> list[str]:
    """Names of all registered methods: physics methods first, then the others, each in registration order."""
    _load_all()
    return sorted(_REGISTRY, key=lambda n: getattr(_REGISTRY[n], "family", "") != "physics")


def method_class(name: str) -> type:
    """The Method class registered as ``name``; UnknownMethodError (a ValueError) lists the known names."""
    _load_all()
    if name not in _REGISTRY:
        raise UnknownMethodError(f"unknown method {name!r}; known methods: {', '.join(available_methods())}")
    return _REGISTRY[name]


def create_method(name: str, config=None):
    """A new instance of method ``name`` built with a RunConfig (default RunConfig())."""
    from .method import RunConfig
    return method_class(name)(config if config is not None else RunConfig())


def parse_method_list(text: str) -> list[str]:
    """'cosserat, pcc' -> ['cosserat', 'pcc'] (checked against the registry; duplicates removed; 'all' = every)."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("methods must be a non-empty comma-separated list of method names")
    names = []
    for part in text.split(","):
        part = part.strip().lower()
        if not part:
            continue
        if part == "all":
            names.extend(available_methods())
            continue
        method_class(part)
        names.append(part)
    out = list(dict.fromkeys(names))
    if not out:
        raise ValueError("methods must name at least one method")
    return out
