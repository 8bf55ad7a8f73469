"""How a controller is named, coloured and ordered in every output (figures, tables,
TensorBoard, the sweep summary): the only place that knows.

Every lookup in :mod:`arnac_torch.report` and :mod:`arnac_torch.report.sweep_report` goes through
:func:`controller_title`, :func:`controller_colour` and :func:`controller_order`, so that a
controller has the same colour in every figure. A built-in controller's look is in
:data:`LOOKS`; a user's controller gets one with :func:`register_look` (else its name and a
spare colour); a frozen or tuned variant (:class:`~arnac_torch.controllers.registry.Variant`)
looks like its law's.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from ..controllers import registry
from ..controllers.registry import Variant
from ..names import METHODS
from ..pipeline import ablation


@dataclass(frozen=True)
class Look:
    """How one controller appears: ``label`` in legends and ticks, ``title`` in table rows,
    ``colour`` (matplotlib; None: the next of :data:`EXTRA_COLOURS`)."""

    label: str
    title: str
    colour: str | None = None


#: The built-in controllers' looks.
LOOKS: dict[str, Look] = {
    "ctc": Look("CTC", "CTC (eq. 32)", "tab:red"),
    "pd": Look("PD", "PD (eq. 34)", "tab:orange"),
    "linear": Look("linear Kδ", "linear Kδ", "0.55"),
    "robust": Look("Kδ + sgn δ", "Kδ + sgn term", "0.35"),
    "pd_matched": Look("PD, K_p = KΛ, K_d = K", "PD, K_p = KΛ, K_d = K", "peru"),
    "nnbc_frozen": Look("NNBC frozen", "NNBC frozen (X = 0)", "tab:blue"),
    "arnac_frozen": Look("ARNAC frozen", "ARNAC frozen (X = 0)", "tab:green"),
    "nnbc": Look("NNBC", "NNBC (random init)", "tab:blue"),
    "arnac": Look("ARNAC", "ARNAC (ACROA init)", "tab:green"),
    "grad_frozen": Look("grad frozen", "grad frozen (X = 0)", "tab:purple"),
    "grad": Look("grad-pretrained", "grad (gradient init)", "tab:purple"),
}
#: Colours for controllers that bring none, in order of first appearance.
EXTRA_COLOURS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
#: Pretraining methods' display names.
_METHOD_TITLES = {"acroa": "ACROA", "grad": "gradient (Adam)"}


def register_look(name: str, label: str, title: str = "", colour: str | None = None) -> Look:
    """How a user's controller ``name`` appears (``title`` default: the label)."""
    LOOKS[name] = Look(label, title or label, colour)
    return LOOKS[name]


def look(name: str) -> Look:
    """The look of controller ``name``: its own, or its law's for a frozen or tuned variant,
    or (a pretraining method's controller) ``"cmaes (cmaes init)"``; else its name."""
    if name in LOOKS:
        return LOOKS[name]
    variant = Variant.parse(name)
    if variant.tuned:
        twin = look(variant.untuned.name)
        return Look(f"{twin.label} tuned", f"{twin.title}, tuned gains", twin.colour)
    if variant.frozen:
        twin = look(variant.base)
        return Look(f"{twin.label} frozen", f"{twin.label} frozen (X = 0)", twin.colour)
    if variant.method in METHODS:
        return Look(name, f"{name} ({variant.method} init)")
    return Look(name, name)


def controller_title(name: str, *, long: bool = False) -> str:
    """Display name of controller ``name``: short for legends and ticks ("CTC"), ``long`` for
    table rows ("CTC (eq. 32)"); an unknown name as it is."""
    shown = look(name)
    return shown.title if long else shown.label


def controller_order(names: Iterable[str]) -> list[str]:
    """``names`` in the outputs' order: ctc, pd, the ablation's order, then the other registered
    controllers, unknown names last, each ``<name>_tuned`` right after its ``<name>``."""
    names = list(names)
    ranked = ["ctc", "pd", *ablation.ORDER]
    ranked += [e.name for e in registry.entries() if e.name not in ranked]
    rank = {n: i for i, n in enumerate(ranked)}

    def key(n: str) -> tuple:
        twin = Variant.parse(n).untuned.name
        return (rank.get(twin, len(rank)), n != twin, names.index(n))

    return sorted(names, key=key)


def controller_colour(name: str, names: Sequence[str] = ()) -> str:
    """Matplotlib colour of controller ``name``, the same in every figure. A name without a
    colour of its own gets one of the spare colours by its position among the names without
    one in ``names`` (the controllers drawn together)."""
    colour = look(name).colour
    if colour is not None:
        return colour
    extras = [n for n in controller_order(names) if look(n).colour is None]
    index = extras.index(name) if name in extras else len(extras)
    return EXTRA_COLOURS[index % len(EXTRA_COLOURS)]


def controller_linestyle(name: str) -> str:
    """A tuned row (``<name>_tuned``, in its twin's colour) is dashed; every other line solid."""
    return "--" if Variant.parse(name).tuned else "-"


def controller_hatch(name: str) -> str:
    """Bars: a frozen network hatched ``//``, tuned gains dotted ``..``, the rest plain."""
    variant = Variant.parse(name)
    if variant.tuned:
        return ".."
    return "//" if variant.frozen else ""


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
