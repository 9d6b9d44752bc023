"""A rig: the plugins a config names, built and ready, and closed together."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from dropwatch.config import Config, PluginChoice
from dropwatch.hookspecs import RigContext
from dropwatch.plugin_host import Registry
from dropwatch.reasons import error_text
from dropwatch.roles import ROLE_PROTOCOLS
from dropwatch.types import Frame, Polarity, ViewRect

log = logging.getLogger(__name__)


class RigError(Exception):
    """A plugin could not be built; the message names the config key."""


@dataclass
class Rig:
    stage: Any
    strobe: Any
    camera: Any
    detector: Any
    alarms: list[tuple[str, Any]]  # (target name, alarm)
    polarity: Polarity
    views: tuple[ViewRect, ...]
    context: RigContext = field(repr=False, default=None)
    policy: Any = None  # the correction policy (None: open loop)

    def flash(self, delay_us: float, pulse_width_us: float, trigger: str,
              timeout_s: float) -> Frame:
        """One strobed frame: the strobe's timing set, the droplet jetted (``trigger``
        ``fire``) or the printer's next pulse awaited (``arm``), and the frame the camera
        exposed. Raises what the plugins raise: each caller decides what a lost frame costs."""
        self.strobe.set_timing(delay_us, pulse_width_us)
        getattr(self.strobe, trigger)()
        return self.camera.grab(timeout_s)

    def close(self) -> None:
        """Close every plugin, even if some fail to close."""
        for name, obj in [("camera", self.camera), ("strobe", self.strobe),
                          ("stage", self.stage), *self.alarms]:
            close = getattr(obj, "close", None)
            if close is None:
                continue
            try:
                close()
            except Exception:  # a plugin that cannot close must not keep the others open
                log.exception("closing %s failed", name)


def _build(choice: PluginChoice, registry: Registry, context: RigContext) -> Any:
    registration = registry.get(choice.role, choice.type)
    try:
        obj = registration.factory(choice.settings, context)
    except Exception as exc:
        raise RigError(f"{choice.key} ({choice.type}): cannot start: "
                       f"{error_text(exc, typed=False)}") from exc
    protocol = ROLE_PROTOCOLS[choice.role]
    if not isinstance(obj, protocol):
        raise RigError(f"{choice.key} ({choice.type}): the plugin's object does not implement "
                       f"the {choice.role} role ({protocol.__name__})")
    return obj


def check_corrections(config: Config, alarms: list[tuple[str, Any]], policy) -> None:
    """A policy needs a target that takes its corrections, and no target's interval may let a
    correction expire (``delivery.max_age_s``) while it waits: either would lose steps the
    process counts on, so each is a one-line error at start."""
    takers = [(name, alarm.correction_spec) for name, alarm in alarms
              if getattr(alarm, "correction_spec", None) is not None]
    where = config.source
    if policy is not None and not takers:
        raise RigError(f"{where}: correction ({config.policy.type}) proposes corrections but no "
                       "alarm target takes them (gcode with corrections: true, moonraker with a "
                       "correction script, sim, modbus_client with correction registers); add "
                       "one or remove the correction section")
    max_age_s = config.core.delivery.max_age_s
    for name, spec in takers:
        if max_age_s is not None and spec.min_interval_s >= max_age_s:
            raise RigError(f"{where}: alarm {name}: min_interval_s {spec.min_interval_s:g} is "
                           f"not below delivery.max_age_s {max_age_s:g}: a correction waiting "
                           "for its interval would expire; lower one or raise the other")


def check_timings(config: Config, strobe, strobe_type: str) -> None:
    """Every timing the config will ask of the strobe (each monitor delay, the calibration
    delay, with the monitor's flash width) is tried once at start: a strobe refuses what it
    cannot produce (ValueError, see the strobe hookspec), and that is a config error now, not
    a fault every cycle or a traceback while calibrating."""
    m, c = config.core.monitor, config.core.calibration
    asks = [(f"monitor.delays_us[{i}]", d) for i, d in enumerate(m.delays_us)]
    asks.append(("calibration.delay_us", c.delay_us))
    for key, delay_us in asks:
        try:
            strobe.set_timing(delay_us, m.pulse_width_us)
        except ValueError as exc:
            raise RigError(f"{config.source}: {key} {delay_us:g} with monitor.pulse_width_us "
                           f"{m.pulse_width_us:g}: the strobe ({strobe_type}) "
                           f"refuses it: {error_text(exc, typed=False)}") from None
        except Exception as exc:  # a link fault is the loop's to handle, not the config's
            log.warning("strobe: timing check for %s skipped: %s", key, error_text(exc))
            return


def build_rig(config: Config, registry: Registry, overrides: dict[str, PluginChoice] | None = None,
              context: RigContext | None = None) -> Rig:
    """Build the config's plugins in role order (stage, strobe, camera, detector, alarms);
    ``overrides`` swaps a role's plugin (the offline commands use the replay ones)."""
    choices = {**config.plugins, **(overrides or {})}
    scene = config.core.scene
    context = context or RigContext(polarity=scene.polarity, views=scene.view_rects(),
                                    config_dir=config.config_dir, seed=config.core.rig.seed,
                                    um_per_px=scene.um_per_px,
                                    head=config.core.head.layout() if config.core.head else None)
    built: dict[str, Any] = {}
    alarms: list[tuple[str, Any]] = []
    rig = None
    try:
        for role in ("stage", "strobe", "camera", "detector"):
            built[role] = _build(choices[role], registry, context)
            if role == "strobe" and role not in (overrides or {}):  # a replay times nothing
                check_timings(config, built[role], choices[role].type)
        for choice in config.alarms:
            alarms.append((choice.name, _build(choice, registry, context)))
        policy = _build(config.policy, registry, context) if config.policy else None
        check_corrections(config, alarms, policy)
        rig = Rig(alarms=alarms, polarity=context.polarity, views=context.views, context=context,
                  policy=policy, **built)
        return rig
    finally:
        if rig is None:  # a later plugin failed: close the ones already started
            Rig(stage=built.get("stage"), strobe=built.get("strobe"), camera=built.get("camera"),
                detector=None, alarms=alarms, polarity=context.polarity,
                views=context.views).close()
