"""Aggregation matrices (paper §5.4, Fig. 12; §6.1 stereo-to-light-field with [ZMD*06]).

Every output image is a convex combination of the sample images: output ``o`` is
``sum_i A[i, o] * image_i`` (renormalised over the samples where a pixel is defined). ``A`` is
``n_s x n_o`` and sparse; a :class:`~flowschema.plan.Plan` stores it in CSR form over samples
(``indptr`` (n_s + 1,), ``indices``, ``values``): row i lists the outputs sample i contributes to.

Values
    ``(nnz,)`` float64 when the domain has no ``wavelength`` dimension; ``(nnz, 3)`` float64 —
    one weight per linear RGB channel — when it has one. A wavelength sample's weight is the
    RGB tint :func:`planner.flow.aberration.wavelength_tint` of its wavelength times its other
    weights, so a sample rendered at the blue end contributes to the blue channel only. Each
    output's column sums to exactly 1 (to rounding) **per channel**, so a white image stays white.
    An entry is stored when any of its channels is non-zero.

Weights are separable: ``A[i, o] ∝ base(s_i) · time_o(s_i) · view_u_o(s_i) · view_v_o(s_i)
[· tint(s_i)]``, normalised per output (and channel). With ``t`` = a dimension's value mapped to
[-1, 1] through the domain's ``lo, hi`` (the identity for the standard domain):

``time``
    integrated over the shutter with a **box** (uniform over [-1, 1]) or **tent** (``1 - |t|``:
    the shutter centre weighs most, open and close weigh 0) shutter — the ``shutter`` argument —
    except for ``upsample`` frames, which always use their own frame tent (below).
``lens_u, lens_v``
    uniform over the unit disk of the aperture (samples are uniform on the disk already, see
    DESIGN.md); a sample outside the disk has weight 0.
``light_u, light_v``
    uniform over the light's parametrisation [-1, 1]².
``wavelength``
    the RGB tint: the CIE 1931 colour matching functions in linear Rec.709
    (:func:`planner.spectral.wavelength_rgb`, mean (1, 1, 1) over a uniform wavelength).
``view_u, view_v``
    a tent around the output's view position (the centre 0 when the output has none: a
    ``single`` image of a stereo / light-field domain, or ``view_v`` of a stereo pair). Its
    half-width is the output's view spacing (light fields) but never less than one **view grid
    cell**, so an output view between two grid lines interpolates them linearly and is never
    empty. At a grid line (where the sampler puts view samples) that means only the samples on
    that line carry weight: ``left`` uses exactly the samples at ``view_u = -1``.

View grid cell
    ``view_cell`` (a number, or ``{dim: number}``) in the units of the dimension, or, by default,
    taken from the samples themselves: the largest gap between consecutive distinct values of
    the dimension among the weighted samples, the domain ends ``lo, hi`` included (2/(G - 1) for G
    grid lines with both ends, 2/G for G cell-centred lines; larger for ragged sets, which
    widens the tent rather than leaving a view without samples).
Connection samples
    (paper §5.1: midpoints that only keep warps small) lie between view grid lines and must not
    blur a view: pass ``weight_mask`` (n_s,) bool, False for them. They get empty rows, and the
    grid cell is derived from the weighted samples only. Any sample may also end up with an
    empty row because every filter is 0 there.

Output kinds (``--outputs``, comma-combinable; :func:`parse_outputs`)
    ``single``
        'beauty': every dimension integrated as above.
    ``stereo``
        'left' at ``view_u = lo`` (-1) and 'right' at ``view_u = hi`` (+1), a tent of one grid
        cell each; lens, time, light and wavelength integrated within each eye (``stereo`` with
        depth of field is simply stereo in a domain with lens dimensions).
    ``lightfield:NxM``
        N x M views on the grid ``view_u_i = -1 + 2 i / (N - 1)`` (i < N) by ``view_v_j = -1 +
        2 j / (M - 1)`` (j < M; ``view_v = 0`` when M = 1), named ``view_<i>_<j>``. The
        inter-view antialiasing filter is a **separable tent** whose half-width is the view
        spacing (2 / (N - 1), 2 / (M - 1)), i.e. the linear B-spline = a box display prefilter one
        view spacing wide convolved with a box reconstruction of the same width. The tents of
        neighbouring views overlap and form a partition of unity over [-1, 1], so every sample
        contributes to some view (no sample is lost) and neighbouring views share samples. Of the
        Zwicker et al. 2006 resampling filter (display prefilter times reconstruction filter in
        ray space) this is the angular part only: A can weight whole sample images, not pixels,
        so the depth-dependent spatial part is not applied explicitly — averaging the views
        inside the support already blurs content in proportion to its disparity, which is what
        the prefilter does to content outside the display's depth of field.
    ``upsample:K``
        K in-between frames (Fig. 12: from the key frames at shutter open and close) at
        ``t_j = -1 + 2 (j + 1) / (K + 1)``, named ``frame_<j:04d>``, each with a tent shutter of
        half-width the frame spacing ``2 / (K + 1)`` (width twice the spacing: a 360° tent
        shutter). Frame j overlaps frames j ± 1 only; every support ends inside the shutter, and
        ``upsample:1`` equals ``single`` with a tent shutter.
    Combinations: ``single``, ``stereo`` and ``lightfield:NxM`` terms add their outputs (names
    must not repeat); ``upsample:K`` turns each of them into K frames (``frame_<j>`` for the
    beauty image, ``<name>_frame_<j>`` for the others, e.g. ``left_frame_0002``), so
    ``stereo,upsample:4`` is a stereo pair at 4 in-between times and ``lightfield:5x5,upsample:2``
    a light field at 2 times.

Every output's filter is written into its ``OutputSpec.params`` (view positions, spacings, frame
time and half-width), so a plan file says what its aggregation did. Float64 and deterministic.
"""

