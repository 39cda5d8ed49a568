"""A law of your own flown through the whole stack: a PD law with feedforward for the position loop.

    python docs/examples/my_law.py

The attitude loop keeps the bundled FTFOSMC; take-off, landing, the failsafes, the estimator and
the verdict are the same as for every flight.
"""

import numpy as np

from ftfosmc import Law, LawOutput, simulate


class PdLaw(Law):
    """u = (q̈_ref − f_known − kp e − kd ė) / b per axis, clipped to the loop's limits."""

    def __init__(self, kp=(16.0, 16.0, 25.0), kd=(8.0, 8.0, 10.0)):
        self.kp, self.kd = np.asarray(kp), np.asarray(kd)
        self.calls = 0

    def step(self, e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0, dde=None):
        self.calls += 1
        e, de = np.asarray(e), np.asarray(de)
        u = (np.asarray(qdd_ref) - np.asarray(f_known) - self.kp * e - self.kd * de) / np.asarray(b)
        clipped = np.clip(u, u_min, u_max)
        return LawOutput(clipped.tolist(), (self.kd * de + self.kp * e).tolist(), (u != clipped).tolist())


if __name__ == "__main__":
    law = PdLaw()
    result = simulate("paper-2", position_law=law)
    m = result.metrics()
    print({axis: round(m["axes"][axis]["rmse"], 4) for axis in "xyz"}, "flight_ok:", result.verdict()["flight_ok"],
          "steps of the law:", law.calls)
