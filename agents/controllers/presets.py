"""Named gain presets of the reference controllers (written by ``fjm-tune``, shipped in the package).

A preset is a JSON file ``agents/presets/<name>.json`` (package data) holding the controller it is for, its
gains and how they were found (objective, budgets, constraints, tuning set, sampler seed, the
exact command, library versions, date). Every reference controller accepts ``preset=<name>``::

    RBCFC(env, preset="tuned-2Nm")                 # the preset's gains
    RBCFC(env, preset="tuned-2Nm", beta1=80.0)     # explicit gains override the preset's
    make_policy("rbcfc", env, preset="tuned-2Nm")  # the same through the factory
    gym.make("FJMResidual-v0", base_kwargs={"preset": "tuned-2Nm"})
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["PRESET_DIR", "available_presets", "load_preset", "preset_gains", "save_preset", "check_preset_name",
           "accepts_preset"]

#: Where the shipped presets live (package data).
PRESET_DIR = Path(__file__).resolve().parents[1] / "presets"  # data of the package root

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def _directory(directory: Path | str | None) -> Path:
    return PRESET_DIR if directory is None else Path(directory)


def available_presets(controller: str | None = None, directory: Path | None = None) -> list[str]:
    """Names of the presets in ``directory`` (default :data:`PRESET_DIR`; for ``controller``
    only, when given), sorted."""
    directory = _directory(directory)
    names = []
    for path in sorted(Path(directory).glob("*.json")):
        if controller is None or json.loads(path.read_text()).get("controller") == controller:
            names.append(path.stem)
    return names


def load_preset(name: str, controller: str | None = None, directory: Path | None = None) -> dict[str, Any]:
    """The preset ``name`` as a dict (see the module docstring).

    :param name: the preset's name (its file name without ``.json``).
    :param controller: when given, the preset must be for this controller (a registered controller's
        name).
    :raises ValueError: unknown name (the message lists the available ones), or a preset of
        another controller.
    """
    directory = _directory(directory)
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"preset must be a preset name, got {name!r}; available: {available_presets(controller, directory)}")
    path = directory / f"{name}.json"
    if not path.is_file():
        raise ValueError(f"unknown preset {name!r}; available: {available_presets(controller, directory)}")
    preset = json.loads(path.read_text())
    preset.setdefault("name", name)
    if controller is not None and preset.get("controller") != controller:
        raise ValueError(f"preset {name!r} is for {preset.get('controller')!r}, not {controller!r}; "
                         f"available for {controller!r}: {available_presets(controller, directory)}")
    if not isinstance(preset.get("gains"), Mapping):
        raise ValueError(f"preset file {path} has no 'gains' mapping")
    return preset


def preset_gains(name: str, controller: str | None = None, directory: Path | None = None) -> dict[str, Any]:
    """The gains of preset ``name`` (keyword arguments of its controller)."""
    return dict(load_preset(name, controller, directory)["gains"])


def check_preset_name(name: str) -> None:
    """Raise ``ValueError`` unless ``name`` can name a preset (a file name: letters, digits, ``.``,
    ``_`` and ``-``, not starting with a punctuation mark)."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"preset name must match {_NAME.pattern} (letters, digits, '.', '_', '-'), got {name!r}")


def save_preset(name: str, preset: Mapping[str, Any], directory: Path | None = None) -> Path:
    """Write ``preset`` (it must have ``controller`` and ``gains``) as ``directory/name.json``."""
    check_preset_name(name)
    if not isinstance(preset.get("controller"), str) or not isinstance(preset.get("gains"), Mapping):
        raise ValueError("preset must have a 'controller' name and a 'gains' mapping")
    for key, value in preset["gains"].items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"preset gain {key} must be finite, got {value!r}")
    directory = _directory(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"name": name, **preset}, indent=2) + "\n")
    tmp.replace(path)  # atomic: a reader never sees half a file
    return path


def accepts_preset(init: Callable[..., None]) -> Callable[..., None]:
    """Decorate a reference controller's ``__init__`` so that it takes ``preset=<name>``: the
    preset's gains become the defaults, and gains given explicitly alongside it override them.
    The controller's ``preset`` attribute is the name (None without one)."""

    @functools.wraps(init)
    def wrapper(self, env=None, *, preset: str | None = None, **kwargs: Any) -> None:
        if preset is not None:
            kwargs = {**preset_gains(preset, controller=type(self).kind), **kwargs}
        self.preset = preset
        init(self, env, **kwargs)

    return wrapper
