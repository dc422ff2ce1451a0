"""palpsim.experiments."""
