"""The lane model: one hidden Markov model of the ego lane, the GNSS offset and the
camera's persistent error, online and offline (pure NumPy).

The hidden state of a step is ``(camera mode c, receiver hypothesis g, offset cell z,
lane j)``:

* ``j``: a lane of the matched carriageway, counted from the left in the direction of
  travel;
* ``z``: the slowly varying lateral part of the GNSS error (multipath, atmosphere, the
  receiver's own filter), in units of its stationary sigma, on a grid of
  ``gnss_offset_cells`` points over ``±gnss_offset_span`` (:func:`offset_grid`);
* ``g``: what kind of receiver this is (:func:`error_hypotheses`): one whose error is
  the offset plus white noise, at a scale of ``gnss_scale_factors`` up to 1 (a receiver
  that states 2.5 m while it is good to 1.25 m has scale 0.5), or one whose error is
  white only (prior ``gnss_white_prior``), at every scale (2: it states half its true
  error); scale priors ``gnss_scale_prior``. Fixed for a drive: it is a property of the
  receiver, not of the moment. Together with the outlier share this makes the GNSS term
  robust to a stated accuracy that is off by 2x either way;
* ``c``: what the camera's likelihood is of (:data:`CAMERA_MODES`, ``camera_modes``):
  ``locked``, the true lane; ``left`` / ``right``, the lane next to it on that side (the
  camera is one lane off, as it is for stretches of a drive: one scene, one road, one
  misjudged lane line); ``flat``, no lane. A Markov chain with stationary weights
  ``camera_mode_prior`` and time constant ``camera_mode_tau_s``
  (:func:`camera_mode_log_transition`).

``c`` and ``g`` share the state's first axis, ``s = c G + g`` (:func:`hypothesis_log_prior`),
so that arrays of a step are ``(S, B, L)``: hypotheses, offset cells, lanes.

Why the offset and the camera mode are state: thirty fixes that share one offset are
one piece of evidence, not thirty, and thirty frames of one scene that the camera reads
one lane off are one mistake, not thirty. A filter that takes either as independent
grows certain of the lane the lasting error points to. With only the offset in the state
(``camera_modes = ("locked",)``) the fixes' lasting disagreement counts once and the
camera's every frame: a camera that is consistently one lane off then outvotes right
fixes (``lanenav bench fusion``: 5.5 points lost offline at σ = 1 m on training maps).
With both, each source's lasting error counts once, and which source is off is decided
by the priors and by what each says when the other changes (a lane change, a merge, a
stretch where the camera is unsure).

The service (one forward step per request, the joint posterior travelling in the track
token) and the batch path (forward-backward over a whole drive) use this one
module, so that they cannot disagree.

Emission of one step (:func:`log_emission`), the product of two independent sources:

* the **camera**: a likelihood ``f`` over the lanes computed outside ``mapmatch`` (the
  two heads fused over the map's lane count and calibrated, see ``model.calibration``),
  floored by ``camera_floor`` so that no frame can make a lane impossible, then read
  according to the camera mode (:func:`camera_mode_terms`): ``f_j`` when locked,
  ``f_{j-1}`` / ``f_{j+1}`` when one lane off to the left / right, the mean of ``f`` where
  a mode says nothing of lane ``j`` (flat, or no lane on that side): the likelihood of an
  answer unrelated to the lane, on the same scale. Uniform when a step has no frame; it
  does not depend on ``g`` or ``z``;
* the **GNSS lateral term**: the signed lateral offset ``d_j`` of the raw fix from lane
  ``j``'s centreline (:func:`lane_offsets_m`) less the offset ``b = c_g sigma_b z``,
  under a Gaussian of the white sigma ``c_g sigma_w``, mixed with a uniform outlier
  density over the carriageway's width (share ``gnss_outlier_share``: errors no Gaussian
  explains). ``sigma = max(c_g gnss_radius_to_sigma accuracy_m, gnss_sigma_floor_m)`` is
  the per-axis sigma of the whole error; ``sigma_b^2 = share_g sigma^2`` is its slowly
  varying part and ``sigma_w^2 = (1 - share_g) sigma^2`` the white part, ``share_g`` the
  hypothesis' offset share (``gnss_offset_share``, or 0 for a white receiver).

  Accuracy convention: ``accuracy_m`` is the **68 % horizontal radius**, as phone
  platforms report it (Android ``Location.getAccuracy``, iOS ``horizontalAccuracy``). For
  a circular Gaussian of per-axis sigma ``s``, ``P(r <= R) = 1 - exp(-R^2 / 2 s^2)``, so
  the 68 % radius is ``R = s * sqrt(-2 ln 0.32) = 1.5096 s`` and
  ``gnss_radius_to_sigma = 1 / 1.5096``. The floor keeps receivers that state
  centimetres (or lie) from overruling the camera on a map that is itself only good to
  decimetres.

Transition between two steps ``dt_s`` apart, the product of four independent parts:

* the **receiver hypothesis** stays;
* the **camera mode** stays with probability ``exp(-dt_s / camera_mode_tau_s)`` and is
  otherwise drawn afresh from ``camera_mode_prior``;
* the **offset** is a first-order Gauss-Markov process (:func:`offset_log_transition`):
  ``z' = a z + sqrt(1 - a^2) n``, ``a = exp(-dt_s / gnss_offset_tau_s) cos(dpsi)``,
  ``n ~ N(0, 1)``, discretised on the grid (rows renormalised). ``dpsi`` is the turn of
  the travel direction between the steps: the offset is the lateral component of a 2-D
  error, so after a quarter turn it is the old along-track component, of which the
  model knew nothing, and after a U-turn it changes sign;
* the **lane** (:func:`log_transition`): the vehicle crosses ``k`` lane boundaries with
  probability ``Poisson(k; dt_s / lane_change_tau_s)`` truncated to ``k <= k_max`` and
  renormalised, each side equally likely. ``k_max`` bounds lane changes by time and
  travel (:func:`max_lane_changes`): a change takes at least ``lane_change_min_s``
  seconds and ``lane_change_min_m`` metres of forward travel, so at normal speed no more
  than one lane in about two seconds, and none while standing; and never more than the
  carriageways have lanes (a gap of years between two fixes allocates nothing more).
  Crossing a boundary the map marks as not crossable (``LaneInfo.can_change_left/right``
  of the current carriageway) is multiplied by ``forbidden_factor`` (small, not zero:
  maps and matches can be wrong). Which lane of the current carriageway continues a lane
  of the previous one comes from the lane graph: the same lane id, or a successor within
  ``max_hops`` steps, so lane counts change at merges and splits; lanes without a
  continuation (a lane that ends) are placed by their nearest neighbour that has one.
  When no lane of the previous carriageway continues so, its lanes continue through
  their siblings, the other successors of their predecessors (:func:`_continuations`): a
  fix matched onto the connector of another turn at a junction, whose successors lead
  elsewhere, is followed by fixes on the road its sibling connector enters (only where
  the siblings name one lane of it: a fan into every lane says nothing of which).
  Carriageways that the graph does not link even so get a uniform lane transition (the
  offset, the scale and the camera mode still carry over: they belong to the receiver
  and the camera, online and offline alike). A share ``jump`` of every row is spread
  over all lanes so that a wrong match can never dead-end the chain.

A slow drift of the fixes across a lane line reads as offset drift, while a lane change
(a few metres in a few seconds) does not.

Without the offset (``gnss_offset_share = 0``, one cell), with one scale (``(1.0,)``) and
the camera always locked (``("locked",)``) the model is the independent-fix lane HMM it
replaced, arithmetic for arithmetic (a test checks it), and the service's default
(``service/settings.py``). The offset, the scales and the camera modes together
(``service.batch.autolabel.LANE_MODELS["camera"]``) beat it on drives over the training
maps where they were chosen, but not on the reserved maps, and cost several times v1's
decode time (``docs/BENCHMARKS.md``, "Lane model v2: the camera's persistent error" and
its "Session 4" decode times), so the settings turn them on and the defaults leave them
off.

Offline (:meth:`LaneModel.decode`): forward-backward over the joint gives each step's lane
posterior; the lane answered is its maximum. A chain without any frame is decoded with
the camera mode summed out beforehand (it then keeps its prior at every step, so the
posteriors are the same at 1/C of the work). Viterbi over the joint is computed too, but
its single best path commits to one offset history and answers worse (see
:class:`DecodedChain`). The recursions run step by step on each step's small arrays, the
offset and mode transitions as matrix products; Viterbi keeps only maxima and recomputes
the arguments along the one path it traces back (:func:`viterbi`).

The online step (:meth:`LaneModel.step`) is exactly the forward recursion of the offline
filter: the same emission and transition arrays, normalised at every step.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapmatch.nogc import no_cyclic_gc
from mapmatch.types import RADIUS68_PER_SIGMA  # noqa: F401  (re-exported; defined with GnssFix)

#: Most lanes a state array may span (a token or a map asking for more is refused).
MAX_STATE_LANES = 64

#: What the camera's lane likelihood says of the true lane ``j`` in each camera mode
#: (:func:`camera_mode_terms`): ``locked`` it is the likelihood of ``j``; ``flat`` it says
#: nothing about ``j`` (its value is that of a lane drawn at random: the mean); ``left`` /
#: ``right`` it is the likelihood of the lane next to ``j`` on that side (the camera is
#: one lane off; the mean where there is no such lane). The value is the lane shift, None
#: for ``flat``.
CAMERA_MODES: dict[str, int | None] = {"locked": 0, "flat": None, "left": -1, "right": 1}


@dataclass(frozen=True, slots=True)
class LaneModelParams:
    """Every number of the lane model (see the module docstring). No defaults here: the
    service's settings are their one home (``service.settings.Settings``)."""

    lane_change_tau_s: float
    lane_change_min_s: float
    lane_change_min_m: float
    forbidden_factor: float
    jump: float
    camera_floor: float
    gnss_radius_to_sigma: float
    gnss_sigma_floor_m: float
    gnss_outlier_share: float
    max_hops: int
    gnss_offset_share: float
    gnss_offset_tau_s: float
    gnss_offset_cells: int
    gnss_offset_span: float
    gnss_scale_factors: tuple[float, ...]
    gnss_scale_prior: tuple[float, ...]
    gnss_white_prior: float
    camera_modes: tuple[str, ...]
    camera_mode_prior: tuple[float, ...]
    camera_mode_tau_s: float

    def __post_init__(self) -> None:
        for name in (
            "lane_change_tau_s",
            "lane_change_min_s",
            "gnss_radius_to_sigma",
            "gnss_offset_tau_s",
            "gnss_offset_span",
            "camera_mode_tau_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("lane_change_min_m", "gnss_sigma_floor_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in (
            "forbidden_factor",
            "jump",
            "camera_floor",
            "gnss_outlier_share",
            "gnss_offset_share",
            "gnss_white_prior",
        ):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        if self.max_hops < 0:
            raise ValueError(f"max_hops must be >= 0, got {self.max_hops}")
        if not (1 <= self.gnss_offset_cells <= 101 and self.gnss_offset_cells % 2 == 1):
            raise ValueError(
                f"gnss_offset_cells must be odd in 1..101, got {self.gnss_offset_cells}"
            )
        scales, prior = tuple(self.gnss_scale_factors), tuple(self.gnss_scale_prior)
        if not 1 <= len(scales) <= 9 or any(not (0 < c < 100) for c in scales):
            raise ValueError(f"gnss_scale_factors must be 1..9 values in (0, 100), got {scales}")
        if len(prior) != len(scales) or any(not (p > 0) for p in prior):
            raise ValueError(
                f"gnss_scale_prior must be {len(scales)} positive weights, got {prior}"
            )
        object.__setattr__(self, "gnss_scale_factors", tuple(float(c) for c in scales))
        object.__setattr__(self, "gnss_scale_prior", tuple(float(p) for p in prior))
        modes, mode_prior = tuple(self.camera_modes), tuple(self.camera_mode_prior)
        if (
            not 1 <= len(modes) <= len(CAMERA_MODES)
            or len(set(modes)) != len(modes)
            or any(m not in CAMERA_MODES for m in modes)
            or "locked" not in modes
        ):
            raise ValueError(
                f"camera_modes must be distinct names of {', '.join(CAMERA_MODES)} "
                f"including locked, got {modes}"
            )
        if len(mode_prior) != len(modes) or any(not (0 < p < math.inf) for p in mode_prior):
            raise ValueError(
                f"camera_mode_prior must be {len(modes)} positive weights, got {mode_prior}"
            )
        object.__setattr__(self, "camera_modes", tuple(str(m) for m in modes))
        object.__setattr__(self, "camera_mode_prior", tuple(float(p) for p in mode_prior))

    @property
    def state_shape_cells(self) -> tuple[int, int]:
        """``(S, B)``: hypotheses (camera modes x receiver hypotheses) and offset cells of
        every lane's state."""
        return len(self.camera_modes) * len(error_hypotheses(self)), self.gnss_offset_cells


@dataclass(frozen=True, slots=True)
class LaneObservation:
    """What one step knows about the lanes of its carriageway.

    ``lanes``: ``LaneInfo``-like (``id``, ``width_m``, ``can_change_left``,
    ``can_change_right``), left to right. ``nearest_lane_index`` / ``lateral_offset_m``:
    the lane the raw fix lies in and its signed offset from that lane's centreline
    (> 0: left), as in ``RoadMatch``. ``accuracy_m``: the fix's 68 % horizontal radius.
    ``camera_likelihood``: ``(len(lanes),)`` non-negative, or None (no frame).
    ``t_s``: time of the step; ``speed_mps``: speed over ground if known;
    ``heading_deg``: travel direction of the carriageway at the fix (clockwise from
    north), None when unknown (the offset then keeps its axis).
    """

    lanes: tuple[Any, ...]
    nearest_lane_index: int
    lateral_offset_m: float
    accuracy_m: float
    t_s: float
    camera_likelihood: tuple[float, ...] | None = None
    speed_mps: float | None = None
    heading_deg: float | None = None

    @property
    def lane_ids(self) -> tuple[str, ...]:
        return tuple(str(lane.id) for lane in self.lanes)

    @classmethod
    def from_match(
        cls,
        match: Any,
        accuracy_m: float,
        t_s: float,
        camera_likelihood: Sequence[float] | None = None,
        speed_mps: float | None = None,
    ) -> LaneObservation:
        """From a ``RoadMatch`` of the fix."""
        cam = None
        if camera_likelihood is not None:
            cam = tuple(float(x) for x in camera_likelihood)
            if len(cam) != len(match.lanes):
                raise ValueError(
                    f"camera likelihood has {len(cam)} lanes, the road {len(match.lanes)}"
                )
        heading = getattr(match, "heading_deg", None)
        return cls(
            lanes=tuple(match.lanes),
            nearest_lane_index=int(match.nearest_lane_index),
            lateral_offset_m=float(match.lateral_offset_m),
            accuracy_m=float(accuracy_m),
            t_s=float(t_s),
            camera_likelihood=cam,
            speed_mps=None if speed_mps is None else float(speed_mps),
            heading_deg=None if heading is None else float(heading),
        )


@dataclass(frozen=True, slots=True)
class StepTransition:
    """Log transition between two steps, in its independent factors: ``lane``
    ``(L_a, L_b)``, ``offset`` ``(B, B)`` and ``mode`` ``(C, C)`` of the camera modes
    (the receiver hypothesis stays).

    ``lane_p`` / ``offset_p`` / ``mode_p``: the same in probability, computed once (a
    drive's steps share transitions: :meth:`LaneModel.transition` caches them).
    ``offset_stays`` / ``mode_stays``: that factor is exactly ``log 1`` on one cell (no
    offset, one camera mode), so the recursions may skip it without changing a bit."""

    lane: np.ndarray
    offset: np.ndarray
    mode: np.ndarray = dataclasses.field(default_factory=lambda: _ONE_CELL)
    lane_p: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    offset_p: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    mode_p: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    offset_stays: bool = dataclasses.field(init=False, repr=False, compare=False)
    mode_stays: bool = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "lane_p", np.exp(self.lane))
        object.__setattr__(self, "offset_p", np.exp(self.offset))
        object.__setattr__(self, "mode_p", np.exp(self.mode))
        object.__setattr__(self, "offset_stays", _is_log_one(self.offset))
        object.__setattr__(self, "mode_stays", _is_log_one(self.mode))


