"""How a controller is named, coloured and ordered in every output (figures, tables,
TensorBoard, the sweep summary): the only place that knows.

Every lookup in :mod:`arnac_torch.report` and :mod:`arnac_torch.report.sweep_report` goes through
:func:`controller_title`, :func:`controller_colour` and :func:`controller_order`, so that a
controller has the same colour in every figure. They read the controller registry
(:mod:`arnac_torch.controllers.registry`), where each controller is described once.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

from ..controllers import registry

#: Pretraining methods' display names.
_METHOD_TITLES = {"acroa": "ACROA", "grad": "gradient (Adam)"}


def controller_title(name: str, *, long: bool = False) -> str:
    """Display name of controller ``name`` (from the controller registry): short for legends
    and ticks ("CTC"), ``long`` for table rows ("CTC (eq. 32)"); an unknown name as it is."""
    return registry.title(name) if long else registry.label(name)


def controller_order(names: Iterable[str]) -> list[str]:
    """``names`` in registry order (ctc, pd, the ablation order), unknown names last."""
    return registry.order(names)


def controller_colour(name: str, names: Sequence[str] = ()) -> str:
    """Matplotlib colour of controller ``name``, the same in every figure (the registry's). A
    name without a colour of its own gets one of the spare colours by its position among the
    names without one in ``names`` (the controllers drawn together)."""
    return registry.colour(name, controller_order(names))


def controller_linestyle(name: str) -> str:
    """A tuned row (``<name>_tuned``, in its twin's colour) is dashed; every other line solid."""
    return "--" if name.endswith(registry.TUNED_SUFFIX) else "-"


def controller_hatch(name: str) -> str:
    """Bars: a frozen network hatched ``//``, tuned gains dotted ``..``, the rest plain."""
    if name.endswith(registry.TUNED_SUFFIX):
        return ".."
    return "//" if name.endswith("_frozen") else ""


def method_controller(method: str) -> str:
    """The controller a pretraining method's networks are deployed as (acroa → arnac)."""
    return registry.controller_name(method)


def method_title(method: str) -> str:
    return _METHOD_TITLES.get(method, method)


def method_colour(method: str, methods: Sequence[str] = ()) -> str:
    """A pretraining method in its controller's colour (ACROA is ARNAC's green)."""
    return controller_colour(method_controller(method), [method_controller(m) for m in methods])


def joint_label(j: int, joint_names: Sequence[str] | None = None) -> str:
    """'joint 3 (panda_joint3)' for the 0-based joint ``j``; the name is left out when it only
    repeats the number ('joint1', 'Joint 1')."""
    if not joint_names or len(joint_names) <= j:
        return f"joint {j + 1}"
    plain = re.sub(r"[\s_\-]", "", str(joint_names[j])).lower()
    same = plain in (f"joint{j + 1}", str(j + 1))
    return f"joint {j + 1}" + ("" if same else f" ({joint_names[j]})")
