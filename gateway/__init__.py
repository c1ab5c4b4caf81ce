"""v2c2v gateway: the cloud side (anomaly map clustering; link, modes, routing to come)."""
