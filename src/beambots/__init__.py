"""beambots: a formally checked safety layer for Python robots."""
