"""palpsim.plant."""
