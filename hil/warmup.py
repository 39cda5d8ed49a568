"""Compile (or load from numba's on-disk cache) every kernel before a flight's clock starts.

A cold cache compiles for tens of seconds (about 80 s on a slow 2-core machine): done after the
link is open, the board or plant waiting for the companion's first HEARTBEAT gives up (the
plant's ``--wait``, 30 s by default) and the flight never starts. So ``fly``, ``sitl`` and the
bench compile here first, before they start a plant or open a link; ``ftfosmc warmup`` fills
the cache ahead of time. Each call is a no-op once a process has its kernels."""

from __future__ import annotations

import time


def companion_kernels() -> dict[str, float]:
    """The control step's kernels (fractional bank, fused cascade, ESKF): seconds spent on each,
    empty without numba. The wire's checksum kernel compiles when :mod:`firmware_link.fastwire`
    is imported."""
    from controller import eskf, kernels

    if not kernels.available():
        return {}
    from controller.cascade import CascadeController
    from controller.model import vehicle_model_from_sim
    from sim.vehicle import load_vehicle

    spent: dict[str, float] = {}
    t0 = time.perf_counter()
    kernels.warmup()
    spent["fractional bank"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # The fused step's types are those of any parameter set: the paper's vehicle compiles it.
    CascadeController(vehicle_model_from_sim(load_vehicle("paper")), "ftfosmc", 1e-3, kernel="numba")
    spent["FTFOSMC cascade"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    eskf.warmup()
    spent["ESKF"] = time.perf_counter() - t0
    return spent


def plant_kernels() -> dict[str, float]:
    """The plant's step and the IMU's sample (each compiles when it is built): seconds spent."""
    from controller import kernels

    if not kernels.available():
        return {}
    from sim.plant import Plant
    from sim.sensors import SensorSuite, load_sensor_profile
    from sim.vehicle import load_vehicle

    t0 = time.perf_counter()
    vehicle = load_vehicle("paper")
    Plant(vehicle, model="rigid-body")
    SensorSuite(load_sensor_profile("rtk"), vehicle.gravity_m_s2)
    return {"plant and IMU": time.perf_counter() - t0}
