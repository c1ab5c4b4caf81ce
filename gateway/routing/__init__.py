"""Safety- and comfort-based route planning (thesis chapters 6–7)."""
