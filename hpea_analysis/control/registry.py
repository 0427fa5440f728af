"""Controllers by name: the paper's four, our own (``ofmpc``) and any an installed package adds.

A registry entry maps a name to a factory ``factory(params, settings=None, **options) ->
Controller`` (an object following :class:`~hpea_analysis.control.base.Controller`) and the
controller's settings class (:mod:`hpea_analysis.control.settings`; its TOML table is
``[name]``). The closed loop
(:func:`hpea_analysis.sim.loop.simulate`) takes the controller *object*; names are resolved
here, once, for the CLI and the convenience :func:`hpea_analysis.sim.loop.run`.

Another distribution adds a controller through the entry-point group
:data:`ENTRY_POINT_GROUP`, e.g. in its ``pyproject.toml``::

    [project.entry-points."hpea_analysis.controllers"]
    pid = "my_package.pid:make_pid"

``make_pid(params, **options)`` is then called by ``hpea simulate --controller pid``. The
entry points are read the first time a name is looked up (:func:`load_entry_points`).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable

from hpea_analysis.control.base import CONTROLLER_NAMES
from hpea_analysis.control.settings import OWN_SETTINGS_CLASSES, SETTINGS_CLASSES
from hpea_analysis.params import TABLE1, ParameterError, Params

__all__ = ["CONTROLLER_NAMES", "ENTRY_POINT_GROUP", "ControllerEntry", "UnknownControllerError",
           "register", "unregister", "entry", "registered_names", "build", "load_entry_point",
           "load_entry_points", "settings_classes", "build_mpc1", "build_mpc2", "build_mpc3", "build_linear",
           "build_ofmpc", "OWN_CONTROLLERS"]


#: Entry-point group through which installed packages add controllers.
ENTRY_POINT_GROUP = "hpea_analysis.controllers"


class UnknownControllerError(ParameterError):
    """A controller name that is not registered (the message lists the registered ones)."""


@dataclass(frozen=True)
class ControllerEntry:
    """One registered controller.

    Parameters
    ----------
    name : str
        The name ``hpea simulate --controller`` accepts.
    factory : callable
        ``factory(params, settings=..., **options) -> Controller`` (``settings`` only when
        the entry has a settings class).
    settings_class : type or None
        Frozen settings dataclass of the controller (read from the TOML table ``[name]``).
    source : str
        "built-in" or the entry point it was loaded from.
    """

    name: str
    factory: Callable[..., Any]
    settings_class: type | None = None
    source: str = "built-in"


def _build_mpc(name: str):
    def factory(params: Params = TABLE1, settings=None, **options):
        from hpea_analysis.control.mpc import build_mpc

        return build_mpc(name, params, settings=settings, **options)

    factory.__name__ = f"build_{name}"
    factory.__doc__ = f"{name.upper()} (``hpea_analysis.control.mpc.build_mpc('{name}', ...)``)."
    return factory


def _build_linear(params: Params = TABLE1, settings=None, model=None, **options):
    """The linear controller (26)-(27) (:class:`~hpea_analysis.control.linear_pd.LinearPD`)."""
    from hpea_analysis.control.linear_pd import LinearPD

    if model is not None:
        raise ParameterError("a custom MPC model was given for the linear controller")
    return LinearPD(params, settings, **options)


_REGISTRY: dict[str, ControllerEntry] = {}
_entry_points_loaded = False


def register(name: str, factory: Callable[..., Any], settings_class: type | None = None,
             source: str = "run time", replace: bool = False) -> ControllerEntry:
    """Register ``factory`` (and its settings class) under ``name``; an existing name needs
    ``replace=True``."""
    if not isinstance(name, str) or not name or name != name.strip():
        raise ParameterError(f"controller name {name!r}: expected a non-empty word")
    if not callable(factory):
        raise ParameterError(f"controller {name!r}: factory {factory!r} is not callable")
    if name in _REGISTRY and not replace:
        raise ParameterError(f"controller {name!r} is already registered ({_REGISTRY[name].source})")
    e = ControllerEntry(name, factory, settings_class, source)
    _REGISTRY[name] = e
    return e


def unregister(name: str) -> None:
    """Remove a controller added at run time (the built-ins cannot be removed)."""
    if name in CONTROLLER_NAMES or name in OWN_CONTROLLERS:
        raise ParameterError(f"controller {name!r} is built in and cannot be removed")
    _REGISTRY.pop(name, None)


#: The built-in factories (also declared as entry points in pyproject.toml).
build_mpc1, build_mpc2, build_mpc3 = (_build_mpc(n) for n in CONTROLLER_NAMES[:3])
build_linear = _build_linear
for _n, _f in zip(CONTROLLER_NAMES, (build_mpc1, build_mpc2, build_mpc3, build_linear)):
    register(_n, _f, SETTINGS_CLASSES[_n], "built-in")
del _n, _f


def build_ofmpc(params: Params = TABLE1, settings=None, **options):
    """Our offset-free MPC (``hpea_analysis.control.offset_free.build_ofmpc``)."""
    from hpea_analysis.control.offset_free import build_ofmpc as _build

    return _build(params, settings, **options)


build_ofmpc.settings_class = OWN_SETTINGS_CLASSES["ofmpc"]


#: Controllers of our own, registered after the paper's four (never in CONTROLLER_NAMES: the
#: paper's Table 2 and the report's comparisons iterate over those; :data:`OWN_CONTROLLERS`
#: names ours, which tables show apart, labelled ``hpea_analysis.control.offset_free.LABEL``).
OWN_CONTROLLERS: tuple[str, ...] = tuple(OWN_SETTINGS_CLASSES)
register("ofmpc", build_ofmpc, OWN_SETTINGS_CLASSES["ofmpc"], "built-in")


def load_entry_point(ep: metadata.EntryPoint, replace: bool = False) -> ControllerEntry:
    """Register the factory an entry point names, under the entry point's name."""
    try:
        factory = ep.load()
    except Exception as exc:  # an installed package's import error, reported with its name
        raise ParameterError(f"controller entry point {ep.name!r} = {ep.value!r} cannot be loaded: "
                             f"{type(exc).__name__}: {exc}") from None
    cls = getattr(factory, "settings_class", None)
    return register(ep.name, factory, cls, f"entry point {ep.value}", replace=replace)


