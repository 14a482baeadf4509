"""wbil.learning."""
