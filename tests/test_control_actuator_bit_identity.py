"""`RcActuator` against a frozen copy of its implementation before the speed-up (main 77ef55d):
on random force requests, in both modes, `apply` gives the same sticks, applied force and
saturation flags bit for bit, and `force_from_sticks` the same force and thruster forces.

Everything from `# ---- REFERENCE` to `# ---- END REFERENCE` is that copy, unchanged but for the
class name; it is the specification the fast code is compared with, not code to maintain."""

from __future__ import annotations

import math
from bisect import bisect_left

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kpiod.control.actuator import RcActuator
from kpiod.vehicle import ALLOCATION, MOTOR_FACTORS, T200

# ---- REFERENCE: kpiod/control/actuator.py at main 77ef55d --------------------------------------
SURGE, SWAY, HEAVE, YAW = 0, 1, 2, 3
HOLD_COUPLING_MIN_N = 1.0
YAW_DEAD_ZONE = 40.0 / 400.0
_COLUMN = (4, 5, 3, 2)
_FORCE_ROW = (0, 1, 2, 5)
_ROLL, _PITCH = 0, 1
MODES = ("stabilize", "manual")


def _interp(x: float, xs: list[float], ys: list[float]) -> float:
    """Piecewise-linear interpolation on increasing xs, clamped at the ends (pure floats)."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect_left(xs, x)
    x0, x1 = xs[i - 1], xs[i]
    return ys[i - 1] + (ys[i] - ys[i - 1]) * (x - x0) / (x1 - x0)


class ReferenceRcActuator:
    """REFERENCE: RcActuator as of main 77ef55d, frozen (do not edit; it is what `apply` must equal)."""

    def __init__(self, mode: str = "stabilize", battery_v: float = 16.0):
        if mode not in MODES:
            raise ValueError(f"actuator mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.t200 = T200(battery_v)
        self._thrust = [float(f) for f in self.t200.force_n]
        if len(self._thrust) != 201 or not np.allclose(np.diff(self.t200.pwm_us), 4.0):
            raise ValueError("the T200 table must be on the 1100–1900 µs grid in 4 µs steps")
        t = self._thrust
        self._thrust_step = [t[i + 1] - t[i] for i in range(200)] + [0.0]
        """t[i + 1] − t[i] per grid cell (N); 0 past the last point, so output +1 needs no branch."""
        self._factors = [[float(v) for v in row] for row in MOTOR_FACTORS]
        self._alloc = [[float(v) for v in ALLOCATION[r]] for r in _FORCE_ROW]
        # Sums over thrusters skip the zero entries of the allocation: a sum started at +0 is
        # never −0, so adding a ±0 term never changes it — the result is the full sum's, bit for
        # bit (thruster forces are finite).
        self._force_terms = [[(i, w) for i, w in enumerate(row) if w != 0.0] for row in self._alloc]
        self._axis_terms = [[(w, self._factors[i][_COLUMN[a]]) for i, w in self._force_terms[a]]
                            for a in range(4)]
        """Per axis, (allocation weight, stick factor) of each thruster the axis force sees."""
        self._yfl_factors = [(f[2], f[4], f[5]) for f in self._factors[:4]]
        """(yaw, forward, lateral) factors of the horizontal thrusters T1–T4."""
        self._rpt_factors = [(f[0], f[1], f[3]) for f in self._factors[4:]]
        """(roll, pitch, throttle) factors of the vertical thrusters T5–T8."""
        self.yaw_torque_max = self._single_axis_force(YAW, 1.0, physical=True)
        """N_max: the yaw moment of the horizontal group at full single-axis stick (N·m)."""
        grid = [i / 400.0 for i in range(0, 401)]
        self._positive = [self._branch(a, grid) for a in range(4)]
        self._negative = [self._branch(a, [-s for s in grid]) for a in range(4)]
        ends = [(self._single_axis_force(a, -1.0), self._single_axis_force(a, 1.0)) for a in range(4)]
        self.force_min = np.array([min(e) for e in ends])
        """Most negative single-axis force per axis (N, N·m)."""
        self.force_max = np.array([max(e) for e in ends])
        """Most positive single-axis force per axis (N, N·m)."""
        self._up = [e[1] > 0.0 for e in ends]  # does a positive stick give a positive force?
        outputs = [i / 400.0 for i in range(0, 401)]
        self._thrust_fwd = self._thrust_branch(outputs)
        self._thrust_rev = self._thrust_branch([-o for o in outputs])
        th = ALLOCATION[np.ix_((0, 1, 5), range(4))]  # X, Y, N rows of the horizontal thrusters
        self._h_pinv = [[float(v) for v in row] for row in np.linalg.pinv(th)]
        self._alloc_k = [float(v) for v in ALLOCATION[3]]
        self._alloc_m = [float(v) for v in ALLOCATION[4]]
        vertical = self._factors[4:]
        if any(abs(f[c]) != 1.0 for f in vertical for c in (_ROLL, _PITCH)):
            raise ValueError("the attitude hold needs roll and pitch factors of ±1 on the verticals")
        self._hold_terms = {c: (*row[4:], *(int(f[c] > 0.0) for f in vertical))
                            for c, row in ((_ROLL, self._alloc_k), (_PITCH, self._alloc_m))}
        """Per hold column: the moment arms of T5–T8, then per thruster 1 if its factor is +1
        (it sees output o + p), 0 if −1 (o − p)."""
        self._sticks = np.zeros(4)
        self._trial = np.zeros(4)
        self._force = np.zeros(4)
        self._motor = [0.0] * 8

    # --- forward model ---------------------------------------------------------------------
    def _thruster_force(self, output: float) -> float:
        """T200 force (N) for a motor output: the table's 4 µs grid is uniform in the output
        (index 100·(1 + u)), so the lookup is arithmetic, not a search."""
        x = 100.0 * (1.0 + (-1.0 if output < -1.0 else 1.0 if output > 1.0 else output))
        i = int(x)
        return self._thrust[i] + self._thrust_step[i] * (x - i)

    def _single_axis_force(self, axis: int, s: float, physical: bool = False) -> float:
        if axis == YAW and self.mode == "stabilize" and not physical:
            return self.yaw_torque_max * self.yaw_demand(s)
        thrust = self._thruster_force
        force = 0.0
        for weight, factor in self._axis_terms[axis]:
            force += weight * thrust(factor * s)
        return force

    @staticmethod
    def yaw_demand(s: float) -> float:
        """STABILIZE yaw-rate demand as a fraction of the maximum rate, after the 40 µs dead zone."""
        a = abs(s)
        if a <= YAW_DEAD_ZONE:
            return 0.0
        return math.copysign(min((a - YAW_DEAD_ZONE) / (1.0 - YAW_DEAD_ZONE), 1.0), s)

    def force_from_sticks(self, sticks, out: np.ndarray) -> np.ndarray:
        """Generalised force (X, Y, Z N; N N·m) the vehicle gets for sticks (surge, sway, heave, yaw).

        ArduSub's mixer: the yaw/forward/lateral group is divided by max(1, max|group|) (in
        STABILIZE the yaw stick stands in for the rate loop's output in that group). In STABILIZE
        the attitude hold is modelled at steady state (`_hold_outputs`): the verticals cancel the
        roll and pitch moments of the horizontal group, which sits 8.5 cm below the CG, and
        through the T200's asymmetric branches that effort changes the net heave force.
        """
        fwd, lat, thr, yaw = (float(sticks[0]), float(sticks[1]), float(sticks[2]),
                              float(sticks[3]))
        thrust = self._thruster_force
        manual = self.mode == "manual"
        yfl_max = 1.0
        for fy, ff, fl in self._yfl_factors:
            g = abs(yaw * fy + fwd * ff + lat * fl)
            yfl_max = g if g > yfl_max else yfl_max
        yaw_mix = yaw if manual else 0.0
        motor = self._motor
        for i, (fy, ff, fl) in enumerate(self._yfl_factors):
            motor[i] = thrust((yaw_mix * fy + fwd * ff + lat * fl) / yfl_max)
        roll, pitch = (0.0, 0.0) if manual else self._hold_outputs(motor, thr)
        rpt = [roll * fr + pitch * fp + thr * ft for fr, fp, ft in self._rpt_factors]
        rpt_max = 1.0
        for v in rpt:
            g = abs(v)
            rpt_max = g if g > rpt_max else rpt_max
        for i in range(4):
            motor[4 + i] = thrust(rpt[i] / rpt_max)
        for k in range(3 if not manual else 4):
            force = 0.0
            for i, weight in self._force_terms[k]:
                force += weight * motor[i]
            out[k] = force
        if not manual:
            out[YAW] = self.yaw_torque_max * self.yaw_demand(yaw) / yfl_max
        return out

    @property
    def thruster_forces(self) -> list[float]:
        """The eight thruster forces (N) of the last `force_from_sticks` call."""
        return self._motor

    def _hold_outputs(self, horizontal_forces: list[float], thr: float) -> tuple[float, float]:
        """Roll and pitch outputs of the vertical group that cancel the horizontal group's roll
        and pitch moments (N·m), each found by regula falsi on its own pattern (roll +,−,+,−; pitch
        −,−,+,+) around the throttle output: ArduSub's attitude loop at steady state."""
        k_h = m_h = 0.0
        for i in range(4):
            k_h += self._alloc_k[i] * horizontal_forces[i]
            m_h += self._alloc_m[i] * horizontal_forces[i]
        o = -thr  # vertical motors' throttle factor is −1
        thrust, moment = self._thruster_force, self._hold_moment
        ends: tuple[float, float] | None = None
        outputs = []
        for target, terms in ((-k_h, self._hold_terms[_ROLL]), (-m_h, self._hold_terms[_PITCH])):
            if abs(target) < 1e-9:  # nothing to hold: stay in the middle of the deadband
                outputs.append(0.0)
                continue

            # the moment is increasing and piecewise linear in p: Illinois regula falsi
            if ends is None:  # both columns start at p = ±1: outputs o ∓ 1 and o ± 1
                ends = (thrust(o - 1.0), thrust(o + 1.0))
            a, b = -1.0, 1.0
            fa = moment(ends[1], ends[0], terms, target)
            fb = moment(ends[0], ends[1], terms, target)
            if fa >= 0.0 or fb <= 0.0:  # beyond what the verticals can hold: saturate
                outputs.append(a if fa >= 0.0 else b)
                continue
            c = 0.0
            for _ in range(8):
                c = b - fb * (b - a) / (fb - fa)
                fc = moment(thrust(o - c), thrust(o + c), terms, target)
                if abs(fc) < 1e-3:
                    break
                if fc * fb < 0.0:
                    a, fa = b, fb
                else:
                    fa *= 0.5
                b, fb = c, fc
            outputs.append(c)
        return outputs[0], outputs[1]

    @staticmethod
    def _hold_moment(minus: float, plus: float, terms: tuple, target: float) -> float:
        """The verticals' moment (N·m) for hold output p around throttle output o, minus the
        moment to cancel, from the two thruster forces (N) a vertical can see: `minus` at output
        o − p (factor −1), `plus` at o + p (factor +1); summed in thruster order, from +0, as
        the full sum."""
        a5, a6, a7, a8, i5, i6, i7, i8 = terms
        force = (minus, plus)
        return 0.0 + a5 * force[i5] + a6 * force[i6] + a7 * force[i7] + a8 * force[i8] - target

    # --- inverse ---------------------------------------------------------------------------
    @staticmethod
    def _monotone(xs: list[float], ys: list[float]) -> tuple[list[float], list[float]]:
        """(|x|, y) from the last zero of |x| on, |x| strictly increasing: the deadband is jumped."""
        mags = [abs(x) for x in xs]
        edge = max(i for i, m in enumerate(mags) if m == 0.0)
        x_tab, y_tab = [0.0], [ys[edge]]
        for m, y in zip(mags[edge + 1:], ys[edge + 1:], strict=True):
            if m > x_tab[-1]:
                x_tab.append(m)
                y_tab.append(y)
        return x_tab, y_tab

    def _branch(self, axis: int, sticks: list[float]) -> tuple[list[float], list[float]]:
        """One branch of the single-axis curve: (|force|, stick) tables."""
        return self._monotone([self._single_axis_force(axis, s) for s in sticks], sticks)

    def _thrust_branch(self, outputs: list[float]) -> tuple[list[float], list[float]]:
        """One branch of the T200 curve: (|thrust|, motor output) tables."""
        return self._monotone([self._thruster_force(o) for o in outputs], outputs)

    def stick_for(self, axis: int, force: float) -> float:
        """Inverse single-axis curve: the stick whose single-axis force is `force` (|s| ≤ 1)."""
        if force == 0.0:
            return 0.0
        table = self._positive[axis] if (force > 0.0) == self._up[axis] else self._negative[axis]
        return _interp(abs(force), *table)

    def output_for_thrust(self, force: float) -> float:
        """Inverse T200 curve: the motor output in [−1, 1] giving thruster force `force` (N)."""
        if force == 0.0:
            return 0.0
        table = self._thrust_fwd if force > 0.0 else self._thrust_rev
        return _interp(abs(force), *table)

    def apply(self, u_req, sticks_out: np.ndarray, u_applied: np.ndarray,
              saturated: np.ndarray) -> np.ndarray:
        """Map a force request to sticks, project onto what ArduSub can do, report the result.

        Writes the sticks (surge, sway, heave, yaw) into `sticks_out`, the force the vehicle gets
        into `u_applied` and per-axis saturation flags into `saturated` (bool): an axis is
        saturated when its stick hit ±1 or the horizontal group had to be scaled down.
        """
        # Heave: the four verticals share one output, so the single-axis inverse is exact.
        # Horizontal: thruster forces by the minimum-norm allocation of (X, Y, N), each inverted
        # through the T200 curve, then the sticks that ArduSub's linear mixer maps closest to those
        # outputs (its factor columns are orthogonal with norm 2: s = Fᵀ·o / 4).
        x, y, z, n = (float(u_req[0]), float(u_req[1]), float(u_req[2]), float(u_req[3]))
        n_thrust = n if self.mode == "manual" else 0.0
        fwd = lat = yaw = 0.0
        f = self._factors
        for i in range(4):
            p = self._h_pinv[i]
            o = self.output_for_thrust(p[0] * x + p[1] * y + p[2] * n_thrust)
            yaw += f[i][2] * o / 4.0
            fwd += f[i][4] * o / 4.0
            lat += f[i][5] * o / 4.0
        if self.mode == "stabilize":
            yaw = self.stick_for(YAW, n)
        for a, s in ((SURGE, fwd), (SWAY, lat), (HEAVE, self.stick_for(HEAVE, z)), (YAW, yaw)):
            sticks_out[a] = min(max(s, -1.0), 1.0)
            saturated[a] = abs(s) >= 1.0
        fwd, lat, yaw = float(sticks_out[0]), float(sticks_out[1]), float(sticks_out[3])
        f = self._factors
        g = 1.0
        for i in range(4):
            m = abs(yaw * f[i][2] + fwd * f[i][4] + lat * f[i][5])
            g = m if m > g else g
        if g > 1.0:
            for a in (SURGE, SWAY, YAW):
                sticks_out[a] /= g
                saturated[a] = saturated[a] or sticks_out[a] != 0.0
        self.force_from_sticks(sticks_out, u_applied)
        if self.mode == "stabilize" and not saturated[HEAVE]:
            self._correct_heave(z, sticks_out, u_applied, saturated)
        return sticks_out

    def _correct_heave(self, z: float, sticks, u_applied, saturated) -> None:
        """Secant steps on the heave stick so that the full forward model (attitude hold
        included) gives the requested Z; keeps the best stick found and its force. Only where
        the attitude hold's coupling is significant (≥ HOLD_COUPLING_MIN_N): at hover, re-aiming
        small requests limit-cycles across the T200 deadband."""
        s0, z0 = float(sticks[HEAVE]), float(u_applied[HEAVE])
        best_err = abs(z0 - z)
        if best_err < 0.05 or abs(z0 - self._single_axis_force(HEAVE, s0)) < HOLD_COUPLING_MIN_N:
            return
        trial, force = self._trial, self._force
        trial[:] = sticks
        s1 = min(max(s0 + (0.02 if z < z0 else -0.02), -1.0), 1.0)  # heave +stick = up (Z < 0)
        for _ in range(2):
            trial[HEAVE] = s1
            self.force_from_sticks(trial, force)
            z1 = float(force[HEAVE])
            if abs(z1 - z) < best_err:
                best_err = abs(z1 - z)
                sticks[HEAVE] = s1
                saturated[HEAVE] = abs(s1) >= 1.0
                u_applied[:] = force
            if z1 == z0 or best_err < 0.05:
                break
            s0, z0, s1 = s1, z1, min(max(s1 + (z - z1) * (s1 - s0) / (z1 - z0), -1.0), 1.0)