from __future__ import annotations

import re

import numpy as np
import scipy.sparse as sp

from flowschema.domain import SampleDomain
from flowschema.plan import OutputSpec
from planner.flow.aberration import wavelength_tint
from usd_plugin.errors import MinwarpError

SHUTTERS = ("box", "tent")
OUTPUT_KINDS = ("single", "stereo", "lightfield", "upsample")
VIEW_DIMS = ("view_u", "view_v")
CHANNELS = ("red", "green", "blue")

_EPS = 1e-9  # tolerance on the domain box and the unit disk, and the cut-off of a tent's tail
_FLAG = "--outputs"


# ----------------------------------------------------------------------------- parsing


def output_views(text: str) -> str:
    """Which view dimensions ``--outputs TEXT`` needs: 'none' | 'stereo' | 'lightfield'.

    For :func:`planner.domain.build_domain`. A light field with one row (``lightfield:Nx1``)
    needs ``view_u`` only ('stereo'). Syntax errors raise :class:`MinwarpError`.
    """
    terms = _parse_terms(text)
    views = "none"
    for kind, args in terms:
        if kind == "stereo" and views == "none":
            views = "stereo"
        if kind == "lightfield":
            views = "lightfield" if args[1] > 1 else ("stereo" if views == "none" else views)
    return views


def parse_outputs(text: str, domain: SampleDomain) -> tuple[OutputSpec, ...]:
    """The outputs of ``--outputs single|stereo|lightfield:NxM|upsample:K[,...]`` (see the module doc).

    Raises :class:`MinwarpError` naming the flag for bad syntax, repeated names, and outputs the
    domain cannot give (stereo needs ``view_u``; ``lightfield:NxM`` needs ``view_u`` and, if
    M > 1, ``view_v``; ``upsample:K`` needs ``time``).
    """
    terms = _parse_terms(text)
    names = set(domain.names)

    def need(dim: str, term: str, why: str) -> None:
        if dim not in names:
            have = ", ".join(domain.names) or "none"
            raise MinwarpError(f"{_FLAG} {text}: '{term}' needs the '{dim}' dimension ({why}); "
                               f"the domain has {have}")

    frames = None
    views: list[OutputSpec] = []
    for kind, args in terms:
        if kind == "single":
            views.append(OutputSpec("beauty", "single", {}))
        elif kind == "stereo":
            need("view_u", "stereo", "the flow was built without stereo views; run minwarp flow --views stereo")
            lo, hi = _range(domain, "view_u")
            views.append(OutputSpec("left", "stereo", {"eye": "left", "view_u": lo, "view_u_spacing": 0.0}))
            views.append(OutputSpec("right", "stereo", {"eye": "right", "view_u": hi, "view_u_spacing": 0.0}))
        elif kind == "lightfield":
            n, m = args
            term = f"lightfield:{n}x{m}"
            need("view_u", term, "the flow was built without view dimensions; run minwarp flow --views lightfield")
            if m > 1:
                need("view_v", term, "the flow was built without vertical views; run minwarp flow --views lightfield")
            us, du = _grid(*_range(domain, "view_u"), n)
            vs, dv = _grid(*_range(domain, "view_v"), m) if m > 1 else ([None], 0.0)
            for i, u in enumerate(us):
                for j, v in enumerate(vs):
                    params = {"i": i, "j": j, "n": n, "m": m, "view_u": u, "view_u_spacing": du}
                    if v is not None:
                        params.update(view_v=v, view_v_spacing=dv)
                    views.append(OutputSpec(f"view_{i}_{j}", "lightfield", params))
        elif kind == "upsample":
            need("time", f"upsample:{args[0]}", "the shot has no motion over the shutter")
            frames = args[0]
    if not views:
        views.append(OutputSpec("beauty", "single", {}))

    outputs = views
    if frames is not None:
        lo, hi = _range(domain, "time")
        spacing = (hi - lo) / (frames + 1)
        outputs = []
        for view in views:
            for j in range(frames):
                params = dict(view.params, frame=j, frames=frames, time=lo + spacing * (j + 1), time_halfwidth=spacing)
                if view.kind == "single":
                    outputs.append(OutputSpec(f"frame_{j:04d}", "upsample", params))
                else:
                    outputs.append(OutputSpec(f"{view.name}_frame_{j:04d}", view.kind, params))
    seen: set[str] = set()
    for o in outputs:
        if o.name in seen:
            raise MinwarpError(f"{_FLAG} {text}: output '{o.name}' is asked for twice")
        seen.add(o.name)
    return tuple(outputs)


