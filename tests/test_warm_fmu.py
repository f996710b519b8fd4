"""Warm FMU instances for sweeps, and one BLAS thread per sweep worker.

Inside :func:`dynotools.fmu.runtime.warm_instances` a thread keeps its DriverVehicle instance and resets
it (fmi2Reset / fmi3Reset) for the next run instead of unpacking, loading and instantiating again. A
run on a reset instance must give the same numbers, bit for bit, as a run on a fresh one, also after a
run of another vehicle (other parameters) on it.
"""

import os
from pathlib import Path

import numpy as np
import pytest

from dynotools.cycle import load_cycle
from dynotools.fmu.build import default_fmu
from dynotools.fmu.runtime import FmuModel, close_warm_instances, vehicle_parameters, warm_instances
from dynotools.fmu.simulate import simulate_cycle
from dynotools.pipelines.workers import SINGLE_THREAD_ENV, local_executor
from dynotools.vehicle import load_vehicle


@pytest.fixture
def ece15():
    return load_cycle("ece15")


@pytest.fixture(autouse=True)
def no_idle_instances():
    close_warm_instances()
    yield
    close_warm_instances()


def _same_run(a, b):
    assert a.outputs.keys() == b.outputs.keys()
    for name in a.outputs:
        assert np.array_equal(a.outputs[name], b.outputs[name]), name
    assert np.array_equal(a.driven.speed_mps, b.driven.speed_mps)
    assert a.parameters == b.parameters


@pytest.mark.parametrize("fmi_version", ["2", "3"])
def test_a_reset_instance_drives_as_a_fresh_one(ece15, fmi_version):
    fmu = default_fmu(fmi_version)
    fresh_paper = simulate_cycle(ece15, "paper", fmu_path=fmu, step_s=0.02)
    fresh_weak = simulate_cycle(ece15, "weak30kw", fmu_path=fmu, step_s=0.02)
    with warm_instances():
        warm_weak = simulate_cycle(ece15, "weak30kw", fmu_path=fmu, step_s=0.02)
        warm_paper = simulate_cycle(ece15, "paper", fmu_path=fmu, step_s=0.02)  # the weak30kw instance, reset
        with FmuModel(fmu) as probe:  # the runs above gave their instance back
            assert probe.reused_instance
    _same_run(fresh_weak, warm_weak)
    _same_run(fresh_paper, warm_paper)
    # the two vehicles differ, so equal runs are not an accident of equal parameters
    assert not np.array_equal(fresh_paper.outputs["P_wheel"], fresh_weak.outputs["P_wheel"])


def test_one_instance_per_thread_and_file_and_failed_runs_are_not_kept(ece15):
    parameters = vehicle_parameters(load_vehicle("paper"))
    with warm_instances():
        first = FmuModel(defaults=parameters)
        unpacked = first.unpacked_dir
        first.close()
        assert unpacked.is_dir()  # kept, terminated, for the next model
        second = FmuModel(defaults=parameters)
        assert second.reused_instance and second.unpacked_dir == unpacked
        assert second.time_s == 0.0 and second.outputs()["s"] == 0.0
        second.step(0.1, {"v_ref": 5.0, "a_ref": 0.0})
        raise_from = second.mark_failed("a check of the caller")  # a failed run is freed, not kept
        assert "a check of the caller" in str(raise_from)
        second.close()
        assert not unpacked.exists()
        third = FmuModel(defaults=parameters)
        assert not third.reused_instance
        third.close()
    with FmuModel(defaults=parameters) as outside:  # outside the block: a fresh instance as always
        assert not outside.reused_instance
    close_warm_instances()
    assert not third.unpacked_dir.exists()


def _blas_threads_after_a_product() -> tuple[int, dict]:
    """In a worker: this process's thread count after a BLAS product, and the pinning variables."""
    import numpy

    a = numpy.random.default_rng(1).random((300, 300))
    for _ in range(5):
        a = a @ a / 300.0
    return len(os.listdir("/proc/self/task")), {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
def test_local_workers_run_blas_on_one_thread():
    with local_executor(1) as pool:
        threads, environ = pool.submit(_blas_threads_after_a_product).result(timeout=120)
    assert environ == SINGLE_THREAD_ENV
    assert threads == 1  # no OpenBLAS threads beside the worker's own
