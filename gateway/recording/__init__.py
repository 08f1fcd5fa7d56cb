"""Flight recorder, replay and live view: what the gateway did, to a file and to Foxglove."""