def _is_log_one(a: np.ndarray) -> bool:
    return np.shape(a) == (1, 1) and float(a[0, 0]) == 0.0


@dataclass(frozen=True, slots=True)
class DecodedChain:
    """Offline decode of a chain of observations.

    ``path`` (T,): the lane answered at each step, the maximum of its smoothed lane
    posterior (the decision that maximises the expected number of steps in the right
    lane). ``viterbi_path`` (T,): the lanes of the single most probable joint path; with
    the offset in the state that path follows one offset history and is the worse lane
    answer (``lanenav bench lanes`` measured it below nearest-lane snapping on white
    error at 10 Hz), so it is kept for inspection only. ``smoothed`` / ``filtered``: one
    lane posterior per step (forward-backward / forward only, each summing to 1, the
    receiver hypothesis and the offset summed out). ``offset_m``: the smoothed posterior
    mean of the lateral GNSS offset per step (metres, > 0: the fix lies left of where the
    vehicle is). ``log_evidence``: ``log P(observations)``.
    """

    path: tuple[int, ...]
    smoothed: tuple[np.ndarray, ...]
    filtered: tuple[np.ndarray, ...]
    log_evidence: float
    offset_m: tuple[float, ...] = ()
    viterbi_path: tuple[int, ...] = ()


#: The transition of a one-cell factor (no offset in the state, one camera mode): log 1.
_ONE_CELL = np.zeros((1, 1))
_ONE_CELL.setflags(write=False)


