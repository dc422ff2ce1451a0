"""palpsim.report."""
