"""Road anomaly detection (Algorithm 3.1) and roughness (RI, eq. 7.1; IRI)."""