# ------------------------------------------------------------------ geometry and terms


def lane_offsets_m(
    widths_m: Sequence[float], nearest_index: int, lateral_offset_m: float
) -> np.ndarray:
    """Signed lateral offset ``(L,)`` of the raw fix from each lane's centreline, metres.

    ``lateral_offset_m`` is the fix's offset from the centre of lane ``nearest_index``
    (> 0: left of the travel direction); lanes are ordered left to right. Snapping onto
    lane ``j`` moves the fix by about ``-offsets[j]`` (> 0: to the left).
    """
    w = np.asarray(widths_m, dtype=np.float64)
    centres = np.cumsum(w) - w / 2.0  # metres right of the left edge
    return lateral_offset_m + (centres - centres[nearest_index])


def gnss_sigma_m(accuracy_m: float, params: LaneModelParams, scale: float = 1.0) -> float:
    """Per-axis sigma of the whole fix error from its stated 68 % radius times ``scale``,
    floored."""
    return max(scale * params.gnss_radius_to_sigma * float(accuracy_m), params.gnss_sigma_floor_m)


def offset_grid(params: LaneModelParams) -> np.ndarray:
    """``(B,)`` offset cells in units of the offset's stationary sigma (0 alone for one
    cell)."""
    b = params.gnss_offset_cells
    return (
        np.linspace(-params.gnss_offset_span, params.gnss_offset_span, b) if b > 1 else np.zeros(1)
    )


def offset_log_prior(params: LaneModelParams) -> np.ndarray:
    """``(B,)`` stationary distribution of the offset on the grid, ``N(0, 1)`` (interval
    masses, as :func:`offset_log_transition` after a long time)."""
    return offset_log_transition(math.inf, 0.0, params)[0]


@functools.lru_cache(maxsize=64)  # params are frozen: one computation per settings
def error_hypotheses(params: LaneModelParams) -> tuple[tuple[float, float, float], ...]:
    """The receiver hypotheses ``s``: ``(scale factor, offset share, prior weight)``.

    With the offset (share ``gnss_offset_share``): the scales of ``gnss_scale_factors``
    up to 1. With ``gnss_white_prior > 0``, a white receiver (no offset at all, so its
    fixes average) at every scale. Offsets never get a scale over 1: an offset larger
    than the stated accuracy allows would explain a lane change away, and a wrong lane
    with a matching offset fits the fixes as well as the right lane does, so the
    camera's occasional consistent mistake would win (``lanenav bench fusion`` on
    training maps lost 2.6 points at 1 m with the offset at scale 2). A receiver that
    understates its error is covered by the white hypotheses' larger scales and the
    outlier share.
    """
    p = np.asarray(params.gnss_scale_prior, dtype=np.float64)
    p = p / p.sum()
    w = params.gnss_white_prior if params.gnss_offset_share > 0 else 0.0
    pairs = list(zip(params.gnss_scale_factors, p, strict=True))
    offset = [(c, pc) for c, pc in pairs if c <= 1.0] or [(1.0, 1.0)]
    total = sum(pc for _, pc in offset)
    out = [(c, params.gnss_offset_share, (1.0 - w) * pc / total) for c, pc in offset]
    if w > 0:
        out += [(c, 0.0, w * float(pc)) for c, pc in pairs]
    return tuple(out)


def scale_log_prior(params: LaneModelParams) -> np.ndarray:
    """``(G,)`` prior of the receiver hypotheses (:func:`error_hypotheses`)."""
    p = np.array([h[2] for h in error_hypotheses(params)])
    return np.log(p / p.sum())


def camera_mode_log_prior(params: LaneModelParams) -> np.ndarray:
    """``(C,)`` stationary distribution of the camera modes (``camera_mode_prior``)."""
    p = np.asarray(params.camera_mode_prior, dtype=np.float64)
    return np.log(p / p.sum())


def hypothesis_log_prior(params: LaneModelParams) -> np.ndarray:
    """``(S,)`` prior of the state's first axis, ``S = C x G``: camera mode ``c`` and
    receiver hypothesis ``g`` at ``s = c G + g`` (mode-major, so that ``(S, ...)``
    reshapes to ``(C, G, ...)``)."""
    return (camera_mode_log_prior(params)[:, None] + scale_log_prior(params)[None, :]).ravel()


def initial_log_state(params: LaneModelParams, n_lanes: int) -> np.ndarray:
    """``(S, B, L)`` prior of a first step: hypothesis prior x offset prior x uniform
    lanes."""
    return (
        hypothesis_log_prior(params)[:, None, None]
        + offset_log_prior(params)[None, :, None]
        - math.log(n_lanes)
    ) * np.ones((1, 1, n_lanes))


def camera_mode_log_transition(dt_s: float, params: LaneModelParams) -> np.ndarray:
    """``(C, C)`` log ``P(c' | c)`` of the camera mode over ``dt_s`` seconds: it stays with
    probability ``a = exp(-dt_s / camera_mode_tau_s)`` and is otherwise drawn afresh from
    its stationary distribution (rows sum to 1 in probability). ``a`` is rounded to 1e-4
    (a small cache, online and offline alike)."""
    a = _mode_coefficient(dt_s, params)
    if a is None:
        return _ONE_CELL
    return _mode_matrix(a, params.camera_mode_prior)


def _mode_coefficient(dt_s: float, params: LaneModelParams) -> float | None:
    """The rounded ``a`` of :func:`camera_mode_log_transition` (None for one mode)."""
    if len(params.camera_modes) == 1:
        return None
    return round(math.exp(-max(dt_s, 0.0) / params.camera_mode_tau_s), 4)


@functools.lru_cache(maxsize=1024)
def _mode_matrix(a: float, prior: tuple[float, ...]) -> np.ndarray:
    pi = np.asarray(prior, dtype=np.float64)
    pi = pi / pi.sum()
    m = a * np.eye(len(pi)) + (1.0 - a) * pi[None, :]
    with np.errstate(divide="ignore"):  # a = 1 with a zero-prior mode cannot happen
        out = np.log(m)
    out.setflags(write=False)
    return out


def offset_log_transition(dt_s: float, turn_deg: float, params: LaneModelParams) -> np.ndarray:
    """``(B, B)`` log ``P(z' | z)`` of the Gauss-Markov offset over ``dt_s`` seconds and a
    turn of ``turn_deg`` of the travel direction (rows sum to 1 in probability).

    Each cell holds the probability of the interval it stands for (midpoints between
    cells; the outer cells reach to infinity), not the density at its centre: over a
    short step the offset moves much less than a cell, and only the interval mass keeps
    that slow drift (the chance of crossing into the next cell) at its true rate. The
    coefficient ``a`` is rounded to 1e-4 so that the matrices of a drive come from a
    small cache (online and offline round alike).
    """
    a = _offset_coefficient(dt_s, turn_deg, params)
    if a is None:
        return _ONE_CELL
    return _offset_matrix(a, params.gnss_offset_cells, params.gnss_offset_span)


def _offset_coefficient(dt_s: float, turn_deg: float, params: LaneModelParams) -> float | None:
    """The rounded ``a`` of :func:`offset_log_transition` (None for a one-cell grid): the
    one number its matrix depends on."""
    if params.gnss_offset_cells == 1:
        return None
    a = math.exp(-max(dt_s, 0.0) / params.gnss_offset_tau_s) * math.cos(math.radians(turn_deg))
    return round(a, 4)


