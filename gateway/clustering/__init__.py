"""ARSCA road anomaly report stream clustering (thesis chapter 4)."""
