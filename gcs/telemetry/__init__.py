"""MAVLink link, decoding to samples, parameter and command clients, log readers."""
