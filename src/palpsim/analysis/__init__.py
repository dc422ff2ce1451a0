"""palpsim.analysis."""
