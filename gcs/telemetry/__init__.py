"""MAVLink link, decoding to samples, parameter and command clients, tlog record and replay."""