_TERM = re.compile(r"^(single|stereo|lightfield:(\d+)x(\d+)|upsample:(\d+))$")


def _parse_terms(text: str) -> list[tuple[str, tuple[int, ...]]]:
    if not isinstance(text, str) or not text.strip():
        raise MinwarpError(f"{_FLAG}: empty; expected single|stereo|lightfield:NxM|upsample:K (comma-combinable)")
    terms: list[tuple[str, tuple[int, ...]]] = []
    for raw in text.split(","):
        term = raw.strip().lower()
        match = _TERM.match(term)
        if not match:
            raise MinwarpError(f"{_FLAG} {text}: cannot read '{raw.strip()}'; expected single, stereo, "
                               f"lightfield:NxM or upsample:K")
        kind = term.split(":")[0]
        if kind == "lightfield":
            args = (int(match.group(2)), int(match.group(3)))
            if args[0] < 2 or args[1] < 1:
                raise MinwarpError(f"{_FLAG} {text}: '{term}' needs N >= 2 views along view_u and M >= 1 "
                                   f"along view_v (for one view use single)")
        elif kind == "upsample":
            args = (int(match.group(4)),)
            if args[0] < 1:
                raise MinwarpError(f"{_FLAG} {text}: '{term}' needs K >= 1 frames")
        else:
            args = ()
        if any(k == kind for k, _ in terms) and kind in ("lightfield", "upsample"):
            raise MinwarpError(f"{_FLAG} {text}: at most one {kind} term")
        if (kind, args) in terms:
            raise MinwarpError(f"{_FLAG} {text}: '{term}' is given twice")
        terms.append((kind, args))
    return terms


def _range(domain: SampleDomain, dim: str) -> tuple[float, float]:
    if dim not in domain.names:
        return -1.0, 1.0
    k = domain.index(dim)
    return float(domain.lo[k]), float(domain.hi[k])


def _grid(lo: float, hi: float, n: int) -> tuple[list[float], float]:
    """n positions over [lo, hi] with both ends (n >= 2), and their spacing."""
    spacing = (hi - lo) / (n - 1)
    return [lo + spacing * i if i < n - 1 else hi for i in range(n)], spacing


# ----------------------------------------------------------------------------- the matrix


