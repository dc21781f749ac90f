"""Plant physics: energy, steady surge, attitude behaviour in STABILIZE vs MANUAL, accuracy."""

import dataclasses
import math

import numpy as np

from kpiod.sim.plant import Plant, WaterCurrent
from kpiod.sim.vehicle import SimConfig, SimVehicle
from kpiod.vehicle import ALLOCATION, RigidBody

NEUTRAL = dataclasses.replace(RigidBody(), volume_m3=RigidBody().mass_kg / RigidBody().rho_kg_m3)
NU0 = (0.5, -0.3, 0.2, 0.4, -0.3, 0.8)


def _energies(plant, seconds, energy):
    dt, out = 0.01, []
    for i in range(int(seconds / dt)):
        plant.step(np.zeros(8), i * dt, dt)
        out.append(energy(plant))
    return np.array(out)


def test_kinetic_energy_only_decays_when_neutral_without_current_or_input():
    body = dataclasses.replace(NEUTRAL, r_b_m=(0.0, 0.0, 0.0))  # no restoring moment either
    plant = Plant(body)
    plant.set_state((0, 0, 3, 0, 0, 0), NU0)
    e0 = plant.kinetic_energy()
    ke = _energies(plant, 5.0, Plant.kinetic_energy)
    assert np.all(np.diff(ke) <= 1e-12 * e0)
    assert ke[0] < e0 and ke[-1] < 0.05 * e0


def test_mechanical_energy_decays_with_the_righting_moment():
    plant = Plant(NEUTRAL)  # BG = 1 cm: kinetic + restoring potential is what dissipates
    plant.set_state((0, 0, 3, 0.3, -0.2, 0), NU0)
    e0 = plant.kinetic_energy() + plant.restoring_potential()
    e = _energies(plant, 5.0, lambda p: p.kinetic_energy() + p.restoring_potential())
    assert np.all(np.diff(e) <= 1e-12 * e0)


def test_net_buoyancy_sinks_slowly_and_survives_a_payload():
    for scale in (1.0, 1.5):
        plant = Plant(mass_scale=scale)
        assert math.isclose(plant.weight_n - plant.buoyancy_n, 0.98, abs_tol=0.01)
        for i in range(2000):
            plant.step(np.zeros(8), i * 0.01, 0.01)
        w = plant.nu6()[2]
        d_lin, d_quad = RigidBody().damp_linear[2], RigidBody().damp_quadratic[2]
        assert math.isclose(d_lin * w + d_quad * w * w, plant.weight_n - plant.buoyancy_n,
                            rel_tol=1e-3)


def _run(mode, forward_pwm, seconds, **cfg):
    v = SimVehicle(SimConfig(delay_s=0.0, mode=mode, **cfg), with_sensors=False)
    v.arm()
    pitch = []
    for _ in range(int(seconds * 25)):
        v.step_tick((1500, 1500, 1500, 1500, forward_pwm, 1500))
        pitch.append(v.true_state()[0][4])
    return v, np.array(pitch)


def test_stabilize_keeps_pitch_small_under_half_surge():
    _, pitch = _run("stabilize", 1700, 20.0)
    assert np.max(np.abs(pitch)) < math.radians(10.0)
    assert abs(pitch[-1]) < math.radians(1.0)


def test_manual_pitches_over_under_large_surge():
    _, pitch = _run("manual", 1800, 10.0)
    assert np.max(np.abs(pitch)) > math.radians(60.0)


def test_steady_surge_speed_balances_thrust_and_damping():
    v, _ = _run("stabilize", 1700, 20.0)
    u = v.true_state()[1][0]
    thrust_x = float((ALLOCATION @ v.plant.thrust_n)[0])
    b = RigidBody()
    assert u > 0.3
    assert math.isclose(b.damp_linear[0] * u + b.damp_quadratic[0] * u * u, thrust_x,
                        rel_tol=0.01)


def test_default_substeps_are_accurate_against_a_fine_step():
    def final(substeps):
        v = SimVehicle(SimConfig(delay_s=0.0, substeps=substeps, current_mps=(0.2, 0.1, 0.0),
                                 current_amplitude_mps=(0.1, 0.0, 0.0), current_period_s=10.0),
                       with_sensors=False)
        v.arm()
        for k in range(250):
            v.step_tick((1500, 1500, 1600 if k < 100 else 1450, 1650, 1750, 1350))
        return v.true_state()
    (eta4, nu4), (eta32, nu32) = final(4), final(32)
    assert np.max(np.abs(eta4[:3] - eta32[:3])) < 0.01  # m after 10 s
    assert np.max(np.abs(nu4 - nu32)) < 0.01


def test_current_drifts_an_unpowered_vehicle_with_the_water():
    plant = Plant(NEUTRAL, current=WaterCurrent(mean_mps=(0.3, 0.0, 0.0)))
    plant.set_state((0, 0, 3, 0, 0, math.pi / 2), (0,) * 6)  # facing east: the current is sway
    for i in range(3000):
        plant.step(np.zeros(8), i * 0.01, 0.01)
    eta, nu = plant.eta6(), plant.nu6()
    assert math.isclose(nu[1], -0.3, abs_tol=0.01) and abs(nu[0]) < 0.01
    assert eta[0] > 5.0


def test_yaw_is_unwrapped_across_pi():
    plant = Plant()
    plant.set_state((0, 0, 3, 0, 0, 3.0), (0, 0, 0, 0, 0, 1.0))
    for i in range(100):
        plant.step(np.zeros(8), i * 0.01, 0.01)
    assert plant.eta6()[5] > math.pi
