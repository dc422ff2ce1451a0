"""palpsim.ui."""
