"""``gcs onboard``: the estimator on a companion computer next to the autopilot.

- ``estimator``: the autopilot's stream in, the contract's onboard estimates and
  change events out (no sockets);
- ``companion``: the program: the autopilot and ground links, routing between them,
  the companion's own messages;
- ``command``: the ``gcs onboard`` command line.

It is station-side code run on the vehicle: it never imports the simulated vehicle.
Nothing is imported here, so ``gcs --help`` stays quick: import the modules.
"""
