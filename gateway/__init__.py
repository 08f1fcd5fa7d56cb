"""The covert AUV navigation gateway: offline planner and online fusion service."""
