"""The vehicle–cloud link over MQTT 5 (paho-mqtt): wire contract, outbox, uploader, ingest."""
