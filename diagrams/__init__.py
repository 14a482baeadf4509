"""wbil.diagrams."""
