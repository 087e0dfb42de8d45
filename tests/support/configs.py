"""Short constructors of node configs for tests: flat keyword arguments sorted into the config's
tables (``[scenario]``, ``[hardware]``, the node's own keys and its ``advanced`` table)."""

from __future__ import annotations

import dataclasses

from messages.hardware import ArmDescription, HandDescription, HardwareConfig
from messages.scenario import ScenarioConfig
from robot_sim.config import SimAdvanced, SimConfig

__all__ = ["sim_config", "with_advanced", "with_scenario"]

_SCENARIO = {f.name for f in dataclasses.fields(ScenarioConfig)}
_SIM_ADVANCED = {f.name for f in dataclasses.fields(SimAdvanced)}
_SIM_TOP = {f.name for f in dataclasses.fields(SimConfig)} - {"hardware", "scenario", "advanced"}
_ARM = {f.name for f in dataclasses.fields(ArmDescription)}
_HAND = {f.name for f in dataclasses.fields(HandDescription)}


def sim_config(**kw) -> SimConfig:
    """SimConfig from flat keys: ``sim_config(seed=3, cameras=(...), settle_s=0.1)``."""
    parts: dict[str, dict] = {"scenario": {}, "advanced": {}, "arm": {}, "hand": {}, "top": {}}
    for k, v in kw.items():
        if k in _SCENARIO:
            parts["scenario"][k] = v
        elif k in _SIM_ADVANCED:
            parts["advanced"][k] = v
        elif k in _SIM_TOP:
            parts["top"][k] = v
        elif k in _ARM:
            parts["arm"][k] = v
        elif k in _HAND:
            parts["hand"][k] = v
        else:
            raise TypeError(f"sim_config: unknown key {k!r}")
    hw = HardwareConfig(arm=ArmDescription(**parts["arm"]), hand=HandDescription(**parts["hand"]))
    return SimConfig(
        hardware=hw,
        scenario=ScenarioConfig(**parts["scenario"]),
        advanced=SimAdvanced(**parts["advanced"]),
        **parts["top"],
    )


def with_scenario(cfg, **kw):
    """``cfg`` (any node config) with the scenario fields ``kw`` replaced."""
    return dataclasses.replace(cfg, scenario=dataclasses.replace(cfg.scenario, **kw))


def with_advanced(cfg, **kw):
    """``cfg`` (any node config) with the fields ``kw`` of its ``advanced`` table replaced."""
    return dataclasses.replace(cfg, advanced=dataclasses.replace(cfg.advanced, **kw))
