"""The robust shield's tightening: every human state consistent with a tracker's measurement.

A tracker (``hri_envs.perception``) hands the shield a held, delayed, noisy skeleton p^
with a finite-difference velocity v^ and no acceleration. With the bounds the env
declares (:class:`PerceptionBounds`), every true point j lies within ``r_j`` of its
measured one, its true velocity within ``e_j`` of v^_j, and its speed below ``V_j``.
The tightening (docs/SHIELD.md, section G, eqs. R1-R6) lowers, for every state of that
set at once:

- the field F-bar and the ungated lower bound F-hat by per-pair Lipschitz margins
  (``delta_F``, ``delta_F_hat``), with their rates under the robots' motion folded into
  the rows (the margins move with the robots, the rows see it);
- the capsule clearances by ``r`` (bone radii inflated) and the human's closing speed
  by the velocity error.

While the shield holds a frame the true human stays inside the set (r covers the
oldest age a held frame reaches), so rows kept on the lowered values keep the true
ones; a new frame moves the set, and if the lowered values then fail, the stop engages.

Everything is zero when the bounds are (``PerceptionBounds.is_zero``), and the robust
filter is then the nominal one, bit for bit. Pure numpy over (robot, segment, point)
pairs; no simulator import.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from shields.clearance import Clearances, clearances, closest_axis_points
from shields.errors import ShieldConfigError
from shields.state import ShieldState


def _vector(name: str, value: object) -> np.ndarray:
    """ShieldConfigError unless ``value`` is a 1-D array of finite numbers >= 0."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ShieldConfigError(
            f"PerceptionBounds.{name} must be numbers >= 0, got {value!r}") from None
    if arr.ndim != 1 or not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise ShieldConfigError(
            f"PerceptionBounds.{name} must be a 1-D array of finite numbers >= 0, got {value!r}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class PerceptionBounds:
    """What a tracker guarantees about the human it reports, per point (n_o,).

    Attributes:
        position: r_j, m: the true point is within r_j of the measured one at every
            instant until the next control tick (noise bound + speed bound x oldest age).
        velocity: e_j, m/s: the true velocity is within e_j of the measured one.
        speed: V_j, m/s: the true point's speed never exceeds V_j.
    """

    position: np.ndarray
    velocity: np.ndarray
    speed: np.ndarray

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "speed"):
            object.__setattr__(self, name, _vector(name, getattr(self, name)))
        if not (self.position.shape == self.velocity.shape == self.speed.shape):
            raise ShieldConfigError(
                "PerceptionBounds.position, velocity and speed must have one length each, got "
                f"{self.position.shape}, {self.velocity.shape}, {self.speed.shape}")

    @property
    def is_zero(self) -> bool:
        """Perfect perception: the tightening vanishes and the nominal shield is used."""
        return not (np.any(self.position) or np.any(self.velocity))


@dataclass(frozen=True)
class Tightened:
    """A field evaluation lowered by a margin: the ``FieldLike`` of shields.filter.

    ``dF/dt = sum(W0 a0) + sum(W1 a1) + w`` as for ``shields.field.FieldEvaluation``.
    """

    value: float
    W0: np.ndarray
    W1: np.ndarray
    w: float


@dataclass(frozen=True)
class Margins:
    """The margins of one tick and their robots-driven rates (human held).

    Attributes:
        field, lower: delta_F (R3) and delta_F_hat (R4).
        field_W0, field_W1, field_w: d(delta_F)/dt = sum(W0 a0) + sum(W1 a1) + w.
        lower_W0, lower_W1, lower_w: the same for delta_F_hat.
    """

    field: float
    field_W0: np.ndarray
    field_W1: np.ndarray
    field_w: float
    lower: float
    lower_W0: np.ndarray
    lower_W1: np.ndarray
    lower_w: float


