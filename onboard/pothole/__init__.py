"""The multi-phase pothole impact model and the UKF mode-confidence detector (thesis chapter 2)."""