@functools.lru_cache(maxsize=8192)
def _offset_matrix(a: float, cells: int, span: float) -> np.ndarray:
    z = np.linspace(-span, span, cells)
    sd = math.sqrt(max(1.0 - a * a, 1e-12))
    edges = np.concatenate([[-np.inf], (z[1:] + z[:-1]) / 2.0, [np.inf]])  # (B + 1,)
    u = (edges[None, :] - a * z[:, None]) / sd  # (B, B + 1)
    # log of the interval masses, from whichever tail is accurate
    cdf = _log_ndtr(u)
    upper = cdf[:, 1:]
    lower = cdf[:, :-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        mass = upper + np.log1p(-np.exp(lower - upper))
        sf = _log_ndtr(-u)
        mass_sf = sf[:, :-1] + np.log1p(-np.exp(sf[:, 1:] - sf[:, :-1]))
    out = np.where(u[:, :-1] > 0, mass_sf, mass)
    out = np.where(np.isnan(out), -np.inf, out)
    out = out - _logsumexp(out, axis=1)[:, None]
    out.setflags(write=False)
    return out


def _log_ndtr(x: np.ndarray) -> np.ndarray:
    """``log Phi(x)`` elementwise, accurate in the lower tail (``erfc``)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.empty_like(x)
    flat, res = x.ravel(), out.ravel()
    for k, v in enumerate(flat):
        if v == -np.inf:
            res[k] = -np.inf
        elif v == np.inf:
            res[k] = 0.0
        elif v > -30.0:
            res[k] = math.log(max(0.5 * math.erfc(-v / math.sqrt(2.0)), 1e-300))
        else:  # asymptotic tail: log(phi(v) / -v)
            res[k] = -0.5 * v * v - math.log(-v) - 0.5 * math.log(2.0 * math.pi)
    return out


def gnss_log_likelihood(
    widths_m: Sequence[float],
    nearest_index: int,
    lateral_offset_m: float,
    accuracy_m: float,
    params: LaneModelParams,
) -> np.ndarray:
    """``log p(fix | s, z, lane j)`` ``(S, B, L)`` of the lateral offset (densities per
    metre)."""
    w = [float(x) for x in widths_m]
    d, road_w = _lane_layout(w, nearest_index, lateral_offset_m)
    n = len(w)
    return _gnss_log_likelihood_flat(
        np.array(d), np.full(n, road_w), np.full(n, float(accuracy_m)), params
    )


def _lane_layout(widths_m: list[float], nearest_index: int, lateral_offset_m: float):
    """``(d, road width)``: :func:`lane_offsets_m` as a list (the same sums in the same
    order as ``np.cumsum``) and the carriageway's width (floored at 1 mm)."""
    centres = []
    run = 0.0
    for w in widths_m:
        run += w
        centres.append(run - w / 2.0)
    c0 = centres[nearest_index]
    return [lateral_offset_m + (c - c0) for c in centres], max(run, 1e-3)


@functools.lru_cache(maxsize=64)
def _gnss_constants(params: LaneModelParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(scale (S, 1, 1), share (S, 1, 1), z (B,))`` of :func:`gnss_log_likelihood`."""
    hyps = error_hypotheses(params)
    scale = np.array([c for c, _, _ in hyps])[:, None, None]
    share = np.array([sh for _, sh, _ in hyps])[:, None, None]
    out = (scale, share, offset_grid(params))
    for a in out:
        a.setflags(write=False)
    return out


def _gnss_sigmas_m(
    scale: np.ndarray, accuracy_m: np.ndarray, params: LaneModelParams
) -> np.ndarray:
    """:func:`gnss_sigma_m` elementwise over broadcast ``scale`` and ``accuracy_m`` arrays
    (the same products in the same order)."""
    return np.maximum(scale * params.gnss_radius_to_sigma * accuracy_m, params.gnss_sigma_floor_m)


def _gnss_log_likelihood_flat(
    d: np.ndarray, road_w: np.ndarray, accuracy_m: np.ndarray, params: LaneModelParams
) -> np.ndarray:
    """:func:`gnss_log_likelihood` of many lanes at once, ``(S, B, K)``: ``d`` (K,) the
    fix's offset from each lane, ``road_w`` and ``accuracy_m`` (K,) those of the lane's
    step. Elementwise, so each step's values are those of a call on that step alone."""
    scale, share, z = _gnss_constants(params)
    eps = params.gnss_outlier_share
    sigma = _gnss_sigmas_m(scale, accuracy_m, params)
    s_w = sigma * np.sqrt(1.0 - share)
    r = d[None, None, :] - sigma * np.sqrt(share) * z[None, :, None]  # (S, B, K)
    gauss = np.exp(-0.5 * (r / s_w) ** 2) / (math.sqrt(2.0 * math.pi) * s_w)
    return np.log((1.0 - eps) * gauss + eps / road_w + 1e-300)


def camera_log_likelihood(likelihood: Sequence[float] | None, n: int, floor: float) -> np.ndarray:
    """``log`` of the floored, normalised camera likelihood ``(n,)``; zeros without one."""
    if likelihood is None:
        return np.zeros(n)
    c = _camera_values(likelihood, n)
    return np.log(floor + (1.0 - floor) * np.array(c) / sum(c))


def _camera_values(likelihood: Sequence[float], n: int) -> list[float]:
    """The camera likelihood as floats, checked (``ValueError``)."""
    c = [float(x) for x in likelihood]
    if len(c) != n or not all(0.0 <= x < math.inf for x in c) or not sum(c) > 0:
        raise ValueError(f"camera likelihood must be {n} finite non-negative values")
    return c


def camera_mode_terms(floored: Sequence[float], modes: Sequence[str]) -> list[list[float]]:
    """``(C, L)``: the value of a step's floored camera likelihood ``floored`` ``(L,)`` for
    each true lane in each camera mode (:data:`CAMERA_MODES`).

    A mode that says nothing about a lane gives it the mean over the lanes: the
    likelihood of a camera whose answer is unrelated to the lane, on the same scale as
    the locked one (so that the modes' posterior compares like with like)."""
    f = [float(x) for x in floored]
    mean = sum(f) / len(f)
    out = []
    for mode in modes:
        k = CAMERA_MODES[mode]
        if k is None:
            out.append([mean] * len(f))
        else:
            out.append([f[j + k] if 0 <= j + k < len(f) else mean for j in range(len(f))])
    return out


def log_emission(obs: LaneObservation, params: LaneModelParams) -> np.ndarray:
    """Log emission ``(S, B, L)`` of one step: camera term + GNSS lateral term."""
    return log_emissions([obs], params)[0]


def log_emissions(steps: Sequence[LaneObservation], params: LaneModelParams) -> list[np.ndarray]:
    """:func:`log_emission` of every step, computed in one vectorised pass over the lanes
    of all steps (the same values: the arithmetic is elementwise, the per-step sums run
    in one order)."""
    d: list[float] = []
    road: list[float] = []
    acc: list[float] = []
    modes = params.camera_modes
    cam: list[list[float]] = [[] for _ in modes]  # per camera mode
    cam_at: list[int] = []  # where the camera's values of a step go in ``cam``/``d``
    sizes: list[int] = []
    floor = params.camera_floor
    for obs in steps:
        widths = [float(lane.width_m) for lane in obs.lanes]
        n = len(widths)
        if not 1 <= n <= MAX_STATE_LANES:
            raise ValueError(f"a step needs 1..{MAX_STATE_LANES} lanes, got {n}")
        dj, road_w = _lane_layout(widths, obs.nearest_lane_index, obs.lateral_offset_m)
        if obs.camera_likelihood is not None:
            c = _camera_values(obs.camera_likelihood, n)
            total = sum(c)
            cam_at.extend(range(len(d), len(d) + n))
            floored = [floor + (1.0 - floor) * x / total for x in c]
            if len(modes) == 1:
                cam[0].extend(floored)
            else:
                for row, values in zip(cam, camera_mode_terms(floored, modes), strict=True):
                    row.extend(values)
        d.extend(dj)
        road.extend([road_w] * n)
        acc.extend([float(obs.accuracy_m)] * n)
        sizes.append(n)
    out = _gnss_log_likelihood_flat(np.array(d), np.array(road), np.array(acc), params)
    if len(modes) == 1:
        if cam_at:
            cam_term = np.zeros(len(d))
            cam_term[cam_at] = np.log(cam[0])
            out = cam_term[None, None, :] + out
    else:  # (C, G, B, K) -> (S, B, K), mode-major
        cam_term = np.zeros((len(modes), len(d)))
        if cam_at:
            cam_term[:, cam_at] = np.log(np.array(cam))
        g, b, k = out.shape
        out = (cam_term[:, None, None, :] + out[None]).reshape(len(modes) * g, b, k)
    ends = np.cumsum(sizes).tolist()
    return [out[:, :, e - n : e] for e, n in zip(ends, sizes, strict=True)]


def turn_deg(a: LaneObservation, b: LaneObservation) -> float:
    """Change of the travel direction from step ``a`` to step ``b`` (0 when unknown)."""
    if a.heading_deg is None or b.heading_deg is None:
        return 0.0
    return (b.heading_deg - a.heading_deg + 180.0) % 360.0 - 180.0


def max_lane_changes(
    dt_s: float, speed_mps: float | None, params: LaneModelParams, lane_limit: int | None = None
) -> int:
    """Most boundaries crossable in ``dt_s`` at ``speed_mps`` (None: by time alone), and
    never more than ``lane_limit`` (the lanes there are to cross: a gap of years between
    two fixes must not size anything by its length)."""
    if not dt_s > 0:
        return 0
    room = dt_s / params.lane_change_min_s
    if speed_mps is not None and params.lane_change_min_m > 0:
        room = min(room, speed_mps * dt_s / params.lane_change_min_m)
    if not room > 0:
        return 0
    limit = MAX_STATE_LANES if lane_limit is None else min(int(lane_limit), MAX_STATE_LANES)
    if not math.isfinite(room) or room > limit:
        return max(1, limit)
    return max(1, math.ceil(room - 1e-9))


def _crossing_count_probs(dt_s: float, k_max: int, params: LaneModelParams) -> np.ndarray:
    """``(k_max + 1,)`` truncated Poisson of the boundary crossings in ``dt_s``."""
    lam = min(max(dt_s, 0.0) / params.lane_change_tau_s, 1e12)  # finite for any gap
    k = np.arange(k_max + 1)
    logp = k * math.log(max(lam, 1e-300)) - lam - np.array([math.lgamma(x + 1) for x in k])
    if lam == 0.0:
        logp = np.where(k == 0, 0.0, -np.inf)
    p = np.exp(logp - logp.max())
    return p / p.sum()


def _continuations(
    ids_a: Sequence[str],
    ids_b: Sequence[str],
    successors_of: Callable[[str], Sequence[str]],
    max_hops: int,
    predecessors_of: Callable[[str], Sequence[str]] | None = None,
) -> dict[int, int]:
    """Index in ``ids_b`` of the lane that continues each lane of ``ids_a`` (if any).

    A lane continues through its successors, up to ``max_hops`` of them. When no lane of
    ``ids_a`` does, each continues through its siblings instead (the other successors of
    its predecessors, given ``predecessors_of``): a fix matched onto the connector of
    another turn at a junction (a one-lane road of its own) is followed by fixes on the
    road the vehicle really entered, which only the sibling connector leads to. A
    sibling link counts only where it names one lane: siblings that fan out over several
    lanes of ``ids_b`` (a turn into every lane of a road) say nothing of which one, and
    picking the nearest by position would favour the leftmost.
    """
    out = _reach(ids_a, ids_b, lambda lane: (lane,), successors_of, max_hops)
    if out or predecessors_of is None:
        return out

    def siblings(lane: str) -> list[str]:
        return [s for p in predecessors_of(lane) for s in successors_of(p) if s != lane]

    return _reach(ids_a, ids_b, siblings, successors_of, max_hops, unique=True)


def _reach(
    ids_a: Sequence[str],
    ids_b: Sequence[str],
    start: Callable[[str], Sequence[str]],
    successors_of: Callable[[str], Sequence[str]],
    max_hops: int,
    unique: bool = False,
) -> dict[int, int]:
    """:func:`_continuations` from the lanes ``start(lane)`` of each lane of ``ids_a``:
    the nearest (in position) lane of ``ids_b`` among the first ones reached, breadth
    first through successors, within ``max_hops`` hops; with ``unique``, only where the
    first ones reached are one lane."""
    where_b = {lane: j for j, lane in enumerate(ids_b)}
    out: dict[int, int] = {}
    for i, lane in enumerate(ids_a):
        frontier = list(dict.fromkeys(start(lane)))
        seen = {lane, *frontier}
        for _hop in range(max_hops + 1):
            hit = [where_b[x] for x in frontier if x in where_b]
            if hit:
                if not unique or len(set(hit)) == 1:
                    out[i] = min(hit, key=lambda j, i=i: abs(j - i))
                break
            nxt = []
            for x in frontier:
                for s in successors_of(x):
                    if s not in seen:
                        seen.add(s)
                        nxt.append(s)
            frontier = nxt
            if not frontier:
                break
    return out


def _expected_index(cont: dict[int, int], i: int) -> int:
    """Where lane ``i`` continues: its own continuation, else its nearest neighbour's
    shifted by the lanes between them."""
    if i in cont:
        return cont[i]
    anchor = min(cont, key=lambda a: (abs(a - i), a))
    return cont[anchor] + (i - anchor)


def _crossing_allowed(lanes: Sequence[Any], start: int, k: int) -> bool:
    """Whether moving ``k`` lanes from position ``start`` of ``lanes`` (> 0: right)
    crosses only boundaries the map lets vehicles cross; positions beyond the lane list
    (a lane that ended) are not checked."""
    step = 1 if k > 0 else -1
    pos = start
    for _ in range(abs(k)):
        if 0 <= pos < len(lanes):
            lane = lanes[pos]
            if not (lane.can_change_right if step > 0 else lane.can_change_left):
                return False
        pos += step
    return True


def lane_shift(
    ids_a: Sequence[str],
    ids_b: Sequence[str],
    i: int,
    j: int,
    successors_of: Callable[[str], Sequence[str]],
    params: LaneModelParams,
    predecessors_of: Callable[[str], Sequence[str]] | None = None,
) -> int | None:
    """Lanes moved sideways (> 0: to the right) from lane ``i`` of carriageway ``ids_a``
    to lane ``j`` of ``ids_b``; None when the lane graph does not link them."""
    cont = _continuations(ids_a, ids_b, successors_of, params.max_hops, predecessors_of)
    return j - _expected_index(cont, i) if cont else None


def log_transition(
    ids_a: Sequence[str],
    obs_b: LaneObservation,
    dt_s: float,
    successors_of: Callable[[str], Sequence[str]],
    params: LaneModelParams,
    predecessors_of: Callable[[str], Sequence[str]] | None = None,
) -> np.ndarray:
    """Log lane transition ``(len(ids_a), len(obs_b.lanes))`` from the previous step's
    lanes (by id) to the current carriageway; rows sum to 1 in probability. Lanes link
    as :func:`_continuations` says (through siblings given ``predecessors_of``)."""
    lanes_b = obs_b.lanes
    ids_b = obs_b.lane_ids
    na, nb = len(ids_a), len(ids_b)
    cont = _continuations(ids_a, ids_b, successors_of, params.max_hops, predecessors_of)
    if not cont:
        return np.full((na, nb), -math.log(nb))  # unrelated carriageways
    # no move spans more than both carriageways' lanes (expected indices of lanes that
    # ended lie up to na beyond the current ones)
    k_max = max_lane_changes(dt_s, obs_b.speed_mps, params, na + nb)
    pk = _crossing_count_probs(dt_s, k_max, params)
    weights = np.zeros((na, nb))
    for i in range(na):
        e = _expected_index(cont, i)
        for j in range(nb):
            k = j - e
            if abs(k) > k_max:
                continue
            w = pk[0] if k == 0 else 0.5 * pk[abs(k)]
            if k != 0 and not _crossing_allowed(lanes_b, e, k):
                w *= params.forbidden_factor
            weights[i, j] = w
    rows = weights.sum(axis=1, keepdims=True)
    # a lane continuing beyond the current lanes with no reachable one: spread evenly
    weights = np.where(rows > 0, weights / np.where(rows > 0, rows, 1.0), 1.0 / nb)
    weights = (1.0 - params.jump) * weights + params.jump / nb
    with np.errstate(divide="ignore"):  # jump = 0 leaves impossible moves at -inf
        return np.log(weights)


# ------------------------------------------------------------------ chain algorithms
#
# A chain is a list of log emissions ``(S, B, L_t)`` and, between consecutive steps, a
# :class:`StepTransition`. The joint transition ``lane (x) offset (x) identity`` is never
# built: each recursion contracts the lane axis, then the offset axis.


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return np.squeeze(out, axis=axis)


def _check(log_emit: Sequence[np.ndarray], trans: Sequence[StepTransition]) -> None:
    if len(log_emit) < 1:
        raise ValueError("need at least one step")
    if len(trans) != len(log_emit) - 1:
        raise ValueError(f"{len(log_emit)} steps need {len(log_emit) - 1} transitions")
    cells = log_emit[0].shape[:2]
    for t, tr in enumerate(trans):
        la, lb = log_emit[t].shape[2], log_emit[t + 1].shape[2]
        if tr.lane.shape != (la, lb) or log_emit[t + 1].shape[:2] != cells:
            raise ValueError(f"transition {t} has lane shape {tr.lane.shape}, expected {(la, lb)}")
        if tr.offset.shape != (cells[1], cells[1]):
            raise ValueError(f"transition {t} has offset shape {tr.offset.shape}")
        c = tr.mode.shape[0]
        if tr.mode.shape != (c, c) or cells[0] % c:
            raise ValueError(f"transition {t} has mode shape {tr.mode.shape}")


def _predict(prob: np.ndarray, tr: StepTransition) -> np.ndarray:
    """``(S, B, L_b)`` probability after one transition from ``prob`` ``(S, B, L_a)``."""
    # Plain matrix products on reshaped views: BLAS-backed, where ``einsum`` of such
    # small operands runs its generic loop at about ten times the cost.
    out = prob @ tr.lane_p  # (S, B, L_b)
    if not tr.offset_stays:  # else times exactly 1
        out = np.matmul(tr.offset_p.T, out)  # sum_z P(y | z) out[s, z, j]
    if not tr.mode_stays:
        c = tr.mode_p.shape[0]
        out = (tr.mode_p.T @ out.reshape(c, -1)).reshape(out.shape)  # (C, G B L_b)
    return out


def _retro(prob: np.ndarray, tr: StepTransition) -> np.ndarray:
    """The backward contraction: ``(S, B, L_a)`` from ``prob`` ``(S, B, L_b)``."""
    if not tr.mode_stays:
        c = tr.mode_p.shape[0]
        prob = (tr.mode_p @ prob.reshape(c, -1)).reshape(prob.shape)
    cells = prob if tr.offset_stays else np.matmul(tr.offset_p, prob)
    return cells @ tr.lane_p.T


def _normalised_exp(log_p: np.ndarray) -> tuple[np.ndarray, float]:
    m = float(np.max(log_p))
    p = np.exp(log_p - m)
    return p, m


def viterbi(
    log_emit: Sequence[np.ndarray],
    trans: Sequence[StepTransition],
    log_init: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Most probable joint path; returns ``(lane path (T,) int, its log joint
    probability)``. ``log_init``: ``(S, B, L_0)`` log prior of the first state.

    The maximum over the previous state ``(c, z, i)`` separates like the sum does: first
    over the lane ``i`` for each hypothesis and cell, then over the cell ``z``, then over
    the camera mode ``c``. Ties go to the lower index (of ``(s, z, j)`` at the last step).

    The forward pass keeps only maxima, in a ``(S, L, B)`` layout (the lane before the
    cell, so that every reduction runs over an outer axis of contiguous rows, which NumPy
    vectorises); the traceback finds the arguments of the maxima along the one path it
    follows, from the same sums (:func:`_viterbi_back`), so it picks what keeping every
    argument would have, at a fraction of the work.
    """
    _check(log_emit, trans)
    delta = (np.asarray(log_init, float) + log_emit[0]).transpose(0, 2, 1)  # (S, L, B)
    kept: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for t, tr in enumerate(trans):
        after_lane, after_cell, after_mode = _viterbi_forward(delta, tr)
        kept.append((delta, after_lane, after_cell))
        delta = after_mode + log_emit[t + 1].transpose(0, 2, 1)
    last = delta.transpose(0, 2, 1)  # (S, B, L): its C order breaks the ties
    s, z, j = (int(x) for x in np.unravel_index(int(np.argmax(last)), last.shape))
    best = float(last[s, z, j])
    path = np.empty(len(log_emit), dtype=np.int64)
    path[-1] = j
    for t in range(len(trans) - 1, -1, -1):
        s, z, j = _viterbi_back(*kept[t], trans[t], s, z, j)
        path[t] = j
    return path, best


def _viterbi_forward(
    delta: np.ndarray, tr: StepTransition
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The best log joint of each state ``(S, L_b, B)`` after the transition from
    ``delta`` ``(S, L_a, B)`` (before the emission), and the two partial maxima on the
    way: over the previous lane, then also over the previous cell."""
    # (S, La, Lb, B) reduced over the previous lane
    after_lane = (delta[:, :, None, :] + tr.lane[None, :, :, None]).max(axis=1)
    after_cell = after_lane
    if not tr.offset_stays:  # else one cell, + log 1: it stays
        # (S, Lb, B, B') reduced over the previous cell
        after_cell = (after_lane[:, :, :, None] + tr.offset[None, None]).max(axis=2)
    if tr.mode_stays:
        return after_lane, after_cell, after_cell
    c = tr.mode.shape[0]
    s, lb, b = after_cell.shape
    # (C, C', G, Lb, B') reduced over the previous mode
    by_mode = after_cell.reshape(c, 1, s // c, lb, b) + tr.mode[:, :, None, None, None]
    return after_lane, after_cell, by_mode.max(axis=0).reshape(s, lb, b)


def _viterbi_back(
    delta: np.ndarray,
    after_lane: np.ndarray,
    after_cell: np.ndarray,
    tr: StepTransition,
    s: int,
    y: int,
    j: int,
) -> tuple[int, int, int]:
    """The state ``(s, z, i)`` at the step of ``delta`` from which the best path reaches
    ``(s, y, j)`` over ``tr``: the arguments of :func:`_viterbi_forward`'s maxima at that
    one state, recomputed from the same sums (first index on ties, as ``argmax``)."""
    if not tr.mode_stays:  # the modes c of the same receiver hypothesis g reach (c', g)
        g_count = delta.shape[0] // tr.mode.shape[0]
        g = s % g_count
        s = int(np.argmax(after_cell[g::g_count, j, y] + tr.mode[:, s // g_count])) * g_count + g
    z = 0 if tr.offset_stays else int(np.argmax(after_lane[s, j] + tr.offset[:, y]))
    return s, z, int(np.argmax(delta[s, :, z] + tr.lane[:, j]))


def _forward(pred: np.ndarray, log_emit: np.ndarray) -> tuple[np.ndarray, float]:
    """``(post, log c)``: the normalised ``pred * exp(log_emit)`` and the log of its
    normaliser. When nothing the prediction allows explains the step (possible only with
    ``jump = 0``) the chain starts afresh from the emission alone."""
    return _forward_scaled(pred, *_normalised_exp(np.asarray(log_emit, dtype=np.float64)))


def _forward_scaled(pred: np.ndarray, e: np.ndarray, m: float) -> tuple[np.ndarray, float]:
    """:func:`_forward` on the emission given as ``exp(log_emit - m)`` and ``m``."""
    a = pred * e
    total = float(a.sum())
    if not total > 0:
        a, total = e, float(e.sum())
    return a / total, math.log(total) + m


def forward_step(
    prior: np.ndarray | None,
    log_emit: np.ndarray,
    trans: StepTransition | None,
    log_init: np.ndarray | None = None,
) -> np.ndarray:
    """One normalised forward step: ``post ∝ predict(prior) * exp(log_emit)``, all
    ``(S, B, L)``.

    Without a prior the prediction is ``exp(log_init)``. The one recursion both
    :meth:`LaneModel.step` (online) and :func:`forward_backward` (offline) run.
    """
    if prior is None:
        if log_init is None:
            raise ValueError("a first step needs log_init")
        pred = np.exp(np.asarray(log_init, float))
    else:
        if trans is None:
            raise ValueError("a step from a prior needs its transition")
        pred = _predict(np.asarray(prior, float), trans)
    return _forward(pred, log_emit)[0]


def forward_backward(
    log_emit: Sequence[np.ndarray],
    trans: Sequence[StepTransition],
    log_init: np.ndarray,
) -> tuple[list[np.ndarray], float, list[np.ndarray]]:
    """Joint posteriors ``P(state_t | all observations)``.

    Same arguments as :func:`viterbi`. Returns ``(smoothed, log evidence, filtered)``:
    one array ``(S, B, L_t)`` per step for the smoothed and the filtered (forward only,
    ``P(state_t | observations up to t)``) posteriors, each summing to 1. Scaled
    recursions in probability space (no underflow however long the chain).
    """
    _check(log_emit, trans)
    whole = _whole_chain(log_emit[0])
    filt: list[np.ndarray] = []
    log_z = 0.0
    if whole:
        emit, peaks = _normalised_exps(log_emit)
    else:
        emit, peaks = [], []
    pred = np.exp(np.asarray(log_init, float))
    for t, log_e in enumerate(log_emit):
        if t:
            pred = _predict(filt[-1], trans[t - 1])
        if not whole:  # emit[t] = exp(log_emit[t] - its peak), used again going back
            e, peak = _normalised_exp(np.asarray(log_e, dtype=np.float64))
            emit.append(e)
            peaks.append(peak)
        post_t, log_c = _forward_scaled(pred, emit[t], peaks[t])
        filt.append(post_t)
        log_z += log_c
    betas = [np.ones(log_emit[-1].shape)]  # from the last step back, reversed below
    for t in range(len(trans) - 1, -1, -1):
        beta = _retro(emit[t + 1] * betas[-1], trans[t])
        beta /= max(float(beta.max()), 1e-300)
        betas.append(beta)
    betas.reverse()
    # filt * beta of every step, normalised; the last step is filt itself
    post = _normalised_steps(filt[:-1], betas[:-1], whole) + [filt[-1]]
    return post, log_z, filt


#: Most cells ``S x B`` of a state for which a chain's per-step normalisations run as
#: whole-chain passes over ``(S, B, sum L_t)``: they save a few NumPy calls per step,
#: which is where a one-cell state's time goes, but concatenating the steps copies each
#: step's ``S x B`` rows of a few lanes apiece, which for larger states costs more than
#: the calls it saves (v2's 75 cells and the camera modes' 225 decode faster step by
#: step: ``lanenav bench lanes --timing-only --timing-against
#: tests/mapmatch/reference_lanemodel_e96da97.py``, docs/BENCHMARKS.md).
_WHOLE_CHAIN_CELLS = 4


def _whole_chain(state: np.ndarray) -> bool:
    s, b = np.shape(state)[:2]
    return s * b <= _WHOLE_CHAIN_CELLS


def _concat_steps(arrays: Sequence[np.ndarray]) -> tuple[np.ndarray, list[int], np.ndarray]:
    """``(S, B, sum L_t)``, the sizes ``L_t`` and the ends of the steps of a chain."""
    sizes = [np.shape(a)[2] for a in arrays]
    return np.concatenate(arrays, axis=2), sizes, np.cumsum(sizes)


def _split_steps(flat: np.ndarray, sizes: list[int], ends: np.ndarray) -> list[np.ndarray]:
    return [flat[..., b - n : b] for b, n in zip(ends.tolist(), sizes, strict=True)]


def _normalised_steps(
    a: Sequence[np.ndarray], b: Sequence[np.ndarray], whole: bool
) -> list[np.ndarray]:
    """``a[t] * b[t] / sum(a[t] * b[t])`` for every step ``t``: in whole-chain passes
    when ``whole``, else step by step."""
    if not a:
        return []
    if not whole:
        out = [x * y for x, y in zip(a, b, strict=True)]
        for p in out:
            p /= p.sum()
        return out
    fa, sizes, ends = _concat_steps(a)
    p = fa * np.concatenate(b, axis=2)
    totals = np.add.reduceat(p.sum(axis=(0, 1)), ends - sizes)
    return _split_steps(p / np.repeat(totals, sizes), sizes, ends)


def _normalised_exps(log_emit: Sequence[np.ndarray]) -> tuple[list[np.ndarray], list[float]]:
    """:func:`_normalised_exp` of every step, in a few whole-chain passes (the same
    values: a maximum and an elementwise ``exp``). Steps must share ``(S, B)``."""
    flat, sizes, ends = _concat_steps([np.asarray(e, dtype=np.float64) for e in log_emit])
    peaks = np.maximum.reduceat(flat.max(axis=(0, 1)), ends - sizes)  # (T,)
    e = np.exp(flat - np.repeat(peaks, sizes))
    return _split_steps(e, sizes, ends), peaks.tolist()


def lane_marginals(joints: Sequence[np.ndarray]) -> list[np.ndarray]:
    """:func:`lane_marginal` of every step of a chain: the lane sums of all steps (from
    the whole chain at once for small states, see :data:`_WHOLE_CHAIN_CELLS`), then
    normalised in one pass."""
    if not joints:
        return []
    joints = [np.asarray(j, dtype=np.float64) for j in joints]
    if _whole_chain(joints[0]):
        flat, sizes, ends = _concat_steps(joints)
        p = flat.sum(axis=(0, 1))  # (K,)
    else:
        sums = [j.sum(axis=(0, 1)) for j in joints]
        sizes = [len(x) for x in sums]
        ends = np.cumsum(sizes)
        p = np.concatenate(sums)
    return _split_steps(p / np.repeat(np.add.reduceat(p, ends - sizes), sizes), sizes, ends)


# ------------------------------------------------------------------ the model


class LaneModel:
    """The lane HMM on one map: parameters plus the lane graph's successor lookup.

    ``successors_of(lane_id)`` gives the ids that follow a lane (``HDMap.lane_info``);
    it must answer ``()`` for ids it does not know. ``predecessors_of`` likewise the ids
    that precede it; with it, a carriageway that no successor links to the next is
    linked through its siblings (:func:`_continuations`), without it not at all.
    """

    def __init__(
        self,
        params: LaneModelParams,
        successors_of: Callable[[str], Sequence[str]],
        predecessors_of: Callable[[str], Sequence[str]] | None = None,
    ) -> None:
        self.params = params
        self._successors_of = successors_of
        self._predecessors_of = predecessors_of
        self._succ_cache: dict[str, tuple[str, ...]] = {}
        self._pred_cache: dict[str, tuple[str, ...]] = {}
        # Consecutive steps of a drive mostly share their carriageways and time step, so
        # their transitions repeat: each is computed once under an exact key of all it
        # depends on (bounded: cleared when full).
        self._trans_cache: dict[tuple, StepTransition] = {}
        self._linked_cache: dict[tuple, bool] = {}
        self._without_modes: LaneModel | None = None

    @property
    def cells(self) -> tuple[int, int]:
        """``(S, B)`` of every state array ``(S, B, L)``."""
        return self.params.state_shape_cells

    def successors(self, lane_id: str) -> tuple[str, ...]:
        return _cached_lookup(self._succ_cache, self._successors_of, lane_id)

    def predecessors(self, lane_id: str) -> tuple[str, ...]:
        if self._predecessors_of is None:
            return ()
        return _cached_lookup(self._pred_cache, self._predecessors_of, lane_id)

    @property
    def _graph(self) -> tuple[Callable, Callable | None]:
        """``(successors, predecessors)`` as :func:`_continuations` takes them."""
        return self.successors, None if self._predecessors_of is None else self.predecessors

    def emission(self, obs: LaneObservation) -> np.ndarray:
        return log_emission(obs, self.params)

    def initial(self, obs: LaneObservation) -> np.ndarray:
        """``(S, B, L)`` log prior of a chain's first step."""
        return initial_log_state(self.params, len(obs.lanes))

    def transition(
        self,
        prev_ids: Sequence[str],
        obs: LaneObservation,
        dt_s: float,
        turn: float = 0.0,
    ) -> StepTransition:
        """From the lanes ``prev_ids`` to ``obs``'s, ``dt_s`` seconds and ``turn``
        degrees of travel direction later (the arrays are shared: read-only)."""
        return self._transition(tuple(prev_ids), _lane_key(obs), obs, dt_s, turn)

    def _transition(
        self, ids_a: tuple[str, ...], lanes_b: tuple, obs: LaneObservation, dt_s: float, turn: float
    ) -> StepTransition:
        """:meth:`transition`, with ``lanes_b`` = ``_lane_key(obs)``."""
        # log_transition reads dt_s, the crossing limit, the ids and the crossable
        # boundaries of the current lanes, nothing else; the offset part its coefficient.
        k_max = max_lane_changes(dt_s, obs.speed_mps, self.params, len(ids_a) + len(obs.lanes))
        key = (
            ids_a,
            lanes_b,
            float(dt_s),
            k_max,
            _offset_coefficient(dt_s, turn, self.params),
            _mode_coefficient(dt_s, self.params),
        )
        tr = self._trans_cache.get(key)
        if tr is None:
            succ, pred = self._graph
            lane = log_transition(ids_a, obs, dt_s, succ, self.params, pred)
            lane.setflags(write=False)
            tr = StepTransition(
                lane=lane,
                offset=offset_log_transition(dt_s, turn, self.params),
                mode=camera_mode_log_transition(dt_s, self.params),
            )
            for a in (tr.lane_p, tr.offset_p, tr.mode_p):
                a.setflags(write=False)
            if len(self._trans_cache) >= 20_000:
                self._trans_cache.clear()
            self._trans_cache[key] = tr
        return tr

    def linked(self, prev_ids: Sequence[str], obs: LaneObservation) -> bool:
        """Whether the lane graph links any of ``prev_ids`` to ``obs``'s lanes (else the
        lane transition is uniform)."""
        key = (tuple(prev_ids), obs.lane_ids)
        hit = self._linked_cache.get(key)
        if hit is None:
            if len(self._linked_cache) >= 20_000:
                self._linked_cache.clear()
            succ, pred = self._graph
            hit = self._linked_cache[key] = bool(
                _continuations(key[0], key[1], succ, self.params.max_hops, pred)
            )
        return hit

    def step(
        self,
        prior: np.ndarray | None,
        prior_ids: Sequence[str] | None,
        prior_t_s: float | None,
        obs: LaneObservation,
        prior_heading_deg: float | None = None,
    ) -> np.ndarray:
        """Online forward step: the joint posterior ``(S, B, len(obs.lanes))`` given the
        previous step's (over the lanes ``prior_ids``, at ``prior_t_s``, travelling
        ``prior_heading_deg``)."""
        e = self.emission(obs)
        if prior is None or prior_ids is None or prior_t_s is None:
            return forward_step(None, e, None, self.initial(obs))
        prior = np.asarray(prior, float)
        if prior.shape != (*self.cells, len(prior_ids)):
            raise ValueError(
                f"prior has shape {prior.shape}, expected {(*self.cells, len(prior_ids))}"
            )
        dt = max(0.0, obs.t_s - float(prior_t_s))
        turn = turn_deg(replace_heading(obs, prior_heading_deg), obs)
        return forward_step(prior, e, self.transition(prior_ids, obs, dt, turn))

    def chain(
        self, steps: Sequence[LaneObservation]
    ) -> tuple[list[np.ndarray], list[StepTransition]]:
        """Log emissions and transitions of a chain of observations (times must not go
        backwards; a backwards step counts as ``dt = 0``)."""
        emit = log_emissions(steps, self.params)
        keys = [_lane_key(o) for o in steps]
        trans = [
            self._transition(ka[0], kb, b, max(0.0, b.t_s - a.t_s), turn_deg(a, b))
            for a, b, ka, kb in zip(steps, steps[1:], keys, keys[1:], strict=False)
        ]
        return emit, trans

    def decode(self, steps: Sequence[LaneObservation]) -> DecodedChain:
        """Lane answers, smoothed and filtered posteriors of a whole chain (and the joint
        Viterbi path)."""
        if len(self.params.camera_modes) > 1 and all(o.camera_likelihood is None for o in steps):
            # Without a frame the camera mode is independent of the rest at every step (it
            # keeps its stationary prior): summed out first, it gives the same posteriors
            # at 1/C of the work (a drive without frames, as `lanenav correct` of a track).
            return self._one_camera_mode().decode(steps)
        with no_cyclic_gc():  # tens of thousands of small objects, no cycles
            return self._decode(steps)

    def _one_camera_mode(self) -> LaneModel:
        """This model with the camera mode summed out (the successor cache shared)."""
        if self._without_modes is None:
            params = dataclasses.replace(
                self.params, camera_modes=("locked",), camera_mode_prior=(1.0,)
            )
            self._without_modes = LaneModel(params, self._successors_of, self._predecessors_of)
            self._without_modes._succ_cache = self._succ_cache
            self._without_modes._pred_cache = self._pred_cache
        return self._without_modes

    def _decode(self, steps: Sequence[LaneObservation]) -> DecodedChain:
        emit, trans = self.chain(steps)
        init = self.initial(steps[0])
        best, _ = viterbi(emit, trans, init)
        smoothed, log_z, filtered = forward_backward(emit, trans, init)
        lanes = tuple(lane_marginals(smoothed))
        return DecodedChain(
            path=tuple(int(np.argmax(p)) for p in lanes),
            viterbi_path=tuple(int(x) for x in best),
            smoothed=lanes,
            filtered=tuple(lane_marginals(filtered)),
            log_evidence=log_z,
            offset_m=tuple(self.offset_means_m(smoothed, steps)),
        )

    def offset_mean_m(self, joint: np.ndarray, obs: LaneObservation) -> float:
        """Posterior mean of the lateral GNSS offset (metres, > 0: the fix lies left of
        the vehicle) under ``joint`` ``(S, B, L)`` at step ``obs``."""
        return self.offset_means_m([joint], [obs])[0]

    def offset_means_m(
        self, joints: Sequence[np.ndarray], steps: Sequence[LaneObservation]
    ) -> list[float]:
        """:meth:`offset_mean_m` of every step of a chain, in whole-chain passes over
        ``(T, S, B)`` (each step's lanes summed out first)."""
        hyps = error_hypotheses(self.params)
        if all(share == 0.0 for _, share, _ in hyps):
            return [0.0] * len(joints)  # no offset in the state (every term is a product with 0)
        z = _gnss_constants(self.params)[2]
        scale = np.array([c for c, _, _ in hyps])
        root_share = np.sqrt([share for _, share, _ in hyps])
        acc = np.array([float(o.accuracy_m) for o in steps])
        # gnss_sigma_m of every step and hypothesis, the same products in the same order
        sigma = _gnss_sigmas_m(scale[None, :], acc[:, None], self.params)
        w = np.stack([np.asarray(j, dtype=np.float64).sum(axis=2) for j in joints])  # (T, S, B)
        modes = w.shape[1] // len(hyps)  # the camera modes do not move the offset
        scale_m = np.tile(sigma * root_share[None, :], (1, modes))  # (T, S)
        return np.sum(w * scale_m[:, :, None] * z[None, None, :], axis=(1, 2)).tolist()

    def shift(self, a: LaneObservation, b: LaneObservation, i: int, j: int) -> int | None:
        """Lanes moved sideways from lane ``i`` at step ``a`` to lane ``j`` at step ``b``."""
        succ, pred = self._graph
        return lane_shift(a.lane_ids, b.lane_ids, i, j, succ, self.params, pred)


def _cached_lookup(
    cache: dict[str, tuple[str, ...]], lookup: Callable[[str], Sequence[str]], lane_id: str
) -> tuple[str, ...]:
    hit = cache.get(lane_id)
    if hit is None:
        if len(cache) > 100_000:
            cache.clear()
        hit = cache[lane_id] = tuple(lookup(lane_id))
    return hit


def _lane_key(obs: LaneObservation) -> tuple[tuple[str, ...], tuple[tuple[bool, bool], ...]]:
    """What a lane transition reads of the lanes it goes to: their ids and which of
    their boundaries may be crossed."""
    lanes = obs.lanes
    return (
        tuple(str(x.id) for x in lanes),
        tuple((bool(x.can_change_left), bool(x.can_change_right)) for x in lanes),
    )


def lane_marginal(joint: np.ndarray) -> np.ndarray:
    """``(L,)`` lane posterior of a joint ``(S, B, L)`` (the offset and scale summed out)."""
    p = np.asarray(joint, float).sum(axis=(0, 1))
    return p / p.sum()


def replace_heading(obs: LaneObservation, heading_deg: float | None) -> LaneObservation:
    """``obs`` with another heading (the previous step's, for :func:`turn_deg`)."""
    return dataclasses.replace(obs, heading_deg=heading_deg)
