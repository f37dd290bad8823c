"""The MAVLink contract between the vehicle and the station (docs/architecture.md §5).

What both ends must agree on, in one package that both import (the station never
imports the simulated vehicle, and the vehicle never imports the station):

- ``dialect``: pymavlink with MAVLink 2 and common.xml, the identities, field sizes
  and rates, and the UDP receive both ends use;
- ``parameters``: every parameter's name, range, type and default;
- ``commands``: command and failure ids and their results;
- ``estimates``: the onboard-estimate and change-event wire format, both halves;
- ``excitation``: the multisine the EXC_* parameters describe, the FTR estimator whose
  bins are its harmonics, and the known actuator both ends compensate.

It imports only pymavlink and the pure core (``gcs.estimator``, ``gcs.controller``).
"""
