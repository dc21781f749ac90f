"""Simulator speed (measured, never asserted): `.venv/bin/pytest tests/bench -m bench -k sim`.

One round = 200 s of simulated time (5000 ticks) of plant + ArduSub emulation + sensors at the
default substeps; simulated seconds per wall second = 200 / mean."""

import pytest

from kpiod.sim.vehicle import SimConfig, SimVehicle

pytestmark = pytest.mark.bench
COMMAND = (1500, 1500, 1450, 1600, 1700, 1550)


def _run_200_s(with_sensors):
    v = SimVehicle(SimConfig(), with_sensors=with_sensors)
    v.arm()
    for _ in range(5000):
        v.step_tick(COMMAND)


@pytest.mark.parametrize("with_sensors", [True, False], ids=["plant+sensors", "plant"])
def test_bench_sim_200_s_run(benchmark, with_sensors):
    benchmark.pedantic(_run_200_s, args=(with_sensors,), rounds=3, iterations=1)
