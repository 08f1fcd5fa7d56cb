"""Simulated USV: a MAVLink boat that follows its route and drops beacons that ping on Zenoh."""
