"""Radial-basis-function network of paper §2.2 (eqs. 4–6, 19); :mod:`.checkpoint` loads it.

One module can hold a *population* of independent networks (a leading dimension B on every
parameter), so that a whole ACROA population is evaluated in a single forward call.
"""

from __future__ import annotations

import json
import os
from typing import Any

import torch
from torch import Tensor, nn

from .._files import atomic_write_with
from .._version import __version__
from ..optim.sampling import in_box
from ..paper import CENTRE_RANGE, HIDDEN, WEIGHT_RANGE, WIDTH_FLOOR, WIDTH_RANGE

CHECKPOINT_FORMAT = "arnac_torch.rbfnn"  # a file format name, not the module path: kept
CHECKPOINT_VERSION = 1


def rbf_features(x: Tensor, centres: Tensor, widths: Tensor, width_floor: float) -> Tensor:
    """Hidden activations φ of eq. 4.

    Without a population: ``x [..., p]``, ``centres [r, p]``, ``widths [r]`` -> ``[..., r]``.
    With one: ``x [B, ..., p]``, ``centres [B, r, p]``, ``widths [B, r]`` -> ``[B, ..., r]``.
    """
    if centres.dim() == 3:  # population: align B with x's first dimension
        extra = (1,) * (x.dim() - 2)
        centres = centres.reshape(centres.shape[0], *extra, *centres.shape[1:])
        widths = widths.reshape(widths.shape[0], *extra, widths.shape[1])
    sq_dist = (x.unsqueeze(-2) - centres).square().sum(-1)
    width = widths.abs().clamp_min(width_floor)
    return torch.exp(sq_dist / (width.square() * -2.0))


def rbf_output(features: Tensor, weights: Tensor) -> Tensor:
    """ŷ = Wᵀφ of eqs. 6/19: ``features [B?, ..., r]``, ``weights [B?, r, n]`` -> ``[..., n]``."""
    if weights.dim() == 3 and features.dim() > 2:
        extra = (1,) * (features.dim() - 2)
        weights = weights.reshape(weights.shape[0], *extra, *weights.shape[1:])
    return (features.unsqueeze(-1) * weights).sum(-2)


