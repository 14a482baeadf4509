"""wbil.systems."""
