"""palpsim.control."""