class RBFNN(nn.Module):
    """Gaussian RBF network with ``inputs`` p, ``hidden`` r and ``outputs`` n (paper Fig. 1).

    Parameters (registered, so ``.to()``, ``state_dict()`` and optimisers just work):
    ``centres`` Z ``[B?, r, p]``, ``widths`` b ``[B?, r]``, ``weights`` W ``[B?, r, n]``;
    the leading ``B`` exists only when ``population`` is given.
    """

    def __init__(
        self,
        inputs: int = 10,
        hidden: int = HIDDEN,
        outputs: int = 2,
        *,
        population: int | None = None,
        width_floor: float = WIDTH_FLOOR,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        for name, value in (("inputs", inputs), ("hidden", hidden), ("outputs", outputs)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"RBFNN {name} must be a positive integer, got {value!r}")
        if population is not None and (not isinstance(population, int) or population < 1):
            raise ValueError(f"RBFNN population must be a positive integer, got {population!r}")
        if not width_floor > 0:
            raise ValueError(f"RBFNN width_floor must be > 0, got {width_floor}")
        self.inputs, self.hidden, self.outputs = inputs, hidden, outputs
        self.population = population
        self.width_floor = float(width_floor)
        lead = () if population is None else (population,)
        kw = {"dtype": dtype, "device": device}
        self.centres = nn.Parameter(torch.zeros(*lead, hidden, inputs, **kw))
        self.widths = nn.Parameter(torch.ones(*lead, hidden, **kw))
        self.weights = nn.Parameter(torch.zeros(*lead, hidden, outputs, **kw))

    # -- parameter vector [b, vec(Z), vec(W)] (SPEC §4) ------------------------------------
    @staticmethod
    def vector_size(inputs: int, hidden: int, outputs: int) -> int:
        return hidden * (1 + inputs + outputs)

    @staticmethod
    def bounds(
        inputs: int = 10,
        hidden: int = HIDDEN,
        outputs: int = 2,
        *,
        width: tuple[float, float] = WIDTH_RANGE,
        centre: tuple[float, float] = CENTRE_RANGE,
        weight: tuple[float, float] = WEIGHT_RANGE,
        dtype: torch.dtype = torch.float64,
    ) -> tuple[Tensor, Tensor]:
        """Box ``(lower [D], upper [D])`` over the parameter vector."""
        sizes = (hidden, hidden * inputs, hidden * outputs)
        ranges = (width, centre, weight)
        lower = torch.cat(
            [torch.full((s,), float(r[0]), dtype=dtype) for s, r in zip(sizes, ranges, strict=True)]
        )
        upper = torch.cat(
            [torch.full((s,), float(r[1]), dtype=dtype) for s, r in zip(sizes, ranges, strict=True)]
        )
        return lower, upper

    @staticmethod
    def split_vector(vector: Tensor, inputs: int, hidden: int, outputs: int) -> tuple[Tensor, ...]:
        """``[..., D] -> (widths [..., r], centres [..., r, p], weights [..., r, n])``."""
        expected = RBFNN.vector_size(inputs, hidden, outputs)
        if vector.shape[-1] != expected:
            raise ValueError(
                f"parameter vector has {vector.shape[-1]} entries, expected r(1+p+n) = {expected}"
            )
        lead = vector.shape[:-1]
        widths, centres, weights = vector.split((hidden, hidden * inputs, hidden * outputs), -1)
        return (
            widths,
            centres.reshape(*lead, hidden, inputs),
            weights.reshape(*lead, hidden, outputs),
        )

    @classmethod
    def from_vector(
        cls, vector: Tensor, inputs: int = 10, hidden: int = HIDDEN, outputs: int = 2, **kwargs: Any
    ) -> RBFNN:
        """A network (``vector [D]``) or a population (``vector [B, D]``) from parameter vectors."""
        if vector.dim() not in (1, 2):
            raise ValueError(
                f"parameter vector must be [D] or [B, D], got shape {tuple(vector.shape)}"
            )
        population = vector.shape[0] if vector.dim() == 2 else None
        net = cls(
            inputs,
            hidden,
            outputs,
            population=population,
            dtype=vector.dtype,
            device=vector.device,
            **kwargs,
        )
        widths, centres, weights = cls.split_vector(vector.detach(), inputs, hidden, outputs)
        with torch.no_grad():
            net.widths.copy_(widths)
            net.centres.copy_(centres)
            net.weights.copy_(weights)
        return net

    @classmethod
    def random(
        cls,
        inputs: int = 10,
        hidden: int = HIDDEN,
        outputs: int = 2,
        *,
        population: int | None = None,
        generator: torch.Generator | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        **kwargs: Any,
    ) -> RBFNN:
        """Uniform draw in the paper's ranges (the `nnbc` initialisation, eq. 36 text)."""
        lower, upper = cls.bounds(inputs, hidden, outputs, dtype=dtype)
        vector = in_box(population, lower, upper, generator).to(device)
        return cls.from_vector(vector, inputs, hidden, outputs, **kwargs)

    def to_vector(self) -> Tensor:
        """``[D]`` or ``[B, D]``; the inverse of :meth:`from_vector`."""
        lead = self.widths.shape[:-1]
        return torch.cat(
            (self.widths, self.centres.reshape(*lead, -1), self.weights.reshape(*lead, -1)), -1
        )

    def tiled(self, copies: int) -> RBFNN:
        """A population of ``copies`` blocks of this one's networks, block after block (network
        ``c·B + b`` is network b); a single network serves any batch, so it comes back as is."""
        if self.population is None or copies == 1:
            return self
        vectors = self.to_vector().detach().repeat(copies, 1)
        tiled = RBFNN.from_vector(
            vectors, self.inputs, self.hidden, self.outputs, width_floor=self.width_floor
        )
        return tiled.requires_grad_(self.weights.requires_grad)

    # -- evaluation -------------------------------------------------------------------------
    def features(self, x: Tensor) -> Tensor:
        """φ(x), eq. 4: ``[B?, ..., p] -> [B?, ..., r]``."""
        if x.shape[-1] != self.inputs:
            raise ValueError(f"RBFNN expects inputs [..., {self.inputs}], got {tuple(x.shape)}")
        return rbf_features(x, self.centres, self.widths, self.width_floor)

    def forward(self, x: Tensor) -> Tensor:
        """ŷ = Wᵀφ(x), eq. 19: ``[B?, ..., p] -> [B?, ..., n]``."""
        return rbf_output(self.features(x), self.weights)

    def extra_repr(self) -> str:
        pop = "" if self.population is None else f", population={self.population}"
        return f"inputs={self.inputs}, hidden={self.hidden}, outputs={self.outputs}{pop}"

    # -- checkpoints ------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, metadata: dict[str, Any] | None = None) -> None:
        """Write the network alone as a weights-only checkpoint, atomically (format
        ``arnac_torch.rbfnn`` version 1; :func:`arnac_torch.load_rbf` reads it). A run writes
        whole controllers instead (:func:`arnac_torch.save_controller`, version 2)."""
        try:  # JSON round trip: only plain data survives, so weights_only loading accepts it
            metadata = json.loads(json.dumps(metadata or {}))
        except TypeError as exc:
            raise ValueError(f"checkpoint metadata must be plain JSON-like data: {exc}") from None
        payload = {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "package_version": __version__,
            "shapes": {
                "inputs": self.inputs,
                "hidden": self.hidden,
                "outputs": self.outputs,
                "population": self.population,
            },
            "width_floor": self.width_floor,
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
            "metadata": metadata,
        }
        atomic_write_with(path, lambda handle: torch.save(payload, handle))
