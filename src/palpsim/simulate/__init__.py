"""palpsim.simulate."""