# ---- END REFERENCE ----------------------------------------------------------------------------


def bits(values) -> list[str]:
    """Float values as hex strings: equal iff bit for bit equal (−0 ≠ +0)."""
    return [float(v).hex() for v in values]


def pair(mode: str, battery_v: float = 16.0) -> tuple[RcActuator, ReferenceRcActuator]:
    return RcActuator(mode, battery_v), ReferenceRcActuator(mode, battery_v)


def assert_same_apply(fast: RcActuator, ref: ReferenceRcActuator, u_req) -> np.ndarray:
    out = [(np.full(4, np.nan), np.full(4, np.nan), np.zeros(4, bool)) for _ in range(2)]
    fast.apply(np.asarray(u_req, dtype=float), *out[0])
    ref.apply(np.asarray(u_req, dtype=float), *out[1])
    (s, u, sat), (s_ref, u_ref, sat_ref) = out
    assert bits(s) == bits(s_ref), u_req
    assert bits(u) == bits(u_ref), u_req
    assert sat.tolist() == sat_ref.tolist(), u_req
    assert bits(fast.thruster_forces) == bits(ref.thruster_forces), u_req
    return sat


# requests up to ~1.6× the single-axis limits (X 137, Y 137, Z 158 N, N 26 N·m at 16 V): most
# axes free, many saturated, the horizontal group often scaled
REQUEST = st.tuples(st.floats(-220.0, 220.0), st.floats(-220.0, 220.0), st.floats(-250.0, 250.0),
                    st.floats(-45.0, 45.0))
