"""Simulated AUV: truth dynamics, DVL/IMU/depth on CAN, passive USBL, MAVLink vehicle.

Never imports the gateway's estimator or planner: its noise must not be the
estimator's assumption by construction. It shares only the I/O adapters
(``links``) and the wire formats (``protocols``).
"""
