"""planner.flight: the flight-software mockup, a capture flown in closed loop on a simulated vehicle.

* :mod:`~planner.flight.mockup`  the loop of a flight computer: sense, command ``tau - K e`` at
  the control rate, replan with ``continue`` and ``start.hold``; the flight's judgement
  (settings with their reasoning in ``flight.toml``);
* :mod:`~planner.flight.plant`   the plant: the planner's model carrying the true (mismatched)
  vehicle.
"""
