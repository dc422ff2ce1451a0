"""palpsim.operator."""
