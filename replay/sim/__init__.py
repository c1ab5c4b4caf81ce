"""Vehicle-and-road simulator: ISO 8608 roads, anomalies, a 7-DOF full car, sensors, CAN logs."""