def load_entry_points(force: bool = False) -> tuple[str, ...]:
    """Register every controller of the :data:`ENTRY_POINT_GROUP` group (once; again with
    ``force``); a name already registered is skipped. Returns the names added."""
    global _entry_points_loaded
    if _entry_points_loaded and not force:
        return ()
    _entry_points_loaded = True
    added = []
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in _REGISTRY:
            load_entry_point(ep)
            added.append(ep.name)
    return tuple(added)


def registered_names() -> tuple[str, ...]:
    """Every registered name: the built-ins first, then the others in registration order."""
    load_entry_points()
    return tuple(_REGISTRY)


def entry(name: str) -> ControllerEntry:
    """The registry entry of ``name``.

    Raises
    ------
    UnknownControllerError
        One line naming the registered controllers.
    """
    load_entry_points()
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise UnknownControllerError(
            f"controller = {name!r}: unknown; registered: {', '.join(_REGISTRY)}") from None


def settings_classes() -> dict[str, type]:
    """Name -> settings class of every registered controller that has one."""
    load_entry_points()
    return {n: e.settings_class for n, e in _REGISTRY.items() if e.settings_class is not None}


def build(name: str, params: Params = TABLE1, settings=None, **options) -> Any:
    """Build the controller registered as ``name``.

    Parameters
    ----------
    name : str
        A registered name (:func:`registered_names`).
    params : Params
        The plant.
    settings : optional
        An instance of the entry's settings class (default: the class's Table 1 values).
    **options
        Further keywords of the factory (for an MPC, :func:`~hpea_analysis.control.mpc.build_mpc`'s:
        fields of its settings class to change, ``model``, ``edit``; for ``"linear"``: ``Ts``,
        ``saturate``).
    """
    e = entry(name)
    if e.settings_class is None:
        if settings is not None:
            raise ParameterError(f"controller {name!r} takes no settings object")
        return e.factory(params, **options)
    if settings is None:
        settings = e.settings_class()
    elif not isinstance(settings, e.settings_class):
        raise ParameterError(f"controller {name!r}: settings must be {e.settings_class.__name__}, "
                             f"got {type(settings).__name__}")
    return e.factory(params, settings=settings, **options)
