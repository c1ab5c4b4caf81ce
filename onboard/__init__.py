"""v2c2v onboard: the vehicle side (estimation, detection, runtime)."""
