"""palpsim.device."""
