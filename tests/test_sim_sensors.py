"""Sensors: DVL rate by altitude, validity, seeded dropouts, fault injection, other streams."""

import math

import numpy as np
import pytest

from kpiod.sim.sensors import (
    AttitudeSample,
    DvlPositionSample,
    DvlVelocitySample,
    PressureSample,
    SensorConfig,
    Sensors,
)


class StillPlant:
    """A stand-in plant moving at a constant body velocity at a fixed depth and heading."""

    def __init__(self, depth=3.0, nu=(0.3, 0.1, 0.0, 0.0, 0.0, 0.0), yaw=0.5):
        self.depth, self.nu, self.yaw = depth, np.array(nu, dtype=float), yaw

    def eta6(self):
        return np.array([0.0, 0.0, self.depth, 0.0, 0.0, self.yaw])

    def nu6(self):
        return self.nu.copy()

    def attitude(self):
        return (0.0, 0.0, self.yaw, *self.nu[3:])


def _collect(sensors, plant, seconds, dt=0.01):
    events = []
    for i in range(1, int(round(seconds / dt)) + 1):
        sensors.sample(i * dt, plant)
        events += sensors.due(i * dt)
    return events


def _dvl(events):
    return [e for e in events if isinstance(e, DvlVelocitySample)]


@pytest.mark.parametrize("altitude, rate_hz", [(0.4, 15.0), (2.0, 10.0), (5.0, 5.5),
                                               (20.0, 7.5), (45.0, 3.0)])
def test_dvl_report_rate_follows_the_altitude_table(altitude, rate_hz):
    sensors = Sensors(SensorConfig(dvl_dropout_prob=0.0), seed=1, seafloor_depth_m=3.0 + altitude)
    reports = _dvl(_collect(sensors, StillPlant(depth=3.0), 20.0))
    intervals = np.array([r.time_ms for r in reports[1:]]) / 1e3
    assert np.mean(intervals) == pytest.approx(1.0 / rate_hz, rel=0.03)
    assert all(r.velocity_valid for r in reports)
    assert reports[0].altitude == pytest.approx(altitude, abs=0.03)


def test_dvl_is_invalid_beyond_range_with_zeros_and_altitude_minus_one():
    sensors = Sensors(SensorConfig(), seed=1, seafloor_depth_m=80.0)
    reports = _dvl(_collect(sensors, StillPlant(depth=3.0), 5.0))
    assert reports and all(not r.velocity_valid for r in reports)
    assert all((r.vx, r.vy, r.vz, r.altitude) == (0.0, 0.0, 0.0, -1.0) for r in reports)


def test_dvl_dropouts_are_seeded():
    def pattern(seed):
        s = Sensors(SensorConfig(dvl_dropout_prob=0.2), seed=seed, seafloor_depth_m=4.0)
        return [r.velocity_valid for r in _dvl(_collect(s, StillPlant(), 60.0))]
    a, b, c = pattern(3), pattern(3), pattern(4)
    assert a == b and a != c
    assert 0.1 < 1.0 - np.mean(a) < 0.3


def test_dvl_velocity_has_noise_scale_error_latency_and_stamps():
    cfg = SensorConfig(dvl_dropout_prob=0.0)
    sensors = Sensors(cfg, seed=2, seafloor_depth_m=5.0)
    plant = StillPlant()
    reports = _dvl(_collect(sensors, plant, 60.0))
    vx = np.array([r.vx for r in reports])
    assert np.mean(vx) == pytest.approx(sensors.dvl_scale * 0.3, abs=0.002)
    assert np.std(vx) == pytest.approx(0.005, rel=0.25)
    for r in reports:
        tov_s = (r.time_of_validity_us - cfg.epoch_us) * 1e-6
        assert r.t == pytest.approx(tov_s + cfg.dvl_latency_s)
        assert r.time_of_transmission_us - r.time_of_validity_us == 100_000


def test_injected_silence_and_invalid_intervals():
    sensors = Sensors(SensorConfig(dvl_dropout_prob=0.0), seed=1, seafloor_depth_m=5.0)
    sensors.inject_dvl_silence(2.0, 4.0)
    sensors.inject_dvl_invalid(6.0, 7.0)
    events = _collect(sensors, StillPlant(), 10.0)
    lat = sensors.config.dvl_latency_s
    dvl = _dvl(events)
    ping = [round(r.t - lat, 6) for r in dvl]
    assert not any(2.0 <= t < 4.0 for t in ping)
    assert not any(2.0 <= round(e.t - lat, 6) < 4.0
                   for e in events if isinstance(e, DvlPositionSample))
    assert all(r.velocity_valid == (not 6.0 <= t < 7.0) for r, t in zip(dvl, ping, strict=True))
    after_gap = next(r for r, t in zip(dvl, ping, strict=True) if t >= 4.0)
    assert after_gap.time_ms > 2000.0


def test_dead_reckoning_integrates_in_the_frame_at_reset():
    sensors = Sensors(SensorConfig(dvl_dropout_prob=0.0, dvl_sigma_mps=0.0, dvl_scale_sigma=0.0),
                      seed=1, seafloor_depth_m=5.0)
    events = _collect(sensors, StillPlant(nu=(0.3, 0.1, 0, 0, 0, 0), yaw=1.0), 10.0)
    pos = [e for e in events if isinstance(e, DvlPositionSample)]
    assert len(pos) == pytest.approx(50, abs=2)  # 5 Hz
    last = pos[-1]
    travelled = last.x / 0.3
    assert travelled == pytest.approx(10.0 - 0.2, abs=0.4)  # frame at reset: x forward
    assert last.y == pytest.approx(travelled * 0.1, abs=0.05) and last.yaw == 0.0


def test_pressure_and_attitude_rates_and_noise():
    cfg = SensorConfig()
    sensors = Sensors(cfg, seed=5)
    events = _collect(sensors, StillPlant(depth=4.0, yaw=math.pi - 0.001), 20.0)
    p = [e for e in events if isinstance(e, PressureSample)]
    a = [e for e in events if isinstance(e, AttitudeSample)]
    assert len(p) == 400 and len(a) == 500
    depth = (np.array([e.press_abs_hpa for e in p]) - cfg.surface_pressure_hpa) * 100 / 9806.65
    assert np.mean(depth) == pytest.approx(4.0, abs=0.001)
    assert np.std(depth) == pytest.approx(0.002, rel=0.2)
    yaw = np.array([e.yaw for e in a])
    assert np.all(np.abs(yaw) <= math.pi) and np.any(yaw < 0)  # wrapped across ±π
    assert np.std(np.unwrap(yaw)) == pytest.approx(math.radians(0.5), rel=0.2)
