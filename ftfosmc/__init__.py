"""ftfosmc's Python API: fly a scenario with the bundled laws or your own.

    from ftfosmc import simulate, sitl, Law, LawOutput

    result = simulate("paper-2")                       # the paper's scenario 2, FTFOSMC, truth-fed
    print(result.metrics()["axes"]["x"]["rmse"], result.verdict()["flight_ok"])

    class MyLaw(Law):                                  # three axes at once; see controller.laws.Law
        ...
    result = simulate("hover", position_law=MyLaw(...))  # the rest of the stack as ever

The same flight runs in-process (:func:`simulate`) or over MAVLink against the bundled plant in
its own process (:func:`sitl`). A flight is judged as the commands judge it: ``result.verdict()``
(in-process) or ``metrics["flight_ok"]`` (SITL), never only its exit.
"""

from __future__ import annotations

from hil.kernel_cache import use_user_cache

use_user_cache()  # numba's cache: one per user (hil.kernel_cache), chosen before numba is imported

from controller.cascade import StateEstimate  # noqa: E402
from controller.laws import Law, LawOutput  # noqa: E402
from controller.reference import ReferenceSample  # noqa: E402

__all__ = ["Law", "LawOutput", "ReferenceSample", "StateEstimate", "load_scenario", "simulate", "sitl"]


def load_scenario(name_or_path: str = "paper-2", **overrides):
    """A bundled scenario (``paper-1``, ``paper-2``, ``hover``, ``circle``, ``fan-gust``) or a TOML
    path; ``model``, ``duration_s``, ``vehicle`` override the file's."""
    from hil.scenario_file import load_scenario as load

    return load(name_or_path, **overrides)


def _scenario(scenario, model, duration_s, vehicle):
    if isinstance(scenario, str):
        return load_scenario(scenario, model=model, duration_s=duration_s, vehicle=vehicle)
    return scenario


def simulate(scenario="paper-2", *, law: str = "ftfosmc", position_law: Law | None = None,
             attitude_law: Law | None = None, estimator: str = "truth", model: str | None = None,
             duration_s: float | None = None, vehicle: str | None = None, gains: str | None = None,
             r: float | None = None, telemetry=None):  # fmt: skip
    """Fly ``scenario`` in this process through every phase (arm, take off, the mission, land) and
    return the :class:`hil.results.FlightResult` (``.metrics()``, ``.verdict()``, ``.full_record``).

    ``law``: the bundled law for both loops (``ftfosmc``, ``fosmc``, ``bsmc``); ``position_law``,
    ``attitude_law``: laws of your own for either loop (a :class:`Law`), the other loop keeping
    ``law``. ``estimator``: ``truth`` (the paper's conditions), ``eskf`` or ``mahony`` on the
    scenario's simulated sensors."""
    from hil.runner import run_flight

    sc = _scenario(scenario, model, duration_s, vehicle)
    laws = (position_law, attitude_law) if position_law is not None or attitude_law is not None else None
    return run_flight(sc, law, r=r, estimator=estimator, gains=gains, telemetry=telemetry, laws=laws)


def sitl(scenario="paper-2", *, law: str = "ftfosmc", position_law: Law | None = None,
         attitude_law: Law | None = None, mode: str = "motors", realtime: bool = False, rate_hz: float | None = None,
         model: str | None = "rigid-body", duration_s: float | None = None, vehicle: str | None = None,
         gains: str | None = None, tlog=None):  # fmt: skip
    """Fly ``scenario`` over MAVLink: the bundled plant in its own process, the companion loop here
    (as ``ftfosmc sitl``), lockstep unless ``realtime``. Returns ``(metrics, result)``: the metrics
    ``ftfosmc sitl`` writes (``metrics["flight_ok"]``, the loop's timing, the link's counters) and the
    flight's record. Laws of your own as for :func:`simulate`."""
    from hil.build import install_laws
    from hil.sitl import run_sitl

    sc = _scenario(scenario, model, duration_s, vehicle)
    custom = position_law is not None or attitude_law is not None

    def hook(companion):
        if custom:
            install_laws(companion.core.cascade, position_law, attitude_law)

    arg = scenario if isinstance(scenario, str) else sc.name
    return run_sitl(sc, arg, law=law, mode=mode, realtime=realtime, rate=rate_hz, model=model, duration=duration_s,
                    gains=gains, vehicle=vehicle, tlog=tlog, kernel="python" if custom else None,
                    companion_hook=hook)  # fmt: skip
