"""Layer 5, the tools behind the commands: compare, tune, bench and the run report."""
