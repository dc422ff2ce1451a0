"""palpsim.runtime."""
