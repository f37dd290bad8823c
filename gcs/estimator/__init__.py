"""Pure-numpy estimation core (no I/O): FTR, derivatives, multisine design, RLS."""
