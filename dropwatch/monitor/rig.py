"""A rig: the plugins a config names, built and ready, and closed together."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from dropwatch.config import Config, PluginChoice
from dropwatch.hookspecs import RigContext
from dropwatch.plugin_host import Registry
from dropwatch.roles import ROLE_PROTOCOLS
from dropwatch.types import Polarity, ViewRect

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
        raise RigError(f"{choice.key} ({choice.type}): cannot start: {exc}") from exc
    protocol = ROLE_PROTOCOLS[choice.role]
    if not isinstance(obj, protocol):
        raise RigError(f"{choice.key} ({choice.type}): the plugin's object does not implement "
                       f"the {choice.role} role ({protocol.__name__})")
    return obj


def build_rig(config: Config, registry: Registry, overrides: dict[str, PluginChoice] | None = None,
              context: RigContext | None = None) -> Rig:
    """Build the config's plugins in role order (stage, strobe, camera, detector, alarms);
    ``overrides`` swaps a role's plugin (the offline commands use the replay ones)."""
    choices = {**config.plugins, **(overrides or {})}
    scene = config.core.scene
    context = context or RigContext(polarity=scene.polarity, views=scene.view_rects(),
                                    config_dir=config.config_dir, seed=config.core.rig.seed,
                                    um_per_px=scene.um_per_px)
    built: dict[str, Any] = {}
    alarms: list[tuple[str, Any]] = []
    rig = None
    try:
        for role in ("stage", "strobe", "camera", "detector"):
            built[role] = _build(choices[role], registry, context)
        for choice in config.alarms:
            alarms.append((choice.name, _build(choice, registry, context)))
        policy = _build(config.policy, registry, context) if config.policy else None
        rig = Rig(alarms=alarms, polarity=context.polarity, views=context.views, context=context,
                  policy=policy, **built)
        return rig
    finally:
        if rig is None:  # a later plugin failed: close the ones already started
            Rig(stage=built.get("stage"), strobe=built.get("strobe"), camera=built.get("camera"),
                detector=None, alarms=alarms, polarity=context.polarity,
                views=context.views).close()
