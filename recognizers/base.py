"""The recognizer interface every method implements, and the registry of method names.

Methods come from the built-in modules (``_PROVIDERS``) and from installed packages that
declare an entry point in the group ``handdb.recognizers`` (``docs/recognizers.md``).
A method is named on the command line with its options, ``name:key=value:key=value``
(``parse_method_spec``).

A recognizer is fitted on a database (``dbtools.database.Database``) and then
predicts, for each query sample, a label (classification) and/or a pose
(regression).  A frame the method cannot handle (no hand, boundary too short,
too few keypoints, ...) gives a ``Prediction`` with ``error`` set: the harness
counts those and the run goes on.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np


@dataclass
class Prediction:
    """One query's answer. ``error`` is a one-line reason when the frame failed."""

    label: str | None = None
    pose: np.ndarray | None = None  # (27,) pose of the answer, for regression
    neighbours: list = field(default_factory=list)  # database ids, best first
    distances: list = field(default_factory=list)  # matching dissimilarities
    error: str | None = None


def release_frames(sample) -> None:
    """Drop a database sample's cached frames (they are re-read on demand), so that a loop over
    many samples does not hold them all; plain attributes of other sample types are left alone."""
    from functools import cached_property

    for k in ("depth_m", "color", "mask"):
        if isinstance(getattr(type(sample), k, None), cached_property):
            sample.__dict__.pop(k, None)


class FrameError(Exception):
    """Raised inside a recognizer for one bad frame; turned into ``Prediction(error=...)``."""


class Recognizer(ABC):
    """Fit on a database, predict on samples."""

    #: the method name used on the command line and in results.json
    name: str = ""
    #: tasks this method supports: "classify", "regress"
    tasks: tuple[str, ...] = ("classify",)
    #: frames a sample must have for this method ("depth", "color"); the harness keeps only those
    requires: tuple[str, ...] = ("depth",)
    #: the options ``make_method`` built this recognizer with (recorded in results.json)
    options: dict = {}

    @abstractmethod
    def fit(self, db) -> "Recognizer":
        """Learn from a database (``dbtools.database.Database``); returns self."""

    @abstractmethod
    def predict_one(self, sample) -> Prediction:
        """Answer one query sample; raise FrameError for a frame it cannot handle."""

    def use_executor(self, executor) -> None:
        """Let ``fit`` spread per-frame work (signatures, features) over a ``dbtools.executor``."""
        self._executor = executor

    def map_frames(self, fn: Callable, samples: Sequence) -> list:
        """``[fn(self, s) for s in samples]``, on the executor given to ``use_executor`` if any.
        ``fn`` must be a module-level function; it gets a copy of this recognizer in a worker."""
        ex = getattr(self, "_executor", None)
        if ex is None:
            return [fn(self, s) for s in samples]
        return ex.map(fn, list(samples), shared=self)  # the serial executor counts its CPU

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_executor", None)  # a pool does not travel to its own workers
        return state

    def predict(self, samples: Sequence) -> list[Prediction]:
        out = []
        for s in samples:
            try:
                out.append(self.predict_one(s))
            except FrameError as e:
                out.append(Prediction(error=str(e)))
        return out

    def params(self) -> dict:
        """The parameters that made this recognizer, for results.json."""
        return {}

    def set_task(self, task: str) -> None:
        """Called by the harness before ``fit`` with "classify" or "regress"; methods whose
        parameters depend on the task (SIG's abduction weight) override it."""
        if task not in self.tasks:
            raise ValueError(
                f"method {self.name!r} does not support task {task!r} (supports: {', '.join(self.tasks)})"
            )
        self.task = task

    def info(self) -> dict:
        """Facts gathered while fitting/predicting (entries skipped, memory, ...), for results.json."""
        return {}


_REGISTRY: dict[str, Callable[..., Recognizer]] = {}
# modules that register methods when imported; absent ones are skipped
_PROVIDERS = (
    "recognizers.sig.methods",
    "recognizers.src.methods",
    "recognizers.baselines",
    "recognizers.thumbnn",
)
#: Python entry-point group through which installed packages add methods (see docs/recognizers.md)
ENTRY_POINT_GROUP = "handdb.recognizers"
_PLUGINS: dict[str, str] = {}  # method name -> "distribution version" of a loaded plug-in
_PLUGIN_ERRORS: dict[str, str] = {}  # entry-point name -> one-line reason it was not loaded
_loaded = False


def register_method(name: str, factory: Callable[..., Recognizer]) -> None:
    """Make ``factory(**options)`` available as method ``name``."""
    if name in _REGISTRY:
        raise ValueError(f"method {name!r} registered twice")
    if not name or any(ch in name for ch in ",:= "):
        raise ValueError(f"method name {name!r} must be non-empty without ',', ':', '=' or spaces")
    _REGISTRY[name] = factory


def _load_providers() -> None:
    import importlib

    global _loaded
    for mod in _PROVIDERS:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod and not mod.startswith(str(e.name) + "."):
                raise
    if not _loaded:
        _loaded = True
        _load_plugins()