def pair_geometry(state: ShieldState) -> tuple[np.ndarray, ...]:
    """Per (robot, segment, point): the closest distance d and its rate with the human
    held; per segment its faster endpoint's speed, which endpoint, and its direction.

    Returns (d (N, L, n_o), d_dot (N, L, n_o), speed (N, L), is_end1 (N, L) bool,
    direction (N, L, 3)).
    """
    p0, p1 = state.seg_p0[:, :, None], state.seg_p1[:, :, None]
    q = state.human_p[None, None]
    s, _ = closest_axis_points(p0, p1, q, q)
    gap = p0 + s[..., None] * (p1 - p0) - q
    d = np.linalg.norm(gap, axis=-1)
    normal = gap / np.maximum(d, 1e-12)[..., None]
    v_s = state.seg_v0[:, :, None] + s[..., None] * (state.seg_v1 - state.seg_v0)[:, :, None]
    d_dot = np.einsum("nljk,nljk->nlj", normal, v_s)
    sp0, sp1 = np.linalg.norm(state.seg_v0, axis=-1), np.linalg.norm(state.seg_v1, axis=-1)
    is_end1 = sp1 > sp0
    speed = np.where(is_end1, sp1, sp0)
    vel = np.where(is_end1[..., None], state.seg_v1, state.seg_v0)
    direction = vel / np.maximum(speed, 1e-12)[..., None]
    return d, d_dot, speed, is_end1, direction


