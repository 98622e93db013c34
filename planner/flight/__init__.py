"""planner.flight: the flight-software mockup, a capture flown in closed loop on a simulated vehicle.

* :mod:`~planner.flight.mockup`  the loop of a flight computer: sense, command ``tau - K e`` at
  the control rate, replan with ``continue`` and ``start.hold`` through the plan function its
  caller gives (this process's planner, or a service's over Zenoh: ``service.batch``); the
  flight's judgement and its printed account (settings with their reasoning in ``flight.toml``);
* :mod:`~planner.flight.plant`   the plant: the planner's model carrying the true (mismatched)
  vehicle, built from a request and a mismatch; with failed drives the planner's fault dynamics;
* :mod:`~planner.flight.events`  drives failing in flight (``--fault LEG:MODE@T``) and dropouts
  (``--dropout T:D``): what the drives give and what the loop knows, instant by instant;
* :mod:`~planner.flight.settings` the flight settings (``flight.toml``: the loop, the targets,
  the inputs' physical ranges, the detection delay), read strictly, shared by plant and loop.

Nothing here imports the service: the plan function is passed in.
"""
