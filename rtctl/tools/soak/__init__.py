"""rtctl soak: a long run of the daemon against emulated drives, its measurements, invariants and report."""