def margins(state: ShieldState, bounds: PerceptionBounds) -> Margins:
    """delta_F and delta_F_hat, with their rates, of docs/SHIELD.md, G (R3, R4).

    Per pair (segment il, point j), sup over the segment (so no quadrature error):
    kappa = min(2, 2 r_j / d) bounds |beta - beta^| (R2); v_il, the faster endpoint's
    speed, bounds |p_dot(s)|, and m(v_il) the gate m(p_dot(s)); then

        delta_F pair     = r_j + m(v_il) min(2, (v_il + V_j) kappa + e_j)
        delta_F_hat pair = r_j + min(2, v_il kappa)

    each summed over pairs and divided by n_o, as F-bar is (eq. 17): for every consistent
    human, F-bar >= F-bar(p^, v^) - delta_F and, frozen, F-hat >= F-hat(p^) - delta_F_hat.
    Their rates with
    the measurement held are affine in the endpoint accelerations (through v_il and
    m(v_il)) plus a drift (through d in kappa): the ``W0, W1, w`` of :class:`Margins`.
    """
    n_o = state.human_p.shape[0]
    r = bounds.position[None, None]
    measured = np.linalg.norm(state.human_v, axis=1)
    # V_j: no faster than the bound, nor than measured plus error; e_j: no larger than
    # |v - v^| <= V_j + |v^_j| allows (R1)
    speed_h = np.minimum(bounds.speed, measured + bounds.velocity)
    e = np.minimum(bounds.velocity, speed_h + measured)[None, None]
    V = speed_h[None, None]
    d, d_dot, v_seg, is_end1, direction = pair_geometry(state)
    d_safe = np.maximum(d, 1e-12)
    open_k = r < d_safe                          # kappa unclipped
    kappa = np.where(open_k, 2.0 * r / d_safe, 2.0)
    kappa_dot = np.where(open_k, -2.0 * r * d_dot / d_safe**2, 0.0)
    v = v_seg[..., None]
    gate, gate_slope = speed_gate(v_seg, state.m_h)
    gate, gate_slope = gate[..., None], gate_slope[..., None]

    def split(gain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(W0, W1) of a gain (N, L) on d(v_il)/dt = direction . a of the faster end."""
        W = gain[..., None] * direction
        end1 = is_end1[..., None]
        return np.where(end1, 0.0, W), np.where(end1, W, 0.0)

    # delta_F: value, drift and gain on d(v_il)/dt of r + m min(2, A), A = (v + V) kappa + e
    A = (v + V) * kappa + e
    live = A < 2.0
    capped = np.minimum(A, 2.0)
    f_val = float(np.sum(r + gate * capped)) / n_o
    f_w = float(np.sum(np.where(live, gate * (v + V) * kappa_dot, 0.0))) / n_o
    f_gain = np.sum(gate_slope * capped + np.where(live, gate * kappa, 0.0), axis=-1) / n_o
    # delta_F_hat: r + min(2, B), B = v kappa (the frozen human: no velocity error)
    B = v * kappa
    live_b = B < 2.0
    l_val = float(np.sum(r + np.minimum(B, 2.0))) / n_o
    l_w = float(np.sum(np.where(live_b, v * kappa_dot, 0.0))) / n_o
    l_gain = np.sum(np.where(live_b, kappa, 0.0), axis=-1) / n_o
    return Margins(f_val, *split(f_gain), f_w, l_val, *split(l_gain), l_w)


def speed_gate(speed: np.ndarray, m_h: float) -> tuple[np.ndarray, np.ndarray]:
    """m(speed) of eq. 15 (1 from m_h on) and its slope dm/d(speed)."""
    x = np.minimum(speed / m_h, 1.0)
    return x**3 * (10.0 + x * (-15.0 + 6.0 * x)), 30.0 * x**2 * (1.0 - x) ** 2 / m_h


def tighten(fe, margin: float, m_W0: np.ndarray, m_W1: np.ndarray, m_w: float) -> Tightened:
    """A field evaluation ``fe`` minus a margin, value and rate."""
    return Tightened(float(fe.value) - margin, fe.W0 - m_W0, fe.W1 - m_W1, float(fe.w) - m_w)


class RobustFields:
    """``FieldsFn`` of shields.filter for the robust shield (docs/SHIELD.md, R5).

    F-bar_l = F-bar(p^, v^) - delta_F and F-hat_l = F-hat(p^) - delta_F_hat, values and
    rates. The robots' row (31r) keeps F-bar_l as it evolves while the frame is held
    (p^, v^ fixed): the field's rate less the measured human's positional share
    H_p = dF/dp_o . v^ and less delta_F's rate; the total row (31) and the approach
    test keep H_p in.
    """

    #: m, step of the central difference of F-bar along v^ that gives H_p
    STEP = 1e-4

    def __init__(self, bounds: PerceptionBounds) -> None:
        self.bounds = bounds

    def __call__(self, state: ShieldState):
        from shields.filter import FieldSet, evaluate_tick_fields  # filter imports us not

        fs = evaluate_tick_fields(state)
        if state.human_p.shape[0] == 0 or self.bounds.is_zero:
            return fs
        _check_points(state, self.bounds)
        m = margins(state, self.bounds)
        field = (m.field, m.field_W0, m.field_W1, m.field_w)
        total = tighten(fs.total, *field)
        held = replace(total, w=total.w - positional_share(state, self.STEP))
        return FieldSet(total, held,
                        tighten(fs.lower, m.lower, m.lower_W0, m.lower_W1, m.lower_w))


def positional_share(state: ShieldState, step: float) -> float:
    """dF-bar/dp_o . v^: the part of the field's rate due to the human's points moving
    at v^ (central difference of F-bar(p^ + h v^, v^) in h; exact up to O(h^2))."""
    from shields.field import evaluate_field

    v = state.human_v
    if not np.any(v):
        return 0.0

    def at(h: float) -> float:
        return float(evaluate_field(state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1,
                                    state.human_p + h * v, v, np.zeros_like(v),
                                    m_h=state.m_h, f_min=state.f_min).value)

    return (at(step) - at(-step)) / (2.0 * step)


class RobustClearances:
    """``ClearancesFn`` of shields.filter: bone capsules inflated by the larger r of their
    two points (R6), and the human's closing speed raised by the mean velocity error."""

    def __init__(self, bounds: PerceptionBounds) -> None:
        self.bounds = bounds

    def __call__(self, state: ShieldState) -> Clearances | None:
        if self.bounds.is_zero or not state.has_bodies or state.human_p.shape[0] == 0:
            return clearances(state)
        _check_points(state, self.bounds)
        bones = np.asarray(state.human_bones)
        grow = np.maximum(self.bounds.position[bones[:, 0]], self.bounds.position[bones[:, 1]])
        clr = clearances(replace(state, bone_radius=np.asarray(state.bone_radius) + grow))
        if clr is None:
            return None
        mean_speed = float(np.mean(self.bounds.speed))
        closing = np.minimum(clr.human_closing + float(np.mean(self.bounds.velocity)), mean_speed)
        return replace(clr, human_closing=np.maximum(closing, clr.human_closing))


def _check_points(state: ShieldState, bounds: PerceptionBounds) -> None:
    if bounds.position.shape[0] != state.human_p.shape[0]:
        raise ShieldConfigError(
            f"PerceptionBounds has {bounds.position.shape[0]} points, the state "
            f"{state.human_p.shape[0]}")
