"""palpsim.tissue."""