def _load_plugins() -> None:
    """Register the methods of every installed ``handdb.recognizers`` entry point.

    An entry point ``name = "package.module:Object"`` names a ``Recognizer`` subclass or a
    factory ``(**options) -> Recognizer``.  A plug-in that fails to import, clashes with a
    built-in name or is not a recognizer is left out; the reason is kept for
    ``plugin_errors()`` (``handdb bench --list-methods`` prints it) instead of breaking the
    other methods.
    """
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(ep, "dist", None)
        origin = f"{dist.name} {dist.version}" if dist is not None else ep.value
        if ep.name in _REGISTRY:
            _PLUGIN_ERRORS[ep.name] = f"{origin}: name clashes with an existing method"
            continue
        try:
            obj = ep.load()
        except Exception as e:  # noqa: BLE001 - a broken plug-in must not hide the others
            _PLUGIN_ERRORS[ep.name] = f"{origin}: cannot load {ep.value}: {type(e).__name__}: {e}"
            continue
        if isinstance(obj, type) and not issubclass(obj, Recognizer):
            _PLUGIN_ERRORS[ep.name] = f"{origin}: {ep.value} is not a recognizers.base.Recognizer"
            continue
        if not callable(obj):
            _PLUGIN_ERRORS[ep.name] = f"{origin}: {ep.value} is not a class or factory"
            continue
        try:
            register_method(ep.name, obj)
        except ValueError as e:
            _PLUGIN_ERRORS[ep.name] = f"{origin}: {e}"
            continue
        _PLUGINS[ep.name] = origin


def method_names() -> list[str]:
    _load_providers()
    return sorted(_REGISTRY)


def plugin_origins() -> dict[str, str]:
    """{method name: "distribution version"} of the methods that came from plug-ins."""
    _load_providers()
    return dict(_PLUGINS)


def plugin_errors() -> dict[str, str]:
    """{entry-point name: reason} of the plug-ins that were found but not registered."""
    _load_providers()
    return dict(_PLUGIN_ERRORS)


def parse_option_value(text: str):
    """A method option's value from the command line: int, float, true/false, none, else text."""
    t = text.strip()
    low = t.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    for conv in (int, float):
        try:
            return conv(t)
        except ValueError:
            pass
    return t


def parse_method_spec(spec: str) -> tuple[str, dict]:
    """``"name:key=value:key=value"`` -> ``("name", {key: value})``.

    A method list on the command line is comma separated, so the options of one method are
    separated by ``:`` (``src:segment=nearest:lam=0.005,svm-joint``); values are parsed by
    ``parse_option_value``.  ValueError names what is wrong.
    """
    parts = [p.strip() for p in str(spec).strip().split(":")]
    name, opts = parts[0], {}
    if not name:
        raise ValueError(f"{spec!r}: no method name before ':'")
    for p in parts[1:]:
        key, eq, val = p.partition("=")
        key = key.strip().replace("-", "_")
        if not eq or not key or not val.strip():
            raise ValueError(f"{spec!r}: option {p!r} is not key=value")
        if key in opts:
            raise ValueError(f"{spec!r}: option {key!r} given twice")
        opts[key] = parse_option_value(val)
    return name, opts


def _accepted_options(factory) -> set[str] | None:
    """Keyword names a factory accepts (None: any, it takes ``**options`` and declares none)."""
    import inspect

    declared = getattr(factory, "options", None)
    if declared is not None and not isinstance(factory, type):
        return set(declared)
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return None
    names = set()
    for p in sig.parameters.values():
        if p.kind is p.VAR_KEYWORD:
            return None
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            names.add(p.name)
    return names


def make_method(name: str, **options) -> Recognizer:
    """A fresh recognizer for a method name or spec (``"src:segment=nearest"``, see
    ``parse_method_spec``); keyword ``options`` override the spec's.  ValueError names the
    known methods, or the method's options when one is unknown or its value is refused.

    The recognizer's ``options`` attribute holds the options it was made with (results.json
    records them next to ``params()``).
    """
    base, spec_opts = parse_method_spec(name)
    spec_opts.update(options)
    _load_providers()
    if base not in _REGISTRY:
        raise ValueError(f"unknown method {base!r}; known: {', '.join(sorted(_REGISTRY))}")
    factory = _REGISTRY[base]
    accepted = _accepted_options(factory)
    if accepted is not None:
        bad = sorted(set(spec_opts) - accepted - {"self"})
        if bad:
            known = ", ".join(sorted(accepted - {"self", "name"})) or "none"
            raise ValueError(f"method {base!r}: unknown option {bad[0]!r} (options: {known})")
    try:
        rec = factory(**spec_opts)
    except (TypeError, ValueError) as e:
        raise ValueError(f"method {base!r}: {e}") from None
    if not isinstance(rec, Recognizer):
        raise ValueError(
            f"method {base!r}: its factory returned {type(rec).__name__}, not a Recognizer"
        )
    rec.options = dict(spec_opts)
    if not getattr(rec, "name", ""):
        rec.name = base
    return rec
