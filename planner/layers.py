"""The LDI layers a shot needs (paper §3.1 and §5.3.3: an LDI holds what the samples can reveal).

``--layers`` is an upper bound: the root LDI is rendered with up to that many surfaces per ray
and its flow model fitted, then only the layers that some sample of the domain can reveal are
kept. A texel of layer k >= 1 at pixel x is hidden at the root behind layer k - 1 (and the
layers before it). It can appear at another sample only where the surface in front of it moves
away from x relative to it, and only near an edge of that front surface: so it is *revealable*
when the distance from x to the nearest edge of layer k - 1 (a covered texel next to an empty
one, another object, or a depth jump over :data:`EDGE_DEPTH_JUMP`) is at most the largest
relative screen motion between layers k - 1 and k at x over the flow model's pilot samples
(the flow bounds of the plan, paper Eq. 2, grow from the same offsets), times
:data:`MOTION_SLACK`, plus :data:`EDGE_SLACK_PX`, and that motion exceeds
:data:`MIN_REVEAL_MOTION_PX` (layers that move together never uncover each other). A texel behind a partly covered one
(sub-pixel coverage alpha < 1, :mod:`planner.ldi_aa`) shows through it at every sample and
counts as revealable too.

The budget is the smallest L such that no layer at or behind L has more than
:data:`REVEAL_FRACTION` of the frame's pixels revealable (at least one texel); layers are kept
front to back, so a needed layer keeps every layer before it. When layers are dropped, the kept
LDI says ``max_layers = L``, so a pixel with L surfaces does not count as one whose ray escapes
to the environment (:attr:`flowschema.ldi.Ldi.max_layers`, :mod:`gpu.executor`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from flowschema.flow import FlowModel
from flowschema.ldi import Ldi

#: a layer is kept when more than this fraction of the frame's pixels of it (or of a layer behind) is revealable
REVEAL_FRACTION = 2.0e-4
#: relative depth jump between 4-neighbours of one layer that makes an occlusion edge
EDGE_DEPTH_JUMP = 0.05
#: factor on the pilots' largest relative motion (the domain between pilots can move a little farther)
MOTION_SLACK = 1.25
#: pixels added to the reach of a front surface's edge (its sub-pixel position and the search's refinement)
EDGE_SLACK_PX = 1.0
#: relative motion (pixels) below which a front surface never uncovers what is behind it
MIN_REVEAL_MOTION_PX = 0.1


@dataclass
class LayerChoice:
    """What :func:`choose_layers` measured: per rendered layer k the covered texels, the revealable
    ones, and the largest relative motion (pixels) between layers k - 1 and k; the budget asked
    (``--layers``) and the layers kept."""

    budget: int
    kept: int
    texels: list[int]
    revealable: list[int]
    motion_px: list[float]
    threshold: int

    def reasons(self) -> list[str]:
        """One line per rendered layer: kept or dropped, and why."""
        out = ["layer0: kept (the root image)"]
        for k in range(1, len(self.texels)):
            what = "kept" if k < self.kept else "dropped"
            out.append(f"layer{k}: {what}: {self.revealable[k]} of {self.texels[k]} texels revealable "
                       f"(relative motion up to {self.motion_px[k]:.1f} px; a layer is kept from {self.threshold})")
        return out

    def message(self) -> str:
        dropped = len(self.texels) - self.kept
        tail = f", {dropped} dropped (nothing the samples can reveal or that shows through)" if dropped else ""
        return (f"layers: {self.kept} kept of {len(self.texels)} rendered (--layers {self.budget}){tail}; "
                f"revealable texels per layer {self.revealable}")

    def as_extra(self) -> dict:
        """JSON-able record for ``Ldi.extra["layer_choice"]`` (``minwarp info`` prints it)."""
        return {"budget": self.budget, "kept": self.kept, "texels": self.texels, "revealable": self.revealable,
                "motion_px": [round(m, 3) for m in self.motion_px], "threshold": self.threshold,
                "reasons": self.reasons()}


def choose_layers(ldi: Ldi, model: FlowModel, budget: int, fraction: float = REVEAL_FRACTION) -> LayerChoice:
    """Measure depth complexity and revealable texels of ``ldi`` under ``model`` (module docstring)."""
    n = ldi.layer_count
    surface = _surface_flow_layers(model, n)
    cov = ldi.coverage
    w_frame, h_frame = ldi.frame_size
    threshold = max(1, int(np.ceil(fraction * w_frame * h_frame)))
    texels = [int(cov[k].sum()) for k in range(n)]
    revealable, motion = [texels[0]], [0.0]
    for k in range(1, n):
        rel = _relative_motion(model, surface[k - 1], surface[k]) if surface[k] >= 0 and surface[k - 1] >= 0 else None
        through = cov[k] & (ldi.alpha[k - 1] < 1.0)  # seen through a partly covered texel in front
        if rel is None:  # no flow for one of them: nothing known moves, keep what is covered
            revealable.append(texels[k])
            motion.append(float("inf"))
            continue
        reach = MOTION_SLACK * rel + EDGE_SLACK_PX
        dist = ndimage.distance_transform_edt(~_edges(ldi, k - 1))
        revealable.append(int((through | cov[k] & (rel > MIN_REVEAL_MOTION_PX) & (dist <= reach)).sum()))
        motion.append(float(rel[cov[k]].max(initial=0.0)))
    kept = 1
    for k in range(n - 1, 0, -1):
        if revealable[k] >= threshold:
            kept = k + 1
            break
    return LayerChoice(int(budget), kept, texels, revealable, motion, threshold)


def keep_layers(ldi: Ldi, model: FlowModel, choice: LayerChoice) -> tuple[Ldi, FlowModel]:
    """``ldi`` and ``model`` with only the first ``choice.kept`` LDI layers (and their shadow
    flow layers); ``extra`` records the choice and, when layers were dropped, ``max_layers``."""
    n = choice.kept
    extra = dict(ldi.extra, layer_choice=choice.as_extra())
    if n >= ldi.layer_count:
        return dataclasses.replace(ldi, extra=extra), model
    extra["max_layers"] = n
    cut = {name: getattr(ldi, name)[:n] for name in ("color", "depth", "position", "normal", "albedo", "object_id",
                                                      "prim_id", "bary", "irradiance", "visibility", "alpha")}
    ldi = dataclasses.replace(ldi, **cut, extra=extra)
    keep = [f for f, src in enumerate(model.layer_sources) if int(str(src).split(":")[1]) < n]
    model = dataclasses.replace(model, root=model.root[keep], weights=model.weights[keep], valid=model.valid[keep],
                                layer_sources=tuple(model.layer_sources[f] for f in keep))
    return ldi, model


def _surface_flow_layers(model: FlowModel, n: int) -> list[int]:
    """Flow layer of every LDI surface layer (-1: none)."""
    out = [-1] * n
    for f, src in enumerate(model.layer_sources):
        parts = str(src).split(":")
        if parts[0] == "surface" and int(parts[1]) < n:
            out[int(parts[1])] = f
    return out


def _relative_motion(model: FlowModel, front: int, back: int) -> np.ndarray:
    """(H, W) float64 largest screen distance (pixels) between the pilot offsets of two flow layers."""
    d = model.weights[front, ..., :2].astype(np.float64) - model.weights[back, ..., :2].astype(np.float64)
    return np.sqrt((d * d).sum(axis=-1)).max(axis=-1, initial=0.0)


def _edges(ldi: Ldi, k: int) -> np.ndarray:
    """(H, W) bool: covered texels of layer k on an occlusion edge (module docstring)."""
    cov = ldi.coverage[k]
    depth = np.where(cov, ldi.depth[k], np.inf).astype(np.float64)
    obj = ldi.object_id[k]
    edge = np.zeros(cov.shape, bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        da, db = depth[tuple(a)], depth[tuple(b)]
        with np.errstate(invalid="ignore"):
            jump = (cov[tuple(a)] != cov[tuple(b)]) | (obj[tuple(a)] != obj[tuple(b)]) | (
                np.abs(da - db) > EDGE_DEPTH_JUMP * np.minimum(da, db))
        edge[tuple(a)] |= jump
        edge[tuple(b)] |= jump
    return edge & cov
