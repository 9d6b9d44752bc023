"""What the evaluation asks of a simulated rig, in the core's names.

A section that switches an error source off, sets a condition (the room light, the mirror
angle, a fault) or closes the loop on a simulated printer asks here; the answer comes from the
:class:`~dropwatch.simulation.Simulation` that the configured type's registration declares, which
maps the core's :class:`~dropwatch.simulation.ErrorSource` and
:class:`~dropwatch.simulation.Condition` to the plugin's own settings. A type that declares
nothing is not simulated: :func:`missing` says why, in a sentence a section can show.
"""

from __future__ import annotations

import copy
from typing import Any, Iterable, Mapping

from dropwatch.config import Config
from dropwatch.plugin_host import Registry
from dropwatch.simulation import Condition, ErrorSource, Simulation

Need = ErrorSource | Condition


class NotSimulated(Exception):
    """The rig's type for a role cannot do what was asked; the message says which and who can."""


def simulation(registry: Registry, role: str, type_name: str) -> Simulation | None:
    """The :class:`Simulation` the ``role`` type ``type_name`` declares; None if it declares none
    (or is not installed)."""
    registration = registry.get(role, type_name)
    return None if registration is None else registration.simulation


def is_simulated(config: Config, registry: Registry, role: str) -> bool:
    """Whether ``config``'s type for ``role`` is simulated at all."""
    return simulation(registry, role, config.plugins[role].type) is not None


def _declares(sim: Simulation | None, need: Need) -> bool:
    if sim is None:
        return False
    return need in (sim.error_sources if isinstance(need, ErrorSource) else sim.conditions)


def _what(need: Need) -> str:
    if isinstance(need, ErrorSource):
        return f"switch off {need.value.replace('_', ' ')}"
    return f"set {need.value}"  # as spelt: the name carries the units


def _settings_of(sim: Simulation, need: Need) -> list[str]:
    return (list(sim.error_sources[need]) if isinstance(need, ErrorSource)
            else [sim.conditions[need]])


def types_that(registry: Registry, *needs: Need) -> list[str]:
    """The installed types of the ``needs``' role (one role) that declare every one, by name."""
    (role,) = {need.role for need in needs}
    return [name for name in registry.names(role)
            if all(_declares(simulation(registry, role, name), need) for need in needs)]


def missing(config: Config, registry: Registry, *needs: Need) -> str:
    """Why ``config``'s rig cannot do every one of ``needs`` ("" when it can): the first type
    that does not declare one, and the installed types that would, with their settings."""
    for need in needs:
        role, kind = need.role, config.plugins[need.role].type
        if _declares(simulation(registry, role, kind), need):
            continue
        others = [f"{role} type {name} does it with "
                  + ", ".join(f"{role}.{s}" for s in _settings_of(
                      simulation(registry, role, name), need))
                  for name in types_that(registry, need)]
        return (f"the {role} ({kind}) cannot {_what(need)}; "
                + ("; ".join(others) if others else f"no installed {role} type can"))
    return ""


def _check(config: Config, registry: Registry, needs: Iterable[Need]) -> None:
    why = missing(config, registry, *needs)
    if why:
        raise NotSimulated(why)


def switch_off(config: Config, registry: Registry, *sources: ErrorSource) -> dict:
    """The config changes (``{role: {setting: value}}``, for :meth:`EvalContext.variant`) that
    switch ``sources`` off; raises :class:`NotSimulated` if the rig cannot."""
    _check(config, registry, sources)
    changes: dict = {}
    for source in sources:
        sim = simulation(registry, source.role, config.plugins[source.role].type)
        changes.setdefault(source.role, {}).update(copy.deepcopy(dict(sim.error_sources[source])))
    return changes


def set_conditions(config: Config, registry: Registry, values: Mapping[Condition, Any]) -> dict:
    """The config changes that set each condition to its value (in the condition's units);
    raises :class:`NotSimulated` if the rig cannot set one."""
    _check(config, registry, values)
    changes: dict = {}
    for condition, value in values.items():
        changes.setdefault(condition.role, {})[setting(config, registry, condition)] = value
    return changes


def setting(config: Config, registry: Registry, condition: Condition) -> str:
    """The name of the setting that holds ``condition`` in ``config``'s type for its role."""
    _check(config, registry, (condition,))
    return simulation(registry, condition.role,
                      config.plugins[condition.role].type).conditions[condition]


def value_of(config: Config, registry: Registry, condition: Condition) -> Any:
    """``condition``'s value in ``config`` (its validated setting)."""
    return getattr(config.plugins[condition.role].settings, setting(config, registry, condition))


def printer_type(registry: Registry, role_type: tuple[str, str] | None = None) -> str | None:
    """An alarm type that is a simulated printer applying corrections, or None: one of the same
    plugin as ``role_type`` (e.g. ``("strobe", "sim")``, whose head it corrects) where there is
    one."""
    printers = [e for e in registry.entries("alarm")
                if e.registration.simulation is not None
                and e.registration.simulation.applies_corrections]
    if role_type is not None:
        owner = {e.registration.name: e.plugin_name for e in registry.entries(role_type[0])}
        printers.sort(key=lambda e: e.plugin_name != owner.get(role_type[1]))
    return printers[0].registration.name if printers else None
