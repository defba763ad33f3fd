"""Side channels: MQTT telemetry and commands, the Foxglove live view, MCAP export."""