SMALL = st.tuples(*[st.floats(-3.0, 3.0)] * 4)  # the T200 deadband and the hold's 1e-9 / 1 N gates
STICKS = st.tuples(*[st.floats(-1.2, 1.2)] * 4)
FAST = {mode: pair(mode) for mode in MODES}


@pytest.mark.parametrize("mode", MODES)
@settings(max_examples=400, deadline=None)
@given(u_req=st.one_of(REQUEST, SMALL))
def test_apply_equals_the_reference_bit_for_bit(mode, u_req):
    assert_same_apply(*FAST[mode], u_req)


@pytest.mark.parametrize("mode", MODES)
@settings(max_examples=300, deadline=None)
@given(sticks=STICKS)
def test_force_from_sticks_equals_the_reference_bit_for_bit(mode, sticks):
    fast, ref = FAST[mode]
    out, out_ref = np.full(4, np.nan), np.full(4, np.nan)
    fast.force_from_sticks(np.array(sticks), out)
    ref.force_from_sticks(np.array(sticks), out_ref)
    assert bits(out) == bits(out_ref)
    assert bits(fast.thruster_forces) == bits(ref.thruster_forces)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("battery_v", [12.0, 14.8, 16.0])
def test_apply_equals_the_reference_on_seeded_requests_at_each_battery_voltage(mode, battery_v):
    fast, ref = pair(mode, battery_v)
    rng = np.random.default_rng(7)
    limit = np.maximum(-fast.force_min, fast.force_max)
    flags = np.zeros(4)
    scale = rng.choice([0.25, 0.6, 1.6], (1500, 1))  # one request in three may saturate
    for u_req in rng.uniform(-1.0, 1.0, (1500, 4)) * scale * limit:
        flags += assert_same_apply(fast, ref, u_req)
    assert np.all((flags > 100) & (flags < 1400))  # every axis both free and saturated often


def test_the_heave_re_aim_is_exercised_and_still_equal():
    """STABILIZE requests where the attitude hold's heave coupling exceeds 1 N: the secant steps
    on the heave stick run (the applied Z differs from the single-axis curve's)."""
    fast, ref = pair("stabilize")
    re_aimed = 0
    for x in np.linspace(-130.0, 130.0, 27):
        for z in (-60.0, -20.0, 20.0, 60.0):
            assert_same_apply(fast, ref, (x, 0.5 * x, z, 0.0))
            s, u, sat = np.zeros(4), np.zeros(4), np.zeros(4, bool)
            fast.apply(np.array([x, 0.5 * x, z, 0.0]), s, u, sat)
            re_aimed += abs(fast.stick_for(HEAVE, z) - s[HEAVE]) > 1e-12
    assert re_aimed > 20


@pytest.mark.parametrize("axis", range(4))
def test_a_non_finite_request_is_a_clear_error(axis):
    request = np.zeros(4)
    request[axis] = math.nan
    with pytest.raises(ValueError, match="must be finite"):
        RcActuator().apply(request, np.zeros(4), np.zeros(4), np.zeros(4, dtype=bool))
