"""The linearised Fossen baseline: damping slope at the RMS speed, exact ZOH, Predictor shape."""

import numpy as np
import pytest

from kpiod.sim.fossen_linear import FossenLinear
from kpiod.vehicle import RigidBody


def test_constant_force_settles_where_linearised_damping_balances_it():
    model = FossenLinear([0.4, 0.3, 0.2, 0.5])
    b = RigidBody()
    assert model.damping[0] == pytest.approx(b.damp_linear[0] + 2 * b.damp_quadratic[0] * 0.4)
    force = np.array([40.0, -20.0, 10.0, 2.0])
    nu = model.rollout_nu(np.zeros(4), np.tile(force, (500, 1)))
    assert nu[-1] == pytest.approx((force + model.bias) / model.damping, rel=1e-6)


def test_zero_rms_leaves_the_undamped_axes_integrating():
    model = FossenLinear([0.0, 0.0, 0.0, 0.0])
    nu = model.rollout_nu(np.zeros(4), np.tile([0.0, 1.0, 0.0, 0.0], (25, 1)))
    assert nu[-1, 1] == pytest.approx(1.0 / (RigidBody().mass_kg + RigidBody().added_mass[1]))


def test_rollout_has_the_predictor_shape_and_integrates_the_pose():
    model = FossenLinear([0.4, 0.3, 0.2, 0.5])
    y0 = np.array([1.0, 2.0, 3.0, np.pi / 2, 0.5, 0.0, 0.0, 0.0])
    Y = model.rollout(y0, np.zeros((10, 4)), relift=False)
    assert Y.shape == (11, 8) and np.array_equal(Y[0], y0)
    assert Y[1, 1] == pytest.approx(2.0 + 0.04 * 0.5)  # heading east: surge moves +y
    with pytest.raises(ValueError):
        FossenLinear([0.1, 0.2])
