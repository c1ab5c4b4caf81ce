"""Cloud-selected semi-active damping modes (thesis chapter 5): quarter-car, expected cost, selection."""
