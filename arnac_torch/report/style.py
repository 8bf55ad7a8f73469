"""How a controller is named, coloured and ordered in every output (figures, tables,
TensorBoard, the sweep summary): the only place that knows.

Every lookup in :mod:`arnac_torch.report` and :mod:`arnac_torch.sweep_report` goes through
:func:`controller_title`, :func:`controller_colour` and :func:`controller_order`, so that a
controller has the same colour in every figure. (The tables below are to be read from the
controller registry once there is one; these three functions are the seam.)
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

from .. import ablation

#: Preferred order; unknown controller names come after these, in the order given.
_ORDER = ("ctc", "pd", *ablation.ORDER)
#: Short names (legends, axis ticks) and long ones (tables: what the row is).
_TITLES = {
    "ctc": ("CTC", "CTC (eq. 32)"),
    "pd": ("PD", "PD (eq. 34)"),
    "nnbc": ("NNBC", "NNBC (random init)"),
    "arnac": ("ARNAC", "ARNAC (ACROA init)"),
    "grad": ("grad-pretrained", "grad (gradient init)"),
    "pd_matched": ("PD, K_p = KΛ, K_d = K", "PD, K_p = KΛ, K_d = K"),
    "linear": ("linear Kδ", "linear Kδ"),
    "robust": ("Kδ + sgn δ", "Kδ + sgn term"),
    "nnbc_frozen": ("NNBC frozen", "NNBC frozen (X = 0)"),
    "arnac_frozen": ("ARNAC frozen", "ARNAC frozen (X = 0)"),
    "grad_frozen": ("grad frozen", "grad frozen (X = 0)"),
}
_COLOURS = {
    "ctc": "tab:red",
    "pd": "tab:orange",
    "nnbc": "tab:blue",
    "arnac": "tab:green",
    "grad": "tab:purple",
    "pd_matched": "peru",
    "linear": "0.55",
    "robust": "0.35",
    # a frozen network has its adapted twin's colour, hatched (see bars._ablation_figure)
    "nnbc_frozen": "tab:blue",
    "arnac_frozen": "tab:green",
    "grad_frozen": "tab:purple",
}
_EXTRA_COLOURS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")

#: Pretraining methods: the controller each one initialises (its colour is that controller's)
#: and its display name.
_METHOD_CONTROLLER = {"acroa": "arnac", "grad": "grad"}
_METHOD_TITLES = {"acroa": "ACROA", "grad": "gradient (Adam)"}


def controller_title(name: str, *, long: bool = False) -> str:
    """Display name of controller ``name``: short for legends and ticks ("CTC"), ``long`` for
    table rows ("CTC (eq. 32)"); an unknown name is shown as it is."""
    titles = _TITLES.get(name)
    return name if titles is None else titles[1 if long else 0]


def controller_order(names: Iterable[str]) -> list[str]:
    """``names`` in the preferred order (ctc, pd, the ablation order), unknown names last."""
    names = list(names)
    return [n for n in _ORDER if n in names] + [n for n in names if n not in _ORDER]


def controller_colour(name: str, names: Sequence[str] = ()) -> str:
    """Matplotlib colour of controller ``name``, the same in every figure. A name without a
    colour of its own gets one of the spare colours by its position among the unknown names
    of ``names`` (the controllers drawn together)."""
    if name in _COLOURS:
        return _COLOURS[name]
    extras = [n for n in controller_order(names) if n not in _COLOURS]
    index = extras.index(name) if name in extras else 0
    return _EXTRA_COLOURS[index % len(_EXTRA_COLOURS)]


def method_controller(method: str) -> str:
    """The controller a pretraining method's networks are deployed as (acroa → arnac)."""
    return _METHOD_CONTROLLER.get(method, method)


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
