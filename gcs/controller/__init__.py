"""Pure-numpy control core (no I/O): frame geometry, mixer and the NDI law."""