def aggregation_matrix(samples, domain: SampleDomain, outputs, shutter: str = "box", view_cell=None,
                       weight_mask=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A (n_s x n_o) for ``outputs`` (from :func:`parse_outputs`) as CSR over samples.

    ``samples`` (n_s, n_d) in ``domain`` order; ``shutter`` 'box' | 'tent' (the time filter of
    every output but ``upsample`` frames); ``view_cell`` the view grid cell (a number or
    ``{dim: number}``; default from the samples); ``weight_mask`` (n_s,) bool, False for samples
    that must not carry weight (connection samples). Returns ``(indptr (n_s + 1,) int64,
    indices (nnz,) int64, values)`` with values (nnz,) float64, or (nnz, 3) float64 RGB when the
    domain has ``wavelength``; indices are sorted within each row. Each column sums to 1 (per
    channel). Raises :class:`MinwarpError` when an output (or one of its channels) gets no
    sample weight.
    """
    s = np.asarray(samples, np.float64)
    if s.ndim != 2 or s.shape[1] != domain.n_d:
        raise ValueError(f"samples have shape {s.shape}, expected (n_s, {domain.n_d}) for {domain.names}")
    if shutter not in SHUTTERS:
        raise ValueError(f"shutter must be one of {SHUTTERS}, not {shutter!r}")
    outputs = tuple(outputs)
    n_s, n_o = s.shape[0], len(outputs)
    mask = np.ones(n_s, bool) if weight_mask is None else np.asarray(weight_mask, bool)
    if mask.shape != (n_s,):
        raise ValueError(f"weight_mask has shape {mask.shape}, expected ({n_s},)")
    # samples mapped to [-1, 1] per dimension
    lo, hi = np.asarray(domain.lo, np.float64), np.asarray(domain.hi, np.float64)
    x = (s - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
    col = {name: x[:, k] for k, name in enumerate(domain.names)}

    base = mask & np.all(np.abs(x) <= 1.0 + _EPS, axis=1)
    if "lens_u" in col and "lens_v" in col:
        base &= col["lens_u"] ** 2 + col["lens_v"] ** 2 <= 1.0 + _EPS
    cells = _view_cells(x, domain, base, view_cell)
    base = base.astype(np.float64)
    if "time" in col and shutter == "tent":
        base *= _tent(col["time"], 0.0, 1.0)
    tint = wavelength_tint(col["wavelength"]) if "wavelength" in col else None

    cache: dict[tuple, np.ndarray] = {}

    def factor(dim: str, centre: float, half: float) -> np.ndarray:
        key = (dim, centre, half)
        if key not in cache:
            cache[key] = np.flatnonzero(_tent(col[dim], centre, half) > 0.0)
        return cache[key]

    rows, cols, vals = [], [], []
    base_rows = np.flatnonzero(base > 0.0)
    for o, out in enumerate(outputs):
        filters = _filters(out, domain, cells)
        idx = base_rows
        for dim, centre, half in filters:  # narrow the candidates with each (cached) support
            idx = np.intersect1d(idx, factor(dim, centre, half), assume_unique=True)
        w = base[idx].copy()
        for dim, centre, half in filters:
            w *= _tent(col[dim][idx], centre, half)
        if tint is not None:
            w = w[:, None] * tint[idx]
            keep = np.any(w > 0.0, axis=1)
        else:
            keep = w > 0.0
        idx, w = idx[keep], w[keep]
        total = w.sum(axis=0)
        if np.any(total <= 0.0):
            raise MinwarpError(_empty_message(out, filters, domain, tint is not None, total))
        rows.append(idx)
        cols.append(np.full(idx.size, o, np.int64))
        vals.append(w / total)

    rows_a = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols_a = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    shape_v = (0, 3) if tint is not None else (0,)
    vals_a = np.concatenate(vals) if vals else np.zeros(shape_v)
    # scipy orders the entries into CSR; its data carries each entry's position so that
    # per-channel values follow (and explicit zeros in one channel are kept)
    order = sp.coo_matrix((np.arange(1, rows_a.size + 1, dtype=np.int64), (rows_a, cols_a)), shape=(n_s, n_o)).tocsr()
    order.sum_duplicates()
    order.sort_indices()
    values = vals_a[order.data - 1]
    return order.indptr.astype(np.int64), order.indices.astype(np.int64), np.ascontiguousarray(values, np.float64)


def aggregation_csr(aggregation, n_outputs: int) -> list[sp.csr_matrix]:
    """The CSR triple as scipy matrices (n_s x n_o): one, or three (R, G, B) for RGB values."""
    indptr, indices, values = (np.asarray(a) for a in aggregation)
    n_s = indptr.size - 1
    chans = [values] if values.ndim == 1 else [values[:, c] for c in range(values.shape[1])]
    return [sp.csr_matrix((v, indices, indptr), shape=(n_s, n_outputs)) for v in chans]


def aggregate(aggregation, images, n_outputs: int, defined=None) -> np.ndarray:
    """Reference aggregation (paper §5.4): (n_s, ..., 3) sample images → (n_o, ..., 3) outputs.

    ``defined`` (n_s, ...) bool marks pixels a sample image has (disocclusions are undefined);
    outputs are renormalised over the defined samples, and are 0 where no sample is defined.
    Float64. For tests and small plans; the runtime does the same on the GPU.
    """
    images = np.asarray(images, np.float64)
    n_s = images.shape[0]
    flat = images.reshape(n_s, -1, images.shape[-1])
    ok = np.ones(flat.shape[:2], np.float64) if defined is None else np.asarray(defined, np.float64).reshape(n_s, -1)
    mats = aggregation_csr(aggregation, n_outputs)
    out = np.zeros((n_outputs,) + flat.shape[1:])
    for c in range(flat.shape[-1]):
        at = mats[c if len(mats) > 1 else 0].T.tocsr()
        num = at @ (flat[:, :, c] * ok)
        den = at @ ok
        with np.errstate(invalid="ignore", divide="ignore"):
            out[:, :, c] = np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), 0.0)
    return out.reshape((n_outputs,) + images.shape[1:])


# ----------------------------------------------------------------------------- helpers


def _tent(v: np.ndarray, centre: float, half: float) -> np.ndarray:
    """max(0, 1 - |v - centre| / half), with tails below _EPS cut to 0 (grid lines one half-width
    away get exactly 0 despite rounding)."""
    w = 1.0 - np.abs(np.asarray(v, np.float64) - centre) / half
    return np.where(w > _EPS, w, 0.0)


def _view_cells(x: np.ndarray, domain: SampleDomain, weighted: np.ndarray, view_cell) -> dict[str, float]:
    """Grid cell per view dimension in [-1, 1] units (see the module doc)."""
    cells: dict[str, float] = {}
    for dim in VIEW_DIMS:
        if dim not in domain.names:
            continue
        k = domain.index(dim)
        scale = 0.5 * (domain.hi[k] - domain.lo[k])
        given = view_cell.get(dim) if isinstance(view_cell, dict) else view_cell
        if given is not None:
            if not given > 0:
                raise ValueError(f"view_cell for {dim} must be > 0, not {given}")
            cells[dim] = float(given) / scale
            continue
        values = np.unique(np.concatenate([np.round(x[weighted, k], 9), [-1.0, 1.0]]))
        cells[dim] = float(np.max(np.diff(values)))
    return cells


def _filters(out: OutputSpec, domain: SampleDomain, cells: dict[str, float]) -> list[tuple[str, float, float]]:
    """The tents (dimension, centre, half-width) of an output, in [-1, 1] units."""
    if out.kind not in OUTPUT_KINDS:
        raise MinwarpError(f"output '{out.name}' has unknown kind '{out.kind}'; expected one of {OUTPUT_KINDS}")
    p = out.params
    filters: list[tuple[str, float, float]] = []
    names = set(domain.names)
    for dim in VIEW_DIMS:
        if dim in p and dim not in names:
            raise MinwarpError(f"output '{out.name}' needs the '{dim}' dimension; the domain has {', '.join(domain.names)}")
        if dim not in names:
            continue
        lo, hi = _range(domain, dim)
        scale = 0.5 * (hi - lo)
        centre = (float(p[dim]) - 0.5 * (lo + hi)) / scale if dim in p else 0.0
        half = max(float(p.get(dim + "_spacing", 0.0)) / scale, cells[dim])
        filters.append((dim, centre, half))
    if "time" in p:
        if "time" not in names:
            raise MinwarpError(f"output '{out.name}' needs the 'time' dimension; the domain has {', '.join(domain.names)}")
        lo, hi = _range(domain, "time")
        scale = 0.5 * (hi - lo)
        filters.append(("time", (float(p["time"]) - 0.5 * (lo + hi)) / scale, float(p["time_halfwidth"]) / scale))
    return filters


def _empty_message(out: OutputSpec, filters, domain: SampleDomain, rgb: bool, total) -> str:
    where = ", ".join(f"{dim} within {c:+.4g} ± {h:.4g}" for dim, c, h in filters) or "the domain"
    what = f"output '{out.name}'"
    if rgb:
        missing = [CHANNELS[c] for c in range(3) if not total[c] > 0.0]
        what += f" ({'/'.join(missing)} channel)"
    return (f"{_FLAG}: {what} gets no sample weight: no weighted sample lies in {where} "
            f"(in [-1, 1] units of {', '.join(domain.names)}); the plan's samples do not cover this output")
